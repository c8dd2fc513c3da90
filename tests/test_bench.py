"""The runtime benchmark's shape (timings are measured, never asserted)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackagent.agent.network import AgentConfig, AgentNet
from trackagent.agent.updater import AgentUpdater
from trackagent.eval.bench import BenchConfig, run_bench


@pytest.mark.usefixtures("egl_renderer_cls")
def test_bench_json_shape(tmp_path):
    cfg = AgentConfig(widths=(8, 16, 32), head_width=32, source_points=32, target_points=32, iterations=2)
    torch.manual_seed(0)
    net = AgentNet(cfg)
    res = run_bench(BenchConfig(objects=(1, 3), frames=2, warmup=1, threads=1), lambda: AgentUpdater(net))
    assert set(res) == {"device", "threads", "iterations", "mask_scale", "objects"}
    assert res["threads"] == 1 and res["mask_scale"] == 1 and res["iterations"] == 2 and res["device"].startswith("cpu")
    assert set(res["objects"]) == {"1", "3"}
    for r in res["objects"].values():
        assert {"ms_per_frame", "preprocess_ms", "render_ms", "network_ms"} <= set(r)
        assert all(isinstance(v, float) and np.isfinite(v) for v in r.values())
        assert r["ms_per_frame"] >= r["network_ms"]  # the frame total includes the network
    assert [res["objects"][n]["objects_updated"] for n in ("1", "3")] == [1.0, 3.0]  # from GT, none lost
    from trackagent.viewers.plots import bench_figure, plot_bench

    assert plot_bench(res, tmp_path / "b.png").stat().st_size > 5000
    (ax,) = bench_figure(res).axes
    bars = [p.get_height() for p in ax.patches]  # preprocess, render, network stacked per object count
    want = [res["objects"][n][k] for k in ("preprocess_ms", "render_ms", "network_ms") for n in ("1", "3")]
    assert np.allclose(bars, want)
    (total,) = [ln for ln in ax.get_lines() if ln.get_label() == "frame total"]
    assert np.allclose(total.get_ydata(), [res["objects"][n]["ms_per_frame"] for n in ("1", "3")])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "3"]
