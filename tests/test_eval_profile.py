"""The runtime profile (``trackagent bench --profile``): its JSON and plot (timings are measured,
never asserted)."""

from __future__ import annotations

import json

import pytest
import torch

from trackagent.agent.gn import GnConfig, GnUpdater
from trackagent.agent.network import AgentConfig, AgentNet
from trackagent.agent.updater import AgentUpdater
from trackagent.eval.profile import ProfileConfig, run_profile
from trackagent.files import write_json
from trackagent.track.icp import IcpUpdater

AGENT_STAGES = {"render", "segment", "sampling", "update", "grid_lookup", "nearest", "plane_terms", "solve",
                "gauss_newton", "mlp", "seg_head", "policy_head", "loop_other"}
GN_STAGES = {"render", "segment", "sampling", "update", "inputs", "grid_lookup", "plane_terms", "solve",
             "gauss_newton", "action", "outputs", "loop_other"}


@pytest.mark.usefixtures("egl_renderer_cls")
def test_profile_writes_stage_keys(tmp_path):
    cfg = AgentConfig(widths=(8, 16, 32), head_width=32, source_points=32, target_points=32, iterations=2,
                      encoder="geo", gn_state=True, model_grid=8)
    torch.manual_seed(0)
    gn = GnUpdater(GnConfig(source_points=32, target_points=32, model_grid=8, iterations=2), kernel=False)
    # the torch updaters: their stages are marked one by one (the kernel's frame is one stage)
    updaters = {"trackagent": AgentUpdater(AgentNet(cfg), kernel=False), "icp": IcpUpdater(), "gn": gn}
    res = run_profile(ProfileConfig(trackers=("trackagent", "icp", "gn"), objects=(1, 2), frames=2, warmup=1),
                      updaters.__getitem__)
    path = tmp_path / "profile.json"
    write_json(path, res)
    res = json.loads(path.read_text())
    assert {"device", "threads", "config", "runs"} <= set(res)
    runs = {(r["tracker"], r["objects"], r["load"]): r for r in res["runs"]}
    assert set(runs) == {(t, n, x) for t in ("trackagent", "icp", "gn") for n in (1, 2) for x in ("idle", "loaded")}
    for (tracker, _, _), r in runs.items():
        stages = set(r["stages_mean_ms"])
        assert {"trackagent": AGENT_STAGES, "gn": GN_STAGES, "icp": {"render", "segment", "icp"}}[tracker] <= stages
        assert "id_images" not in stages  # no viewer: the loop builds no instance-id images
        assert all(v >= 0 for v in r["stages_mean_ms"].values())
        # the named stages explain most of the frame (loop_other, the rest, is the smaller part)
        named = sum(v for k, v in r["stages_mean_ms"].items() if k != "loop_other")
        assert r["stages_mean_ms"].get("loop_other", 0.0) < named
        assert len(r["loadavg_before"]) == 3 and r["frames"] == 2
    ops = runs[("trackagent", 1, "idle")]["torch_ops"]
    assert ops["ops"] > 0 and ops["ops_ms"] > 0 and "icp" not in {k for k in ops}
    assert "torch_ops" not in runs[("icp", 1, "idle")]
    assert runs[("gn", 1, "idle")]["torch_ops"]["ops"] > 0
    from trackagent.viewers.plots import plot_profile

    assert plot_profile(res, tmp_path / "p.png").stat().st_size > 5000
    from trackagent.viewers.plots import plot_runtime, runtime_figure

    ax = runtime_figure(res).axes[0]
    labels = [ln.get_label() for ln in ax.lines]
    assert {f"{t} ({x})" for t in ("trackagent", "icp", "gn") for x in ("idle", "loaded")} <= set(labels)
    line = ax.lines[labels.index("gn (loaded)")]
    assert list(line.get_xdata()) == [1, 2] and line.get_linestyle() == "--"
    assert list(line.get_ydata()) == [runs[("gn", n, "loaded")]["ms_per_frame"] for n in (1, 2)]
    assert plot_runtime(res, tmp_path / "r.png").stat().st_size > 5000
    assert res["config"]["mask_scale"] == 1


@pytest.mark.usefixtures("egl_renderer_cls")
def test_profile_of_the_kernel_updaters_counts_their_frame_as_one_stage():
    cfg = AgentConfig(widths=(8, 16, 32), head_width=32, source_points=32, target_points=32, iterations=2,
                      encoder="geo", gn_state=True, model_grid=8)
    torch.manual_seed(0)
    updaters = {"trackagent": AgentUpdater(AgentNet(cfg), kernel=True),
                "gn": GnUpdater(GnConfig(source_points=32, target_points=32, model_grid=8, iterations=2), kernel=True)}
    res = run_profile(ProfileConfig(trackers=("trackagent", "gn"), objects=(1,), loads=("idle",), frames=1, warmup=1,
                                    torch_ops=False), updaters.__getitem__)
    for r in res["runs"]:
        stages = set(r["stages_mean_ms"])
        assert {"render", "segment", "update", "kernel", "inputs", "outputs"} <= stages
        assert not stages & {"plane_terms", "solve", "mlp"}  # inside the kernel


@pytest.mark.slow
def test_bench_profile_prints_no_profiler_lines(tmp_path):
    """libkineto's "USDT: ... profiler_start" lines on stderr are silenced (a fresh process: the
    level is read when torch loads)."""
    import subprocess
    import sys

    code = ("import sys; from trackagent.cli.main import app; "
            "sys.argv = ['trackagent'] + sys.argv[1:]; app()")
    res = subprocess.run([sys.executable, "-c", code, "bench", "--profile", "--trackers", "gn", "--load", "idle",
                          "--n-objects", "1", "--n-frames", "2", "--warmup", "0", "--json", str(tmp_path / "p.json")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "torch ops per frame" in res.stdout + res.stderr  # the profiler ran
    assert "USDT" not in res.stderr and "profiler_start" not in res.stdout + res.stderr
