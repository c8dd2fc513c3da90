"""Seeds in the evaluation protocol: one job per seed, recorded, resumable, each seed's run the
same as a one-seed run with that seed; ``compare`` of runs made apart gives the evaluation's
paired figures and refuses runs that are not paired samples."""

import json
from dataclasses import replace

import numpy as np
import pytest
from trackagent.cli.main import app
from trackagent.errors import EvalError
from trackagent.eval.compare import compare_runs
from trackagent.eval.evaluate import EvalConfig, evaluate
from trackagent.run.rundir import RunInterrupted, read_config
from trackagent.run.sequence import RunConfig
from trackagent.score.records import read_records
from trackagent.track.config import TrackerConfig
from typer.testing import CliRunner

RUN = RunConfig(frames="all", max_frames=3, reinit="none",
                tracker_config=TrackerConfig(init_noise_deg=5.0, init_noise_mm=10.0))


def _cfg(tiny, trackers=("icp", "gn"), seeds=(0, 1), run=RUN):
    return EvalConfig(dataset=str(tiny), scenes=(48, 49), trackers=trackers, run=run, seeds=seeds)


def _key(r):
    return (r.seed, r.scene_id, r.index, r.obj_id)


def _without_times(summary):
    for t in summary["trackers"].values():
        t.pop("ms_per_frame")
        t.pop("first_frame_ms", None)
    return summary


@pytest.fixture(scope="module")
def full(synth_tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("seeds") / "full"
    return out, evaluate(_cfg(synth_tiny), out)


def test_every_seed_is_a_recorded_job_equal_to_a_one_seed_run(synth_tiny, full, tmp_path):
    out, summary = full
    assert len(list((out / "jobs").glob("*.json"))) == 2 * 2 * 2  # trackers x seeds x scenes
    rows = read_records(out / "records_icp.csv")
    assert sorted({r.seed for r in rows}) == [0, 1]
    assert summary["trackers"]["icp"]["seeds"] == [0, 1]
    one = _cfg(synth_tiny, seeds=(), run=replace(RUN, tracker_config=replace(RUN.tracker_config, seed=1)))
    evaluate(one, tmp_path / "seed1")
    for name in ("icp", "gn"):
        mine = sorted((r for r in read_records(out / f"records_{name}.csv") if r.seed == 1), key=_key)
        alone = sorted(read_records(tmp_path / "seed1" / f"records_{name}.csv"), key=_key)
        assert [_key(r) for r in mine] == [_key(r) for r in alone] and {r.seed for r in alone} == {1}
        assert all(np.array_equal(a.pose, b.pose) for a, b in zip(mine, alone))
    # the noise seed matters: seed 0's poses are not seed 1's
    rows0 = sorted((r for r in rows if r.seed == 0), key=_key)
    rows1 = sorted((r for r in rows if r.seed == 1), key=_key)
    assert any(not np.array_equal(a.pose, b.pose) for a, b in zip(rows0, rows1))


def test_summary_has_seed_spread_intervals_and_pairs(full):
    out, s = full
    tracks = {(r.scene_id, r.obj_id) for r in read_records(out / "records_icp.csv")}
    icp = s["trackers"]["icp"]
    spread = icp["all"]["over_seeds"]["add_auc"]
    assert spread["seeds"] == [0, 1] and spread["mean"] == pytest.approx(np.mean(spread["per_seed"]))
    ci = icp["all"]["ci"]["add_auc"]
    assert ci["low"] <= icp["all"]["add_auc"] <= ci["high"] and ci["samples"] == icp["all"]["samples"]
    assert icp["all"]["tracks"] == ci["units"] == len(tracks) and ci["unit"] == "tracks"
    assert set(icp["scenes"]) == {"48", "49"} and all("ci" in o for o in icp["objects"].values())
    (pair,) = s["comparisons"]
    assert (pair["a"], pair["b"], pair["seeds"]) == ("icp", "gn", [0, 1])
    d = pair["add_auc"]
    assert d["diff"] == pytest.approx(icp["all"]["add_auc"] - s["trackers"]["gn"]["all"]["add_auc"])
    assert d["low"] <= d["diff"] <= d["high"]
    assert d["verdict"] in ("icp above gn", "gn above icp", "no difference shown")


def test_seeds_resume_after_an_interrupt(synth_tiny, full, tmp_path):
    def stop(label, done, total):
        if done == 3:
            raise KeyboardInterrupt

    cfg = _cfg(synth_tiny)
    with pytest.raises(RunInterrupted):
        evaluate(cfg, tmp_path / "cut", stop)
    assert len(list((tmp_path / "cut" / "jobs").glob("*.json"))) == 3
    resumed = evaluate(cfg, tmp_path / "cut", resume=read_config(tmp_path / "cut"))
    assert _without_times(json.loads(json.dumps(resumed))) == _without_times(json.loads(json.dumps(full[1])))
    a = sorted(read_records(full[0] / "records_gn.csv"), key=_key)
    b = sorted(read_records(tmp_path / "cut" / "records_gn.csv"), key=_key)
    assert [_key(r) for r in a] == [_key(r) for r in b]
    assert all(np.array_equal(x.pose, y.pose) for x, y in zip(a, b))
    assert resumed["comparisons"] == full[1]["comparisons"]


def test_compare_runs_made_apart_equals_the_evaluation(synth_tiny, full, tmp_path):
    evaluate(_cfg(synth_tiny, trackers=("icp",)), tmp_path / "icp")
    evaluate(_cfg(synth_tiny, trackers=("gn",)), tmp_path / "gn")
    c = compare_runs([tmp_path / "icp", tmp_path / "gn"])
    assert c["comparisons"] == full[1]["comparisons"]
    assert c["trackers"]["gn"]["all"]["ci"] == full[1]["trackers"]["gn"]["all"]["ci"]
    res = CliRunner().invoke(app, ["compare", str(tmp_path / "icp"), str(tmp_path / "gn"),
                                   "--json", str(tmp_path / "c.json")], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert "| icp − gn |" in res.output
    assert json.loads((tmp_path / "c.json").read_text())["comparisons"][0]["add_auc"]["verdict"] == \
        full[1]["comparisons"][0]["add_auc"]["verdict"]


def test_compare_refuses_runs_that_are_not_paired_samples(synth_tiny, full, tmp_path):
    other_noise = replace(RUN, tracker_config=replace(RUN.tracker_config, init_noise_mm=20.0))
    evaluate(_cfg(synth_tiny, trackers=("gn",), run=other_noise), tmp_path / "noise")
    with pytest.raises(EvalError, match="init_noise_mm: 10.0 in .* against 20.0"):
        compare_runs([full[0], tmp_path / "noise"])
    evaluate(_cfg(synth_tiny, trackers=("gn",), seeds=(0, 2)), tmp_path / "seeds")
    with pytest.raises(EvalError, match=r"seeds: \[0, 1\] in .* against \[0, 2\]"):
        compare_runs([full[0], tmp_path / "seeds"])
    evaluate(replace(_cfg(synth_tiny, trackers=("gn",)), scenes=(48,)), tmp_path / "scenes")
    res = CliRunner().invoke(app, ["compare", str(full[0]), str(tmp_path / "scenes")], catch_exceptions=False)
    assert res.exit_code == 1 and "scenes: [48, 49]" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(app, ["compare", str(full[0]), str(tmp_path)], catch_exceptions=False)
    assert res.exit_code == 1 and "not a run directory" in res.output


def test_eval_seeds_option_and_duplicates(synth_tiny, tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["eval", "--dataset", str(synth_tiny), "--scenes", "48", "--trackers", "gn",
                              "--frames", "all", "--max-frames", "2", "--seeds", "3,5", "--out", str(tmp_path / "e")],
                        catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert {r.seed for r in read_records(tmp_path / "e" / "records_gn.csv")} == {3, 5}
    assert "mean ± sd over seeds" in res.output
    res = runner.invoke(app, ["eval", "--dataset", str(synth_tiny), "--seeds", "x", "--out", str(tmp_path / "f")])
    assert res.exit_code == 2 and "--seeds" in res.output
    res = runner.invoke(app, ["eval", "--dataset", str(synth_tiny), "--scenes", "48", "--trackers", "icp,icp",
                              "--out", str(tmp_path / "g")])
    assert res.exit_code == 1 and "each tracker once" in res.output


def test_track_seed_is_recorded_and_is_the_eval_seed(synth_tiny, full, tmp_path):
    res = CliRunner().invoke(app, ["track", "48", "--dataset", str(synth_tiny), "--tracker", "icp", "--frames", "all",
                                   "--max-frames", "3", "--reinit", "none", "--init-noise", "5,10", "--seed", "1",
                                   "--out", str(tmp_path / "t")], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    rows = sorted(read_records(tmp_path / "t"), key=_key)
    assert {r.seed for r in rows} == {1}
    assert json.loads((tmp_path / "t" / "config.json").read_text())["run"]["tracker_config"]["seed"] == 1
    mine = sorted((r for r in read_records(full[0] / "records_icp.csv") if r.seed == 1 and r.scene_id == 48), key=_key)
    assert [_key(r) for r in rows] == [_key(r) for r in mine]
    assert all(np.array_equal(a.pose, b.pose) for a, b in zip(rows, mine))
