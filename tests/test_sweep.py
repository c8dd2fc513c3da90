"""trackagent.eval.sweep: spec parsing, the settings grid, and sweeps end to end on a tiny dataset."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, replace

import pytest

from trackagent.eval.evaluate import EvalConfig
from trackagent.eval.executors import parse_executor
from trackagent.eval.sweep import (
    SweepConfig,
    SweepError,
    SweepRow,
    parse_sweep,
    read_sweep,
    run_sweep,
    sweep_markdown,
    sweep_outputs,
    sweep_settings,
)
from trackagent.run.sequence import RunConfig

# -------------------------------------------------------------------------------- parse_sweep


@pytest.mark.parametrize("text,name,values", [
    ("vis_min=0.1:0.5:5", "vis_min", (0.1, 0.2, 0.3, 0.4, 0.5)),
    ("vis_min=0.2:0.6:2", "vis_min", (0.2, 0.6)),
    (" VIS_TAU = 5:20:4 ", "vis_tau", (5.0, 10.0, 15.0, 20.0)),
    ("vis_min=0:1:3", "vis_min", (0.0, 0.5, 1.0)),
    ("vis_min=0.1:0.2:4", "vis_min", (0.1, 0.133333, 0.166667, 0.2)),
    ("vis_min=0.3", "vis_min", (0.3,)),
    ("vis_min=0.3:0.3:1", "vis_min", (0.3,)),
    ("vis_tau=5,10,25", "vis_tau", (5.0, 10.0, 25.0)),
    ("step_max=0.01:0.05:3", "step_max", (0.01, 0.03, 0.05)),
])
def test_parse_sweep(text, name, values):
    got_name, got = parse_sweep(text)
    assert got_name == name
    assert got == pytest.approx(values, abs=1e-9)
    assert isinstance(got, tuple)


@pytest.mark.parametrize("bad,match", [
    ("vis_min", "use NAME=A:B:N"),
    ("=0.1:0.5:3", "use NAME=A:B:N"),
    ("vis_min=", "use NAME=A:B:N"),
    ("foo=1:2:3", "unknown sweep parameter 'foo'"),
    ("vis_min=a:b:3", "use NAME=A:B:N"),
    ("vis_min=0.1:0.5", "use NAME=A:B:N"),
    ("vis_min=0.1:0.5:3:4", "use NAME=A:B:N"),
    ("vis_min=0.1:0.5:2.5", "N must be a whole number"),
    ("vis_min=0.1:0.5:0", "N must be at least 2"),
    ("vis_min=0.1:0.5:1", "N must be at least 2"),
    ("vis_min=0.3:0.3:3", "A equals B"),
    ("vis_min=0.5:0.1:3", r"B is smaller than A; use vis_min=0.1:0.5:3"),
    ("vis_min=0.1:1.5:3", r"must lie in \[0, 1\]"),
    ("vis_min=-0.1:0.5:3", r"must lie in \[0, 1\]"),
    ("vis_tau=0:10:3", r"must lie in \(0, inf\]"),
    ("vis_tau=nan", "must lie in"),
    ("vis_tau=5,5", "values repeat"),
])
def test_parse_sweep_bad(bad, match):
    with pytest.raises(SweepError, match=match) as info:
        parse_sweep(bad)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- sweep_settings

def test_settings_grid_is_the_cartesian_product_then_references():
    cfg = SweepConfig(sweeps=(parse_sweep("vis_tau=5:15:3"), parse_sweep("vis_min=0.2:0.4:2")),
                      references=(30, 90))
    s = sweep_settings(cfg)
    assert [x.policy for x in s] == [
        "visibility:5,0.2", "visibility:5,0.4", "visibility:10,0.2", "visibility:10,0.4",
        "visibility:15,0.2", "visibility:15,0.4", "every:30", "every:90"]
    assert [x.kind for x in s] == ["visibility"] * 6 + ["every"] * 2
    assert s[3].params == {"vis_tau": 10.0, "vis_min": 0.4}
    assert s[-1].params == {"interval": 90}
    assert len({x.slug for x in s}) == len(s)
    assert all("/" not in x.slug and ":" not in x.slug and "," not in x.slug for x in s)


def test_settings_use_defaults_for_unswept_parameters():
    s = sweep_settings(SweepConfig(sweeps=(parse_sweep("vis_min=0.1,0.5"),), references=()))
    assert [x.policy for x in s] == ["visibility:10,0.1", "visibility:10,0.5"]
    assert s[0].params == {"vis_tau": 10.0, "vis_min": 0.1}
    s = sweep_settings(SweepConfig(sweeps=(parse_sweep("vis_tau=4,8"),), vis_min=0.25, references=()))
    assert [x.policy for x in s] == ["visibility:4,0.25", "visibility:8,0.25"]


def test_settings_default_references_and_dedup():
    s = sweep_settings(SweepConfig())
    assert [x.policy for x in s] == ["every:30", "every:90", "every:120"]
    s = sweep_settings(SweepConfig(references=(30, 30)))
    assert [x.policy for x in s] == ["every:30"]


def test_policy_of_a_linspace_value_round_trips():
    s = sweep_settings(SweepConfig(sweeps=(parse_sweep("vis_min=0.1:0.2:4"),), references=()))
    from trackagent.track.reinit import parse_reinit_policy

    for x in s:
        assert parse_reinit_policy(x.policy).min_fraction == x.params["vis_min"]


@pytest.mark.parametrize("cfg,match", [
    (SweepConfig(base=EvalConfig(trackers=("icp", "other"))), "one tracker"),
    (SweepConfig(sweeps=(("vis_min", (0.1,)), ("vis_min", (0.2,)))), "swept twice"),
    (SweepConfig(sweeps=(("bogus", (0.1,)),)), "unknown sweep parameter"),
    (SweepConfig(sweeps=(("vis_min", ()),)), "has no values"),
    (SweepConfig(references=(0,)), "bad reference"),
    (SweepConfig(references=()), "nothing to sweep"),
])
def test_settings_bad_config(cfg, match):
    with pytest.raises(SweepError, match=match):
        sweep_settings(cfg)


def test_step_max_needs_the_agent(tmp_path):
    cfg = SweepConfig(base=EvalConfig(trackers=("icp",)), sweeps=(parse_sweep("step_max=0.01:0.05:3"),),
                      references=())
    with pytest.raises(SweepError, match=r"step_max needs an agent tracker .*icp reports no step size"):
        run_sweep(cfg, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_step_max_makes_auto_policies():
    cfg = SweepConfig(sweeps=(parse_sweep("step_max=0.02,0.04"),), references=(30,), vis_tau=5.0, vis_min=0.5)
    s = sweep_settings(cfg)
    assert [x.policy for x in s] == ["auto:5,0.5,5,0.02", "auto:5,0.5,5,0.04", "every:30"]
    assert [x.kind for x in s] == ["auto", "auto", "every"]
    assert s[0].params == {"vis_tau": 5.0, "vis_min": 0.5, "step_window": 5.0, "step_max": 0.02}


def test_markdown_sorted_by_reinits_with_best_marked():
    rows = [SweepRow("visibility:10,0.5", "visibility", {"vis_tau": 10.0, "vis_min": 0.5}, 80.0, 90.0, 12, 100, 5.0),
            SweepRow("every:30", "every", {"interval": 30}, 85.5, 91.0, 3, 100, 5.0),
            SweepRow("visibility:10,0.1", "visibility", {"vis_tau": 10.0, "vis_min": 0.1}, math.nan, 88.0, 0, 0, 5.0)]
    md = sweep_markdown(rows)
    body = [ln for ln in md.splitlines() if ln.startswith("| `")]
    assert [ln.split("`")[1] for ln in body] == ["visibility:10,0.1", "every:30", "visibility:10,0.5"]
    assert "**85.5** (best)" in body[1] and "best" not in body[0] + body[2]
    assert "| - |" in body[0]


def test_read_sweep_errors(tmp_path):
    with pytest.raises(SweepError, match="no sweep.json"):
        read_sweep(tmp_path / "missing")
    (tmp_path / "sweep.json").write_text("{not json")
    with pytest.raises(SweepError, match="is not a trackagent sweep file"):
        read_sweep(tmp_path)
    (tmp_path / "sweep.json").write_text(json.dumps({"config": {}, "rows": [{"policy": "x"}]}))
    with pytest.raises(SweepError, match="is not a trackagent sweep file"):
        read_sweep(tmp_path)


# ------------------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def tiny_dataset(egl_renderer_cls, tmp_path_factory):
    from trackagent.data.synth import SynthConfig, generate_synth

    root = tmp_path_factory.mktemp("sweep_ds")
    generate_synth(root, SynthConfig(split="test", scenes=(48,), frames=8, width=160, height=120))
    return root


def _comparable(rows):
    return [{k: v for k, v in asdict(r).items() if k != "ms_per_frame"} for r in rows]


def test_run_sweep_end_to_end_and_deterministic(tiny_dataset, tmp_path):
    base = EvalConfig(dataset=str(tiny_dataset), scenes=(48,), trackers=("icp",),
                      run=RunConfig(frames="all"))
    cfg = SweepConfig(base=base, sweeps=(parse_sweep("vis_min=0.2:0.6:2"),), references=(3,))
    calls = []
    rows1 = run_sweep(cfg, tmp_path / "w1", progress=lambda d, t: calls.append((d, t)))
    assert calls == [(0, 3), (1, 3), (2, 3), (3, 3)]
    assert [r.policy for r in rows1] == ["visibility:10,0.2", "visibility:10,0.6", "every:3"]
    assert [r.kind for r in rows1] == ["visibility", "visibility", "every"]
    for r in rows1:
        assert r.samples == 8 * 5  # 8 frames x the 5 objects of scene 48
        assert 0 <= r.add_auc <= 100 and 0 <= r.adi_auc <= 100 and r.ms_per_frame > 0
        assert (tmp_path / "w1" / "runs" / r.slug / "summary.json").is_file()
    # every:3 over 8 frames reinits each object at tracked frames 3 and 6
    assert rows1[2].reinits == 2 * 5
    summary = json.loads((tmp_path / "w1" / "runs" / rows1[2].slug / "summary.json").read_text())
    assert summary["protocol"]["reinit"] == "every:3"

    config, back = read_sweep(tmp_path / "w1")
    assert _comparable(back) == _comparable(rows1)
    assert config["tracker"] == "icp" and config["sweeps"] == [["vis_min", [0.2, 0.6]]]
    assert config["references"] == [3] and config["base"]["run"]["frames"] == "all"
    md = (tmp_path / "w1" / "sweep.md").read_text()
    assert md.count("(best)") >= 1 and "`every:3`" in md and "`visibility:10,0.6`" in md
    assert not list((tmp_path / "w1").glob("*.tmp"))



@pytest.mark.slow  # starts processes or trains
def test_same_outputs_from_serial_processes_and_ray(tiny_dataset, tmp_path, ray_local):
    base = EvalConfig(dataset=str(tiny_dataset), scenes=(48,), trackers=("icp",),
                      run=RunConfig(frames="all", max_frames=4))
    cfg = SweepConfig(base=base, sweeps=(parse_sweep("vis_min=0.2:0.6:2"),), references=(2,))
    outs = {}
    for label in ("serial", "processes:2", "ray"):
        calls = []
        run_sweep(replace(cfg, executor=parse_executor(label)), tmp_path / label.replace(":", "_"),
                  progress=lambda d, t: calls.append((d, t)))
        assert calls[0] == (0, 3) and calls[-1] == (3, 3)
        outs[label] = sweep_outputs(tmp_path / label.replace(":", "_"))
    assert len(outs["serial"]) == 4  # sweep.json + 3 settings
    assert outs["processes:2"] == outs["serial"] and outs["ray"] == outs["serial"]


def test_failed_job_is_reported_others_kept_and_resume_runs_only_it(tiny_dataset, tmp_path, monkeypatch):
    import trackagent.eval.jobs as jobs

    base = EvalConfig(dataset=str(tiny_dataset), scenes=(48,), trackers=("icp",),
                      run=RunConfig(frames="all", max_frames=3))
    cfg = SweepConfig(base=base, sweeps=(), references=(1, 2, 3))
    real, ran = jobs.run_eval_job, []

    def failing(job):
        ran.append(job.name)
        if job.run.reinit == "every:2":
            raise RuntimeError("disk full")
        return real(job)

    monkeypatch.setattr(jobs, "run_eval_job", failing)
    with pytest.raises(jobs.JobsFailed, match=r"1 of 3 jobs failed twice: icp every:2 seed 0 scene 48 "
                                              r"\(RuntimeError: disk full\).*--resume") as info:
        run_sweep(cfg, tmp_path / "s")
    assert "\n" not in str(info.value)
    assert ran.count("icp every:2 seed 0 scene 48") == 2 and len(ran) == 4
    assert sorted(p.name for p in (tmp_path / "s" / "runs").iterdir()) == ["every_1", "every_3"]
    assert not (tmp_path / "s" / "sweep.json").exists()
    ran.clear()
    monkeypatch.setattr(jobs, "run_eval_job", lambda job: ran.append(job.name) or real(job))
    rows = run_sweep(cfg, tmp_path / "s", resume=True)
    assert ran == ["icp every:2 seed 0 scene 48"] and [r.policy for r in rows] == ["every:1", "every:2", "every:3"]
    ran.clear()
    again = run_sweep(cfg, tmp_path / "s", resume=True)  # everything stored: nothing runs, same rows
    assert ran == [] and [asdict(r) for r in again] == [asdict(r) for r in rows]
    run_sweep(cfg, tmp_path / "fresh")
    assert sweep_outputs(tmp_path / "fresh") == sweep_outputs(tmp_path / "s")


def test_rows_carry_intervals_and_the_paired_difference_to_the_first_reference(tiny_dataset, tmp_path):
    base = EvalConfig(dataset=str(tiny_dataset), scenes=(48,), trackers=("icp",),
                      run=RunConfig(frames="all", max_frames=3), seeds=(0, 1))
    rows = run_sweep(SweepConfig(base=base, sweeps=(), references=(1, 3)), tmp_path / "s")
    first, other = rows
    assert first.vs_reference is None and other.vs_reference["reference"] == "every:1"
    assert other.vs_reference["diff"] == pytest.approx(other.add_auc - first.add_auc)
    assert other.seeds == (0, 1)
    for r in rows:
        assert r.add_ci[0] <= r.add_auc <= r.add_ci[1]
    md = (tmp_path / "s" / "sweep.md").read_text()
    assert "ADD − `every:1` [paired 95 %]" in md and "| reference |" in md
    _, back = read_sweep(tmp_path / "s")
    assert [asdict(r) for r in back] == [asdict(r) for r in rows]
