"""The four tracebacks of issue 18, each now one clean line and the right exit code: a
zero-byte checkpoint, a truncated PNG inside a ``--source`` folder, ``bench --objects 0``,
``load ycbv-synth --scenes 60``."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from trackagent.agent.checkpoint import CheckpointError, load_checkpoint
from trackagent.score.records import read_records
from conftest import invoke



def clean(res, code: int, *needles: str) -> None:
    """Exit ``code``, no traceback, the message (one ``error:`` line for exit 1) holds ``needles``."""
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    if code == 1:
        assert len([ln for ln in res.output.splitlines() if ln.startswith("error:")]) == 1, res.output
    text = re.sub(r"[\s│╭╮╰╯─]+", " ", res.output)  # typer boxes usage errors
    for n in needles:
        assert n in text, res.output


def _source_args(root, folder):
    return ["--tracker", "icp", "--source", folder, "--intrinsics", folder / "intrinsics.json",
            "--model", root / "box.ply", "--init-pose", root / "init.json"]


def test_zero_byte_checkpoint(box_sources, tmp_path):
    z = tmp_path / "z.pt"
    z.write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        load_checkpoint(z)
    (tmp_path / "junk.pt").write_bytes(b"\0")  # a torch error whose message is empty or odd: still one line
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path / "junk.pt")
    root = box_sources[0]
    args = _source_args(root, root / "folder")
    args[1] = "trackagent"
    res = invoke("track", *args, "--checkpoint", z, "--out", tmp_path / "run")
    clean(res, 1, f"checkpoint {z} is empty")
    assert not (tmp_path / "run").exists()


def test_truncated_png_in_a_source_folder(box_sources, tmp_path):
    root = box_sources[0]
    folder = tmp_path / "folder"
    shutil.copytree(root / "folder", folder)
    bad = folder / "depth" / "000005.png"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) * 2 // 3])  # header intact: passes the size check, fails to decode
    out = tmp_path / "run"
    res = invoke("track", *_source_args(root, folder), "--out", out)
    clean(res, 1, str(bad), "truncated or corrupt")
    conf = json.loads((out / "config.json").read_text())
    assert conf["status"] == "failed" and "000005.png" in conf["error"]
    assert sorted({r.index for r in read_records(out / "records.csv")}) == [0, 1, 2, 3, 4]
    assert (out / "results.csv").is_file()  # the frames before the damage are kept


@pytest.mark.parametrize("objects", ["0", "0,2", "30"])
def test_bench_bad_object_counts(objects, tmp_path):
    res = invoke("bench", "--n-objects", objects, "--json", tmp_path / "b.json")
    clean(res, 2, "--n-objects", "1..21")
    assert not (tmp_path / "b.json").exists()


def test_load_test_scene_outside_the_split(tmp_path):
    res = invoke("load", "ycbv-synth", "--scenes", "60", "--out", tmp_path / "d")
    clean(res, 2, "--scenes", "48..59", "--split train")
    assert not (tmp_path / "d").exists()


# The newcomer trial of 2026-12-24 (issue 33): each input refused before any work, or applied.

@pytest.mark.parametrize("args, needle", [
    (["track", "48", "--points", "99999999999"], "--points"),
    (["demo", "own-object", "--width", "20000"], "--width"),
    (["train", "--widths", "0,0"], "at least one unit"),
    (["inspect", ".", "--margin", "-5"], "--margin"),
    (["eval", "--frames", "all", "--keyframes", "k.txt"], "--frames keyframes"),
])
def test_values_that_cannot_mean_what_they_say_are_usage_errors(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    clean(invoke(*args), 2, needle)


@pytest.mark.parametrize("option, value", [("--objects", "7"), ("--keyframes", "k.txt")])
def test_dataset_only_options_are_refused_with_a_source(box_sources, tmp_path, option, value):
    root = box_sources[0]
    res = invoke("track", *_source_args(root, root / "folder"), option, value, "--out", tmp_path / "run")
    clean(res, 2, option, "--source")
    assert not (tmp_path / "run").exists()


def test_seed_init_noise_and_detector_reach_a_source_run(box_sources, tmp_path):
    root = box_sources[0]
    args = _source_args(root, root / "folder")
    res = invoke("track", *args, "--max-frames", "2", "--seed", "5", "--init-noise", "3,4", "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    conf = json.loads((tmp_path / "a" / "config.json").read_text())
    assert (conf["seed"], conf["init_noise_deg"], conf["init_noise_mm"]) == (5, 3.0, 4.0)
    res = invoke("track", *args, "--max-frames", "2", "--out", tmp_path / "b")
    assert res.exit_code == 0, res.output
    from trackagent.data.bop import read_results_csv

    noisy, plain = (read_results_csv(tmp_path / d / "results.csv") for d in "ab")
    assert max(np.abs(n.cam_from_model - p.cam_from_model).max() for n, p in zip(noisy, plain)) > 1e-3  # noise applied
    not_a_detector = root / "box.ply"
    res = invoke("track", *args, "--reinit", "learned", "--detector", not_a_detector, "--out", tmp_path / "c")
    clean(res, 1, f"{not_a_detector} is not a loss detector file")  # the given file is read, not the shipped one


def test_bench_and_compare_do_not_replace_a_file_without_overwrite(tmp_path):
    mine = tmp_path / "mine.json"
    mine.write_text("my notes")
    clean(invoke("bench", "--n-objects", "1", "--n-frames", "1", "--warmup", "0", "--json", mine), 1, "--overwrite")
    clean(invoke("compare", tmp_path, "--json", mine), 1, "--overwrite")
    assert mine.read_text() == "my notes"


def test_inspect_says_a_run_without_ground_truth_has_no_add(box_sources, tmp_path):
    root = box_sources[0]
    res = invoke("track", *_source_args(root, root / "folder"), "--max-frames", "2", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    res = invoke("inspect", tmp_path / "run")
    assert res.exit_code == 0 and "no ground truth" in " ".join(res.output.split())


# The second newcomer trial of 2026-12-24 (issue 33): each input now refused, or no longer silent.

@pytest.mark.parametrize("args, needle", [
    (["track", "48", "--on-lost", "hold"], "--on-lost"),
    (["track", "48", "--viz-level", "iteration"], "--viz --save"),
    (["bench", "--load", "loaded"], "--profile"),
    (["eval", "--references", "30"], "--sweep"),
    (["play", ".", "--frame-id", ""], "frame"),
])
def test_options_that_would_be_ignored_are_usage_errors(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = invoke(*args)
    clean(res, 2, *needle.split())


@pytest.mark.parametrize("option, value", [("--frames", "all"), ("--dataset", "ycbv-replica")])
def test_dataset_options_are_refused_with_a_source(box_sources, tmp_path, option, value):
    root = box_sources[0]
    clean(invoke("track", *_source_args(root, root / "folder"), option, value, "--out", tmp_path / "r"), 2, option)


def _rows(n=3):
    from trackagent.score.records import RecordRow

    eye = np.eye(4)
    return [RecordRow(48, i + 1, i, 1, False, "", "", 1.0, 100, 5.0, 4.0, 1.0, 1.0, 1.0, 3.0, eye, eye)
            for i in range(n)]


def test_records_with_negative_errors_or_duplicates_are_refused_and_a_bom_is_read(tmp_path):
    from dataclasses import replace

    from trackagent.score.records import read_records, write_records

    path = tmp_path / "records.csv"
    write_records(path, _rows())
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))  # a spreadsheet's re-save
    assert len(read_records(path)) == 3
    write_records(path, _rows() + _rows()[:1])
    with pytest.raises(Exception, match="more than once"):
        read_records(path)
    write_records(path, [replace(r, add_mm=-5.0) for r in _rows()])
    with pytest.raises(Exception, match="negative error"):
        read_records(path)


def test_a_detector_is_not_fitted_on_almost_one_class(tmp_path):
    from trackagent.score.records import write_records
    from trackagent.train.detector import train_detector

    path = tmp_path / "records.csv"
    write_records(path, _rows(30))  # every sample tracked (ADD 5 mm), none lost
    with pytest.raises(ValueError, match="at least 5 lost"):
        train_detector([path], lost_mm=30)


def test_results_init_with_translations_in_metres_is_refused(tmp_path):
    from trackagent.data.bop import ResultRow, write_results_csv
    from trackagent.track.reinit import ResultsSource

    T = np.eye(4)
    T[:3, 3] = (0.0001, 0.0002, 0.0008)  # 0.8 m written as if mm: read back as 0.8 mm
    write_results_csv(tmp_path / "r.csv", [ResultRow(48, 1, 1, 1.0, T, -1.0)])
    with pytest.raises(ValueError, match="t in metres"):
        ResultsSource(tmp_path / "r.csv").check_covers(48, 1, [1])


def test_the_viewer_refuses_one_port_for_both_servers():
    from trackagent.viewers.serve import ServeConfig, ViewerError, check_serve

    with pytest.raises(ViewerError, match="two ports"):
        check_serve(ServeConfig(web_port=9876, grpc_port=9876))


def test_a_folder_camera_file_with_per_image_intrinsics_is_refused(tmp_path):
    from trackagent.data.sources import SourceError, read_intrinsics

    k = [266.7, 0, 80, 0, 266.7, 60, 0, 0, 1]
    k2 = [533.4, 0, 80, 0, 266.7, 60, 0, 0, 1]
    (tmp_path / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": k}, "1": {"cam_K": k2}}))
    with pytest.raises(SourceError, match="image 1's cam_K differs"):
        read_intrinsics(tmp_path / "scene_camera.json")


def test_export_inspect_plots_and_archive_checksum_do_not_replace_or_skip(box_sources, tmp_path):
    mine = tmp_path / "mine.pt"
    mine.write_bytes(b"my weights")
    clean(invoke("train", "--out", tmp_path / "t", "--export", mine), 1, "--overwrite")
    assert mine.read_bytes() == b"my weights"
    root = box_sources[0]
    run = tmp_path / "run"
    assert invoke("track", *_source_args(root, root / "folder"), "--max-frames", "2", "--out", run).exit_code == 0
    (run / "plots").mkdir()
    (run / "plots" / "obj01_scene00.png").write_bytes(b"my figure")
    clean(invoke("inspect", run, "--plots"), 2, "trackagent did not write it")
    assert (run / "plots" / "obj01_scene00.png").read_bytes() == b"my figure"
    archive = tmp_path / "a.zip"
    archive.write_bytes(b"not checked before")
    clean(invoke("load", "ycbv", "--archive", archive, "--sha256", "0" * 64, "--out", tmp_path / "y"), 1, "checksum mismatch")


def test_calibrate_auto_refuses_another_checkpoint_than_the_run_s(tmp_path):
    import typer

    from trackagent.cli.train import _check_run_used

    (tmp_path / "config.json").write_text(json.dumps({"status": "complete", "updater": {"checkpoint_sha256": "0" * 64}}))
    other = tmp_path / "x.pt"
    other.write_bytes(b"another network")
    with pytest.raises(typer.BadParameter, match="not the checkpoint the run"):
        _check_run_used(tmp_path, other)


def test_a_dataset_whose_depth_scale_is_wrong_is_refused_at_its_first_frame(tiny, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(tiny, ds)
    cams = ds / "test" / "000048" / "scene_camera.json"
    table = json.loads(cams.read_text())
    for entry in table.values():
        entry["depth_scale"] = entry.get("depth_scale", 1.0) * 10  # 10x too deep
    cams.write_text(json.dumps(table))
    clean(invoke("track", "48", "--dataset", ds, "--tracker", "icp", "--frames", "all", "--max-frames", "2",
                 "--out", tmp_path / "r"), 1, "10x the rendered depth", "depth_scale")


def test_a_replica_of_a_scene_whose_camera_table_lacks_an_image_is_refused(tiny, tmp_path):
    scene = tmp_path / "000048"
    shutil.copytree(tiny / "test" / "000048", scene)
    cams = json.loads((scene / "scene_camera.json").read_text())
    del cams["2"]
    (scene / "scene_camera.json").write_text(json.dumps(cams))
    res = invoke("load", "replica", "--poses", scene, "--frames", "all", "--out", tmp_path / "rep")
    clean(res, 1, "image(s) [2]", "scene_camera.json lacks")


# The third newcomer trial of 2026-12-24 (issue 33): tracebacks, ignored options and a hang,
# each now refused before any work with one line, or said.

@pytest.mark.parametrize("args, needles", [
    (["bench", "--device", "tpu"], ["--device", "use cpu, cuda or cuda:N"]),
    (["train", "--device", "cuda:x"], ["--device", "use cpu, cuda or cuda:N"]),
    (["load", "ycbv-synth", "--seed", "-1"], ["--seed"]),
    (["train", "--seed", "-1"], ["--seed"]),
    (["track", "48", "--seed", "-2"], ["--seed"]),
    (["track", "48", "--threads", "1000000"], ["--threads"]),
    (["play", ".", "--start-stamp", "nan"], ["--start-stamp", "int32 seconds"]),
    (["play", ".", "--start-stamp", "1e30"], ["--start-stamp", "int32 seconds"]),
    (["play", ".", "--start-stamp", "-1"], ["--start-stamp", "int32 seconds"]),
    (["track", "48", "--serve-seconds", "3"], ["--serve-seconds", "without --viz"]),
    (["track", "48", "--serve"], ["--serve", "without --viz"]),
    (["track", "48", "--bind", "0.0.0.0"], ["--bind", "without --viz"]),
    (["track", "--source", ".", "--init", "gt"], ["--init", "no ground truth"]),
    (["inspect", ".", "--save", "x.rrd"], ["--save", "without --open K"]),
    (["inspect", ".", "--margin", "3"], ["--margin", "without --open K"]),
    (["inspect", ".", "--bind", "0.0.0.0"], ["--bind", "without --open K"]),
    (["inspect", ".", "--open", "0", "--save", "x.rrd", "--bind", "0.0.0.0"], ["--bind", "not served"]),
    (["demo", "own-object", "--width", "33", "--height", "32"], ["fy / fx = 1.29", "43x32"]),
    (["demo", "own-object", "--tracker", "nope"], ["--tracker", "unknown tracker"]),
    (["track", "48", "--out", ""], ["--out", "an empty value"]),
    (["load", "ycbv-synth", "--out="], ["--out", "an empty value"]),
])
def test_inputs_of_the_third_trial_are_usage_errors(args, needles, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    clean(invoke(*args), 2, *needles)
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


def test_a_cuda_device_on_a_machine_without_one_is_refused_by_cli_and_library(tmp_path):
    import torch

    from trackagent.run.registry import make_updater
    from trackagent.runtime import DeviceError, check_device

    assert check_device("cpu") == "cpu"
    for bad in ("tpu", "cpu:0", "cuda:-1", ""):
        with pytest.raises(DeviceError, match="use cpu, cuda or cuda:N"):
            check_device(bad)
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    with pytest.raises(DeviceError, match="sees no CUDA device"):
        check_device("cuda")
    with pytest.raises(DeviceError, match="sees no CUDA device"):
        make_updater("ref", device="cuda")  # the shipped checkpoint: no torch AssertionError
    clean(invoke("bench", "--device", "cuda", "--json", tmp_path / "b.json"), 2, "sees no CUDA device", "use cpu")


def test_negative_seeds_and_too_many_threads_are_refused_by_the_library():
    from trackagent.data.synth import SynthConfig
    from trackagent.runtime import MAX_THREADS, ThreadsError, set_threads
    from trackagent.track.config import TrackerConfig
    from trackagent.train.config import TrainConfig

    for make in (lambda: TrackerConfig(seed=-1), lambda: SynthConfig(seed=-3), lambda: TrainConfig(seed=-1)):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            make()
    with pytest.raises(ThreadsError, match=f"1..{MAX_THREADS}"):
        set_threads(MAX_THREADS + 1)


def test_a_ros_stamp_outside_int32_seconds_is_refused_not_wrapped():
    from trackagent.data.sources.ros_messages import MAX_STAMP_S, stamp_parts

    assert stamp_parts(MAX_STAMP_S) == (MAX_STAMP_S, 0)
    for bad in (MAX_STAMP_S + 1.0, -0.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="int32 seconds"):
            stamp_parts(bad)


def test_one_mesh_path_is_one_model_not_its_characters(box_sources):
    from trackagent.api import load_models

    root = box_sources[0]
    for spec in (str(root / "box.ply"), root / "box.ply"):
        models = load_models(spec)
        assert list(models) == [1] and models[1].vertices.shape[1] == 3
    assert list(load_models({np.int64(7): root / "box.ply"})) == [7]
    for bad in ({"a": root / "box.ply"}, {"1": root / "box.ply"}, {True: root / "box.ply"}):
        with pytest.raises(ValueError, match="keys of a mapping are object ids"):
            load_models(bad)


def test_a_local_ray_with_ray_address_set_is_refused_not_joined(monkeypatch):
    from trackagent.eval.executors import ExecutorError, check_executor, parse_executor

    monkeypatch.setenv("RAY_ADDRESS", "10.255.255.1:6379")  # unreachable: Ray would retry without end
    with pytest.raises(ExecutorError, match="RAY_ADDRESS is set .* ray:auto"):
        check_executor(parse_executor("ray"))


@pytest.mark.parametrize("value, needle", [("relative/dir", "relative path"), ("FILE", "is a file")])
def test_a_bad_worker_data_folder_is_refused_before_any_job(tiny, tmp_path, monkeypatch, value, needle):
    if value == "FILE":
        value = str(tmp_path / "f")
        (tmp_path / "f").write_text("")
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp", "--worker-data", "render",
                 "--out", tmp_path / "e", TRACKAGENT_WORKER_DATA=value)
    clean(res, 1, "TRACKAGENT_WORKER_DATA", needle)


@pytest.mark.parametrize("option", ["--intrinsics", "--init-pose"])
def test_a_folder_given_for_a_file_says_so(box_sources, tmp_path, option):
    root = box_sources[0]
    args = _source_args(root, root / "folder")
    args[args.index(option) + 1] = tmp_path  # a folder that exists
    clean(invoke("track", *args, "--out", tmp_path / "run"), 1, f"{tmp_path} is a directory, not a file")


def test_the_demo_reads_its_checkpoint_before_rendering(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\0")
    clean(invoke("demo", "own-object", "--checkpoint", bad, "--out", tmp_path / "d"), 1, "corrupt")
    assert not (tmp_path / "d").exists()


def test_a_depth_scale_wrong_on_one_image_mid_sequence_is_refused(tiny, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(tiny, ds)
    cams = ds / "test" / "000048" / "scene_camera.json"
    table = json.loads(cams.read_text())
    table["5"]["depth_scale"] *= 10  # image 5 only: the first frame's check passes
    cams.write_text(json.dumps(table))
    args = ["track", "48", "--dataset", ds, "--tracker", "icp", "--frames", "all"]
    res = invoke(*args, "--out", tmp_path / "r")
    clean(res, 1, "scene 48 image 5", "x the", "depth units changed", "--force")
    assert sorted({r.im_id for r in read_records(tmp_path / "r" / "records.csv")}) == [1, 2, 3, 4]  # kept
    assert json.loads((tmp_path / "r" / "config.json").read_text())["status"] == "failed"
    res = invoke(*args, "--force", "--out", tmp_path / "forced")
    assert res.exit_code == 0, res.output


def test_depth_jumps_pass_the_motion_of_a_sequence_and_catch_a_units_change():
    from trackagent.track.plausibility import DepthJumps

    jumps = DepthJumps()
    depth = np.full((48, 64), 0.8, np.float32)
    for k in range(20):  # the camera backs off 2.5x over 20 frames: no unit change
        assert jumps.check(depth * (1 + 1.5 * k / 19), f"image {k}") is None
    assert jumps.check(depth * 2.0 * 10, "image 20") is not None  # a 10x jump
    assert DepthJumps().check(np.zeros((8, 8), np.float32), "empty") is None


def test_a_dataset_given_by_path_with_its_own_meshes_says_they_are_not_read(tiny, tmp_path):
    from trackagent.data.catalog import own_meshes_note

    assert (tiny / "models").is_dir()
    assert "are not read" in own_meshes_note(tiny)
    assert own_meshes_note(tmp_path) is None
    res = invoke("track", "48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "2",
                 "--out", tmp_path / "r")
    assert res.exit_code == 0 and "are not read" in " ".join(res.output.split()), res.output


def test_an_archive_of_only_the_annotations_is_refused(tiny, tmp_path):
    import zipfile

    archive = tmp_path / "ann.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for f in (tiny / "test" / "000048").glob("*.json"):
            zf.write(f, f"ycbv/test/000048/{f.name}")
    clean(invoke("load", "ycbv", "--archive", archive, "--out", tmp_path / "y"), 1, "no depth/ images")
    assert not (tmp_path / "y").exists()


# The fourth newcomer trial of 2026-12-24 (issue 33, 141 inputs): each case now refused or said.

@pytest.mark.parametrize("args, needles", [
    (["eval", "--sweep", "vis_min=0.3:0.5:2", "--reinit", "every:7"], ["--reinit", "a sweep evaluates"]),
    (["train", "--no-ppo", "--value-coef", "2"], ["--value-coef", "--no-ppo turns off"]),
    (["node", "--model", "m.ply", "--intrinsics", "k.json", "--info-topic", "/cam/info"],
     ["--info-topic", "reads no CameraInfo"]),
    (["eval", "--seeds", "0,0"], ["--seeds", "0 named twice"]),
])
def test_inputs_of_the_fourth_trial_are_usage_errors(args, needles, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    clean(invoke(*args), 2, *needles)


def test_every_n_on_a_live_source_holding_its_pose_is_refused(box_sources, tmp_path):
    import trackagent

    root = box_sources[0]
    args = _source_args(root, root / "folder")
    clean(invoke("track", *args, "--reinit", "every:2", "--out", tmp_path / "r"), 2, "--reinit", "would be 'lost'")
    with pytest.raises(ValueError, match="every:2: re-initialises on a schedule"):
        trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=root / "init.json",
                                           reinit="every:2")
    trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=root / "init.json",
                                       reinit="every:2", on_lost="init-pose")  # re-reads the pose: taken


def test_the_api_refuses_a_tracker_name_as_updater_another_image_size_and_takes_stacked_poses(box_sources):
    import trackagent
    from trackagent.data.sources import make_frame
    from conftest import K

    root, _, poses, depths = box_sources
    with pytest.raises(TypeError, match="use Tracker.from_checkpoint"):
        trackagent.Tracker([root / "box.ply"], "icp")
    trk = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0])
    trk.step(make_frame(0, depths[0], K))
    half = K.copy()
    half[:2] /= 2
    with pytest.raises(trackagent.sources.SourceError, match="a 16x12 depth image after 32x24 ones|depth image after"):
        trk.step(make_frame(1, depths[1][::2, ::2], half))
    two = trackagent.Tracker.from_checkpoint([root / "box.ply", root / "box.ply"], tracker="icp",
                                             init_pose=np.stack([poses[0], poses[0]]))
    assert sorted(two.source.poses) == [1, 2]
    with pytest.raises(ValueError, match="3 poses for 2 model"):
        trackagent.Tracker.from_checkpoint([root / "box.ply"] * 2, tracker="icp", init_pose=np.stack([poses[0]] * 3))


def test_a_checkpoint_for_icp_is_refused_and_bench_records_what_it_timed(tmp_path):
    from trackagent.errors import EvalError
    from trackagent.run.registry import make_updater

    with pytest.raises(EvalError, match="takes no checkpoint"):
        make_updater("icp", checkpoint="x.pt")
    clean(invoke("bench", "--trackers", "icp", "--checkpoint", tmp_path / "x.pt", "--json", tmp_path / "b.json"), 1,
          "takes no checkpoint")
    res = invoke("bench", "--trackers", "icp", "--n-objects", "1", "--n-frames", "1", "--warmup", "0",
                 "--json", tmp_path / "b.json")
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "b.json").read_text())["tracker"] == "icp"


def test_auto_on_icp_is_recorded_as_the_visibility_part_that_acts():
    from conftest import box_model

    from trackagent.run.registry import make_updater
    from trackagent.track.loop import TrackingLoop
    from trackagent.track.policies import VisibilityTrigger, parse_reinit_policy

    loop = TrackingLoop({1: box_model(1)}, make_updater("icp"), parse_reinit_policy("auto:10,0.3,5,0.06+budget:30"))
    assert isinstance(loop.policy, VisibilityTrigger) and str(loop.policy) == "visibility:10,0.3+budget:30"


def test_an_intrinsics_file_gives_its_depth_scale_and_refuses_another_image_size(box_sources, tmp_path):
    from trackagent.data.sources.folder import DepthFolder

    root = box_sources[0]
    folder = tmp_path / "f"
    shutil.copytree(root / "folder", folder)
    cam = json.loads((folder / "intrinsics.json").read_text())
    (folder / "intrinsics.json").write_text(json.dumps({**cam, "depth_scale": 1.0}))
    assert "from " + str(folder / "intrinsics.json") in DepthFolder(folder).description.replace("depth scale 1 mm/unit ", "")
    (folder / "intrinsics.json").write_text(json.dumps({**cam, "width": 640, "height": 480}))
    with pytest.raises(Exception, match="intrinsics of 640x480 images, but the depth images"):
        DepthFolder(folder)


def test_a_mesh_far_larger_than_an_object_warns_naming_the_units(box_sources, caplog):
    from trackagent.data.objects import load_mesh_object

    root = box_sources[0]
    load_mesh_object(root / "box.ply", "in")  # a 100 mm box read as inches: 2.54 m across
    assert "larger than most objects" in caplog.text and "--model-units mm: 100 mm" in caplog.text


def test_a_dangling_out_link_and_a_camera_path_file_are_said(box_sources, tmp_path):
    root = box_sources[0]
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "gone")
    clean(invoke("track", *_source_args(root, root / "folder"), "--out", link), 1, "symbolic link", "does not exist")
    traj = tmp_path / "0001.txt"
    traj.write_text("0 0 0 0 0 0 0 1\n")
    clean(invoke("train", "--camera-paths", traj, "--out", tmp_path / "t"), 1, "is a file: give the folder")


@pytest.fixture(scope="module")
def icp_gn_eval(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("trial4") / "ev"
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp,gn", "--frames", "all",
                 "--max-frames", "3", "--out", out)
    assert res.exit_code == 0, res.output
    return out


def test_sweeps_resume_only_their_own_settings_and_overwrite_clears_an_eval(tiny, icp_gn_eval, tmp_path):
    ev = tmp_path / "ev"
    shutil.copytree(icp_gn_eval, ev)
    base = ["eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp", "--frames", "all", "--max-frames", "3",
            "--references", "30"]
    clean(invoke(*base, "--sweep", "vis_min=0.3:0.5:2", "--out", ev, "--resume"), 1, "holds an eval or track run")
    res = invoke(*base, "--sweep", "vis_min=0.3:0.5:2", "--out", ev, "--overwrite")
    assert res.exit_code == 0, res.output
    assert not list(ev.glob("records_*.csv")) and not (ev / "config.json").exists()  # the eval's files are gone
    setting = json.loads(next(ev.glob("runs/*/config.json")).read_text())
    assert setting["dataset"] == str(tiny.resolve())  # as an eval records it: compare pairs them
    clean(invoke(*base, "--sweep", "vis_min=0.6:0.8:2", "--out", ev, "--resume"), 1, "other settings", "sweeps")
    clean(invoke(*base[:-2], "--max-frames", "4", "--references", "30", "--sweep", "vis_min=0.3:0.5:2", "--out", ev,
                 "--resume"), 1, "other settings", "max_frames")
    clean(invoke("inspect", ev, "--tracker", "icp"), 2, "is a sweep", "--tracker")


def test_inspect_save_keeps_an_existing_recording_without_overwrite(icp_gn_eval, tmp_path):
    mine = tmp_path / "mine.rrd"
    mine.write_bytes(b"my recording")
    clean(invoke("inspect", icp_gn_eval, "--tracker", "icp", "--threshold-mm", "0", "--open", "0", "--save", mine),
          1, "exists; pass --overwrite")
    assert mine.read_bytes() == b"my recording"


def test_train_detector_counts_a_table_once_and_one_tracker(icp_gn_eval, tmp_path):
    out = tmp_path / "d.json"
    clean(invoke("train-detector", icp_gn_eval, icp_gn_eval, "--tracker", "icp", "--detector-out", out), 2,
          "are one records table")
    clean(invoke("train-detector", icp_gn_eval / "records_icp.csv", icp_gn_eval / "records_gn.csv",
                 "--detector-out", out), 2, "one tracker's rollouts", "gn, icp")
    assert not out.exists()


def test_a_detector_of_another_tracker_is_warned(box_sources, tmp_path):
    from trackagent.track.detector import LossDetector

    det = tmp_path / "det.json"
    LossDetector(("visibility",), (0.5,), (0.1,), (-1.0,), 0.0, 30.0, tracker="gn").save(det)
    root = box_sources[0]
    res = invoke("track", *_source_args(root, root / "folder"), "--reinit", "learned", "--detector", det,
                 "--out", tmp_path / "r")
    assert "fitted on gn rollouts" in " ".join(res.output.split()), res.output


# The fifth newcomer trial of 2026-12-24 (issue 33, 99 inputs: 92 clean, 5 silent, 2 misleading).

@pytest.mark.parametrize("args, needles", [
    (["train-detector", ".", "--l2", "inf"], ["--l2", "finite"]),
    (["node", "--model", "m.ply", "--viz-level", "iteration"], ["--viz-level", "--viz / --save"]),
])
def test_inputs_of_the_fifth_trial_are_usage_errors(args, needles, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    clean(invoke(*args), 2, *needles)


def test_an_intrinsics_file_whose_k_and_fx_disagree_is_refused(tmp_path):
    from trackagent.data.sources import SourceError
    from trackagent.data.sources.intrinsics import read_intrinsics

    f = tmp_path / "k.json"
    K = [[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]]
    f.write_text(json.dumps({"K": K, "fx": 500.0, "fy": 500.0, "cx": 80, "cy": 60}))
    assert read_intrinsics(f)[0, 0] == 500.0  # the same camera twice: taken
    f.write_text(json.dumps({"K": K, "fx": 266.7, "fy": 266.9, "cx": 77.9, "cy": 60}))
    with pytest.raises(SourceError, match="K and fx, fy, cx, cy give different intrinsics"):
        read_intrinsics(f)


def test_a_detector_with_non_finite_numbers_is_refused(tmp_path):
    from trackagent.errors import EvalError
    from trackagent.track.detector import LossDetector, load_detector

    bad = tmp_path / "nan.json"
    bad.write_text(json.dumps({"kind": "trackagent-loss-detector", "signals": ["visibility"], "mean": [0.5],
                               "scale": [0.1], "weights": [float("nan")], "bias": 0.0, "lost_mm": 30.0}))
    with pytest.raises(EvalError, match="non-finite numbers"):
        load_detector(bad, "icp")
    with pytest.raises(ValueError, match="non-finite"):
        LossDetector(("visibility",), (0.5,), (0.1,), (1.0,), float("inf"), 30.0)


def test_the_api_refuses_another_camera_mid_stream_and_a_refused_first_frame_sets_nothing(box_sources):
    import trackagent
    from trackagent.data.sources import make_frame
    from conftest import K

    root, _, poses, depths = box_sources
    trk = trackagent.Tracker.from_checkpoint([root / "box.ply"], tracker="icp", init_pose=poses[0])
    with pytest.raises(trackagent.sources.SourceError):
        trk.step(make_frame(0, depths[0][:10, :10], K))  # refused at its first-frame checks
    trk.step(make_frame(0, depths[0], K))  # a right frame after it is not "after 10x10 ones"
    other = K.copy()
    other[0, 0] *= 1.1
    with pytest.raises(trackagent.sources.SourceError, match="intrinsics K differ from the first frame's"):
        trk.step(make_frame(1, depths[1], other))


def test_eval_resume_into_a_track_run_says_what_the_folder_holds(box_sources, tiny, tmp_path):
    root = box_sources[0]
    run = tmp_path / "run"
    assert invoke("track", *_source_args(root, root / "folder"), "--max-frames", "2", "--out", run).exit_code == 0
    res = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "icp", "--frames", "all", "--max-frames", "2",
                 "--out", run, "--resume")
    clean(res, 1, "holds a track run, not an eval", "--overwrite would delete it")


# The sixth newcomer trial of 2026-12-24 (issue 33).

def test_a_signal_during_teardown_after_the_work_ends_quietly():
    import subprocess
    import sys

    code = ("import atexit, os, signal, time\n"
            "from trackagent.cli import signals\n"
            "signals.install()\n"
            "signals.quiet_teardown()\n"
            "atexit.register(lambda: (os.kill(os.getpid(), signal.SIGTERM), time.sleep(2)))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 143 and "Traceback" not in res.stderr, res.stderr  # SIGTERM's code, no traceback


def test_a_download_url_that_is_not_a_url_is_one_line(tmp_path):
    from trackagent.data.datasets import DatasetError, download

    with pytest.raises(DatasetError, match="could not download not a url: unknown url type"):
        download("not a url", tmp_path / "f.zip")
    clean(invoke("load", "ycbv", "--url", "not a url", "--out", tmp_path / "y"), 1, "unknown url type")


@pytest.mark.parametrize("args, needles", [
    (["track", "48", "--detector", "d.json"], ["--detector", "reads no loss detector"]),
    (["eval", "--reinit", "every:30", "--detector", "d.json"], ["--detector", "reads no loss detector"]),
    (["train", "--value-coef", "inf"], ["--value-coef", "finite"]),
    (["track", "48", "--init", "results:r.csv", "--poses-out", "r.csv"], ["--poses-out", "reads its poses from"]),
])
def test_inputs_of_the_sixth_trial_are_usage_errors(args, needles, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    clean(invoke(*args), 2, *needles)


def test_train_refuses_a_track_run_folder(box_sources, tmp_path):
    root = box_sources[0]
    run = tmp_path / "run"
    assert invoke("track", *_source_args(root, root / "folder"), "--max-frames", "2", "--out", run).exit_code == 0
    before = (run / "config.json").read_text()
    clean(invoke("train", "--out", run), 1, "holds a track run, not a training run")
    assert (run / "config.json").read_text() == before


def test_api_sources_import_as_a_module_and_an_updater_of_none_is_named():
    import trackagent
    from trackagent.sources import make_frame, open as open_source  # noqa: F401

    assert trackagent.sources.make_frame is make_frame
    with pytest.raises(TypeError, match="the second argument is a pose updater, got None"):
        trackagent.Tracker(["m.ply"], None)


def test_calibrate_says_when_the_window_is_longer_than_the_reinit_interval():
    from trackagent.eval.calibrate import calibrate_step_max

    rows = _rows(6)
    rows = [dataclasses_replace(r, step_size=0.01, reinit=r.index % 3 == 0) for r in rows]  # every:3
    with pytest.raises(ValueError, match="no 5 in a row between two reinits.*every:N with N > 5"):
        calibrate_step_max(rows, {1: 100.0}, window=5)


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_compare_pairs_an_eval_and_a_track_run_of_the_same_objects(tiny, tmp_path):
    base = ["--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "2"]
    assert invoke("track", "48", *base, "--out", tmp_path / "t").exit_code == 0
    ev = invoke("eval", "--dataset", tiny, "--scenes", "48", "--trackers", "gn", "--frames", "all", "--max-frames", "2",
                "--out", tmp_path / "e")
    assert ev.exit_code == 0, ev.output
    res = invoke("compare", tmp_path / "t", tmp_path / "e")
    assert res.exit_code == 0 and "gn" in res.output and "icp" in res.output, res.output


# The seventh newcomer trial of 2026-12-24 (issue 33, 68 inputs: 66 clean, 2 silent).

def test_a_folder_with_depth_images_at_the_top_and_in_depth_is_refused(box_sources, tmp_path):
    from trackagent.data.sources import SourceError
    from trackagent.data.sources.folder import DepthFolder

    root = box_sources[0]
    folder = tmp_path / "both"
    shutil.copytree(root / "folder", folder)
    if not (folder / "depth").is_dir():
        (folder / "depth").mkdir()
        for p in folder.glob("*.png"):
            shutil.copy(p, folder / "depth" / p.name)
    else:
        for p in list((folder / "depth").glob("*.png"))[:2]:
            shutil.copy(p, folder / f"top_{p.name}")
    with pytest.raises(SourceError, match="depth images both in it"):
        DepthFolder(folder)


def test_compare_refuses_runs_of_one_object_id_with_different_meshes(box_sources, tiny, tmp_path):
    base = ["48", "--dataset", tiny, "--tracker", "icp", "--frames", "all", "--max-frames", "2", "--objects", "1"]
    assert invoke("track", *base, "--out", tmp_path / "a").exit_code == 0
    own = invoke("track", *base, "--model", f"1={box_sources[0] / 'box.ply'}", "--out", tmp_path / "b", "--force")
    assert own.exit_code in (0, 3), own.output
    clean(invoke("compare", tmp_path / "a", tmp_path / "b"), 1, "not paired samples", "meshes")
