"""Every CLI command end to end on a tiny synthetic dataset, plus the bad inputs."""

import json
import shutil

import numpy as np
import pytest
from conftest import invoke, one_error_line



@pytest.fixture(scope="module")
def tracked(tiny, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "run48"
    rrd = run.parent / "seq48.rrd"
    res = invoke("track", "seq48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "5",
                 "--objects", "1,6", "--out", run, "--save", rrd)
    assert res.exit_code == 0, res.output
    return run, rrd, res.output


def test_track_writes_run_directory(tracked):
    run, rrd, out = tracked
    assert "All Frames" in out and "002_master_chef_can" in out
    from conftest import read_rrd
    from trackagent.data.bop import read_results_csv
    from trackagent.score.records import read_records

    assert json.loads((run / "config.json").read_text())["status"] == "complete"
    assert json.loads((run / "summary.json").read_text())["trackers"]["icp"]["all"]["samples"] == 10
    assert {(r.obj_id, r.im_id) for r in read_results_csv(run / "results.csv")} == \
        {(o, im) for o in (1, 6) for im in range(1, 6)}  # frames 1..5 of each object
    data = read_rrd(rrd)  # the recording draws both objects' segments and estimates
    assert {f"/world/camera/objects/{o}/{part}" for o in (1, 6) for part in ("estimate", "segment/inliers")} <= set(data)

    rows = read_records(run)
    assert len(rows) == 10 and {r.obj_id for r in rows} == {1, 6}
    # ICP from GT on noisy synthetic depth; ADI because ICP may spin the near-cylindrical tuna can
    assert np.nanmax([r.adi_mm for r in rows]) < 20
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["reinit"] == "every:30" and cfg["init"] == "gt"


def test_inspect_lists_cases(tracked):
    run, _, _ = tracked
    res = invoke("inspect", run, "--threshold-mm", "0.001")
    assert res.exit_code == 0, res.output
    assert "error" in res.output
    assert invoke("inspect", run, "--tracker", "icp").exit_code == 0
    res = invoke("inspect", run, "--tracker", "trackagent")  # not the run's tracker: refused, not ignored
    assert res.exit_code == 2 and "holds the records of icp, not 'trackagent'" in " ".join(res.output.split())


def test_eval_summary_shape(tiny, tmp_path):
    out = tmp_path / "ev"
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp",
                 "--reinit", "every:3", "--frames", "keyframes", "--out", out)
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["protocol"] == {"frames": "keyframes", "reinit": "every:3", "init": "gt"}
    icp = s["trackers"]["icp"]
    assert set(icp) == {"all", "objects", "scenes", "seeds", "reinits", "reinits_over_seeds", "ms_per_frame", "first_frame_ms"}
    aucs = {"add_auc", "adi_auc", "adds_auc", "add_vocap", "adi_vocap", "adds_vocap"}
    assert set(icp["all"]) == aucs | {"samples", "tracks", "ci", "over_seeds"}
    assert icp["seeds"] == [0] and set(icp["all"]["ci"]) == {"add_auc", "adi_auc", "adds_auc"}
    one = next(iter(icp["objects"].values()))
    assert set(one) == aucs | {"name", "samples", "reinits", "ci"}
    assert s["comparisons"] == []  # one tracker: nothing to pair
    assert 50 < icp["all"]["add_auc"] <= 100 and icp["all"]["adi_auc"] >= icp["all"]["add_auc"] - 1e-9
    assert (out / "results_icp.csv").is_file() and (out / "table.md").is_file()
    from trackagent.data.bop import BopDataset, read_results_csv

    n_keys = len(BopDataset(tiny).scene(48).keyframes)
    assert len(read_results_csv(out / "results_icp.csv")) == 5 * n_keys


def test_track_custom_model(tiny, tmp_path):
    import trimesh

    from trackagent.data.objects import ycbv_object

    m = ycbv_object(6)
    path = tmp_path / "tuna.ply"
    trimesh.Trimesh(m.vertices * 1000, m.faces).export(path)
    res = invoke("track", "48", "--dataset", tiny, "--objects", "6", "--model", path,
                 "--frames", "all", "--max-frames", "3", "--init-noise", "5,10", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["init_noise_deg"] == 5.0 and cfg["init_noise_mm"] == 10.0
    res = invoke("track", "48", "--dataset", tiny, "--init-noise", "5")
    assert res.exit_code == 2 and "DEG,MM" in res.output


def test_bad_dataset_sequence_object(tiny, tmp_path):
    one_error_line(invoke("track", "48", "--dataset", tmp_path / "nope"), "dataset not found")
    one_error_line(invoke("track", "99", "--dataset", tiny), "99", "48")
    one_error_line(invoke("track", "48", "--dataset", tiny, "--objects", "7"), "not in scene 48")
    one_error_line(invoke("track", "48", "--dataset", tiny, "--objects", "7", "--model", tmp_path / "x.ply"),
                   "not found")
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat garbage\n")
    one_error_line(invoke("track", "48", "--dataset", tiny, "--objects", "7", "--model", bad), "bad.ply")
    res = invoke("track", "48", "--dataset", tiny, "--reinit", "often")
    assert res.exit_code == 2 and "every:N" in res.output


@pytest.fixture
def broken(tiny, tmp_path):
    root = tmp_path / "broken"
    shutil.copytree(tiny, root)
    return root, root / "test" / "000048"


def test_corrupt_png(broken):
    root, scene = broken
    (scene / "depth" / "000002.png").write_bytes(b"not a png")
    one_error_line(invoke("track", "48", "--dataset", root, "--frames", "all", "--out", root / "r"),
                   "000002.png")
    # the frames before the bad one are kept, and the run says it did not complete
    conf = json.loads((root / "r" / "config.json").read_text())
    assert conf["status"] == "failed" and "000002.png" in conf["error"]
    assert not (root / "r" / "summary.json").exists()


def test_wrong_size_depth(broken):
    from PIL import Image

    root, scene = broken
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(scene / "depth" / "000003.png")
    one_error_line(invoke("track", "48", "--dataset", root, "--frames", "all", "--out", root / "r"),
                   "000003.png")


def test_malformed_json(broken):
    root, scene = broken
    (scene / "scene_gt.json").write_text('{"1": [')
    one_error_line(invoke("track", "48", "--dataset", root), "scene_gt.json")


def test_viz_headless_serves_web_viewer(tiny, tmp_path, monkeypatch):
    from trackagent.viewers.serve import free_port

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    web = free_port("127.0.0.1", 19090)
    grpc = free_port("127.0.0.1", 19876, avoid=(web,))
    monkeypatch.setenv("TRACKAGENT_WEB_PORT", str(web))
    monkeypatch.setenv("TRACKAGENT_GRPC_PORT", str(grpc))
    res = invoke("track", "48", "--dataset", tiny, "--frames", "all", "--max-frames", "2", "--viz",
                 "--serve-seconds", "0.5", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    assert f"http://127.0.0.1:{web}/" in res.output  # loopback by default, and the URL says so
    assert free_port("127.0.0.1", web) == web and free_port("127.0.0.1", grpc) == grpc  # stopped


def test_inspect_replays_a_case_into_a_recording(tracked, tmp_path):
    run, _, _ = tracked
    rrd = tmp_path / "case0.rrd"
    res = invoke("inspect", run, "--threshold-mm", "0.001", "--open", "0", "--margin", "1", "--save", rrd)
    assert res.exit_code == 0, res.output
    from test_viewers import read_rrd

    data = read_rrd(rrd)
    assert "/world/camera/objects/1/iteration" in data  # replayed at iteration level
    res = invoke("inspect", run, "--open", "999")
    assert res.exit_code == 2 and "failure cases" in res.output


def test_inspect_bad_run_dir(tmp_path):
    one_error_line(invoke("inspect", tmp_path), "no records table")


def test_eval_sweep_and_inspect_replot(tiny, tmp_path):
    out = tmp_path / "sw"
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--frames", "all", "--max-frames", "4",
                 "--sweep", "vis_min=0.3:0.6:2", "--references", "2", "--out", out)
    assert res.exit_code == 0, res.output
    assert (out / "sweep.json").is_file() and (out / "fig3_reinits_vs_auc.png").stat().st_size > 5000
    assert "every:2" in res.output and "visibility:10,0.3" in res.output
    (out / "fig3_reinits_vs_auc.png").unlink()
    res = invoke("inspect", out)
    assert res.exit_code == 0 and (out / "fig3_reinits_vs_auc.png").is_file()
    one_error_line(invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp", "--sweep",
                          "step_max=1:2:2", "--out", tmp_path / "x"), "step_max needs an agent tracker")


def test_inspect_plot(tracked):
    run, _, _ = tracked
    res = invoke("inspect", run, "--plots")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (run / "plots").glob("*.png")) == ["obj01_scene48.png", "obj06_scene48.png"]


def test_load_replica_several_scenes_after_one_option(shared_ycbv, tmp_path, egl_renderer_cls):
    out = tmp_path / "rep"
    res = invoke("load", "replica", "--poses", shared_ycbv / "test_gt" / "000048",
                 shared_ycbv / "test_gt" / "000049", "--out", out, "--max-frames", "2")
    assert res.exit_code == 0, res.output
    from trackagent.data.bop import BopDataset

    ds = BopDataset(out)
    assert ds.scene_ids() == [48, 49]
    sc = ds.scene(48)
    assert sc.keyframes == sc.im_ids == [1, 36]  # the first two official keyframes
    f = sc.frame(36)
    assert f.depth.shape == (480, 640) and np.isclose(f.K[0, 0], 1066.778)
    res = invoke("track", "48", "--dataset", out, "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output


def test_load_ycbv_from_folder(tiny, tmp_path):
    res = invoke("load", "ycbv", "--archive", tiny, "--out", tmp_path / "real")
    assert res.exit_code == 0, res.output
    assert "000048" in res.output
    one_error_line(invoke("load", "ycbv", "--archive", tmp_path / "missing.zip", "--out", tmp_path / "x"),
                   "missing.zip")


def test_replay_resumes_from_the_saved_estimate(tracked):
    from trackagent.run.inspection import FailureCase, replay_window
    from trackagent.score.records import read_records

    run, _, _ = tracked
    rows = read_records(run)
    case = FailureCase(1, 48, "error", 3, 3, rows[6].im_id, rows[6].im_id, "")
    recs = replay_window(run, case, margin=1, trace_iterations=False)
    assert [r.index for r in recs] == [0, 1, 2]  # frames 2..4 of the run, re-indexed
    assert [r.im_id for r in recs] == sorted({r.im_id for r in rows if 2 <= r.index <= 4})
    saved = next(r.pose for r in rows if r.index == 1 and r.obj_id == 1)
    start = next(o for o in recs[0].objects if o.obj_id == 1)
    assert not start.reinit and np.allclose(start.cam_from_model_init, saved, atol=1e-6)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, egl_renderer_cls):
    """A tiny agent trained by the CLI (1 epoch, 1 batch; 16^3 surface grids, not the shipped 96^3)."""
    out = tmp_path_factory.mktemp("train") / "run"
    res = invoke("train", "--out", out, "--n-scenes", "1", "--n-val-scenes", "1", "--scene-frames", "12",
                 "--epochs", "1", "--batches-per-epoch", "1", "--batch-size", "1", "--widths", "8,16",
                 "--segment-points", "32", "--model-points", "32", "--model-grid", "16", "--threads", "1",
                 "--probe-samples", "0", "--export", out / "shipped.pt")
    assert res.exit_code == 0, res.output
    assert "epoch 1/1: 100 agent steps" in res.output  # one summary line per epoch
    return out


@pytest.mark.slow  # starts processes or trains
def test_train_cli_writes_checkpoint_log_and_plot(trained):
    from PIL import Image
    from trackagent.agent.checkpoint import load_checkpoint

    final, last = load_checkpoint(trained / "final.pt"), load_checkpoint(trained / "last.pt")
    assert final.agent.widths == last.agent.widths == (8, 16)  # the run's network
    assert load_checkpoint(trained / "shipped.pt").agent == final.agent  # --export: the same network
    assert [json.loads(ln)["epoch"] for ln in (trained / "log.jsonl").read_text().splitlines()] == [1]
    assert json.loads((trained / "config.json").read_text())["epochs"] == 1
    with Image.open(trained / "training.png") as im:
        assert im.format == "PNG" and im.size[0] >= 400
    res = invoke("train", "--out", trained, "--n-scenes", "1", "--n-val-scenes", "1", "--scene-frames", "12",
                 "--epochs", "1", "--batches-per-epoch", "1", "--batch-size", "1", "--widths", "8,32",
                 "--segment-points", "32", "--model-points", "32", "--model-grid", "16", "--threads", "1",
                 "--probe-samples", "0")
    one_error_line(res, "other settings (widths)", "--restart")


@pytest.mark.slow  # starts processes or trains
def test_agent_track_eval_and_bench(trained, tiny, tmp_path):
    ckpt = trained / "final.pt"
    rrd = tmp_path / "a.rrd"
    res = invoke("track", "48", "--dataset", tiny, "--checkpoint", ckpt, "--frames", "all", "--max-frames", "3",
                 "--objects", "1", "--save", rrd, "--viz-level", "iteration", "--out", tmp_path / "t")
    one_error_line(res, "tracker ref needs a ref checkpoint", "holds a hybrid network", "--tracker trackagent")
    res = invoke("track", "48", "--dataset", tiny, "--tracker", "trackagent", "--checkpoint", ckpt, "--frames", "all",
                 "--max-frames", "3", "--objects", "1", "--save", rrd, "--viz-level", "iteration",
                 "--out", tmp_path / "t", "--overwrite", "--reinit", "auto:10,0.2,2,0.5")
    assert res.exit_code == 0, res.output
    from trackagent.score.records import read_records

    rows = read_records(tmp_path / "t")
    assert len(rows) == 3 and all(np.isfinite(r.step_size) for r in rows)
    cfg = json.loads((tmp_path / "t" / "config.json").read_text())
    assert cfg["tracker"] == "trackagent" and cfg["updater"]["checkpoint"] == str(ckpt)
    from conftest import read_rrd

    data = read_rrd(rrd)  # --viz-level iteration: every alignment iteration and the action distributions
    assert "/world/camera/objects/1/iteration" in data and any(k.startswith("/actions/1/rotation") for k in data)
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "trackagent,icp", "--checkpoint",
                 ckpt, "--frames", "all", "--max-frames", "2", "--out", tmp_path / "e")
    assert res.exit_code == 0, res.output
    assert "trackagent ADD" in res.output and "icp ADD" in res.output
    res = invoke("bench", "--trackers", "trackagent", "--checkpoint", ckpt, "--n-objects", "1,2", "--n-frames", "2", "--warmup", "1",
                 "--json", tmp_path / "b.json", "--plot", tmp_path / "b.png")
    assert res.exit_code == 0, res.output
    assert set(json.loads((tmp_path / "b.json").read_text())["objects"]) == {"1", "2"}


def test_agent_errors_are_one_line(tiny, tmp_path):
    one_error_line(invoke("track", "48", "--dataset", tiny, "--tracker", "reg", "--checkpoint", tmp_path / "nope.pt",
                          "--max-frames", "1"), "nope.pt not found", "trackagent train")
    (tmp_path / "bad.pt").write_bytes(b"garbage")
    one_error_line(invoke("track", "48", "--dataset", tiny, "--checkpoint", tmp_path / "bad.pt", "--max-frames", "1"),
                   "bad.pt is corrupt")
    res = invoke("eval", "--dataset", tiny, "--trackers", "icp", "--reinit", "auto:5,0.5,x,1")
    assert res.exit_code == 2 and "bad reinit policy" in res.output


def test_train_detector_and_track_with_it(tracked, tiny, tmp_path):
    from trackagent.score.records import read_records

    run, _, _ = tracked
    adds = sorted(r.add_mm for r in read_records(run))
    det = tmp_path / "det.json"
    res = invoke("train-detector", run, "--lost-mm", (adds[4] + adds[5]) / 2, "--detector-out", det)
    assert res.exit_code == 0, res.output
    assert "10 samples (5 lost" in res.output and det.is_file()
    assert "step" not in json.loads(det.read_text())["signals"]  # ICP reports no step size
    fired = {}
    for p_min in (0.5, 0.01):  # a bar these good frames stay under, and a low one that fires on them
        out = tmp_path / f"learned_{p_min}"
        res = invoke("track", "48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "4",
                     "--objects", "1", "--reinit", f"learned:{p_min}", "--detector", det, "--out", out)
        assert res.exit_code == 0, res.output
        cfg = json.loads((out / "config.json").read_text())
        assert cfg["reinit"] == f"learned:{p_min},1" and cfg["detector"] == str(det.resolve()) and cfg["detector_sha256"]
        rows = sorted(read_records(out), key=lambda r: r.index)
        # the policy read the detector: a frame re-initialises exactly when the one before it was judged lost
        fired[p_min] = [nxt.reinit for nxt in rows[1:]]
        assert fired[p_min] == [r.p_lost > p_min for r in rows[:-1]], [(r.index, r.p_lost, r.reinit) for r in rows]
    assert not any(fired[0.5]) and any(fired[0.01])
    one_error_line(invoke("track", "48", "--dataset", tiny, "--tracker", "icp", "--reinit", "learned",
                          "--detector", tmp_path / "none.json", "--out", tmp_path / "x"), "no loss detector at")


def test_track_prints_its_health_line(tracked):
    _, _, out = tracked
    line = " ".join(out.split())
    assert "10 object-frames: 10 updated" in line and "re-initialised" in line and "judged lost" in line
    assert "warning" not in line


def test_a_run_whose_segments_are_all_empty_exits_3_unless_forced(tiny, tmp_path):
    args = ("track", "seq48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "3",
            "--objects", "1", "--mask-scale", "1000")
    res = invoke(*args, "--out", tmp_path / "a")
    text = " ".join(res.output.split())
    assert res.exit_code == 3, res.output
    assert "no object-frame was updated (3 empty)" in text and "--force" in text
    res = invoke(*args, "--out", tmp_path / "b", "--force")
    assert res.exit_code == 0 and "warning" in " ".join(res.output.split())


def test_eval_warns_of_the_tracker_that_tracked_nothing(tiny, tmp_path):
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp", "--frames", "all",
                 "--max-frames", "3", "--mask-scale", "1000", "--out", tmp_path / "e")
    assert res.exit_code == 3 and "no object-frame was updated" in " ".join(res.output.split())
