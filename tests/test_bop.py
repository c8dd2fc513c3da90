"""BOP read/write, results CSV and keyframe lists on tiny generated scenes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from trackagent.data.bop import (
    BopDataset,
    BopError,
    BopScene,
    ResultRow,
    SceneFrame,
    read_keyframe_file,
    read_results_csv,
    write_models_info,
    write_results_csv,
    write_scene,
)
from trackagent.data.frame import CameraInfo, ObjectAnnotation
from trackagent.data.objects import ObjectModel

H, W = 24, 32
K = np.array([[40.0, 0, 16], [0, 41.0, 12], [0, 0, 1]])


def _pose(seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform([-0.1, -0.1, 0.5], [0.1, 0.1, 1.0])
    return T


def make_frames(n: int = 2, shape: tuple[int, int] = (H, W)) -> list[SceneFrame]:
    """``n`` frames with two annotated objects, masks and a camera pose."""
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        depth = rng.uniform(0.3, 1.5, shape).astype(np.float32)
        depth[0, :5] = 0.0
        masks = (depth > 0.9, depth < 0.5)
        gt = (ObjectAnnotation(obj_id=5, cam_from_model=_pose(10 * i), visib_fract=0.75),
              ObjectAnnotation(obj_id=2, cam_from_model=_pose(10 * i + 1)))
        camera = CameraInfo(K=K, depth_scale=0.1, cam_from_world=_pose(100 + i))
        frames.append(SceneFrame(im_id=i + 1, camera=camera, depth=depth, gt=gt, masks_visib=masks))
    return frames


@pytest.fixture
def dataset_root(tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    write_scene(root / "test" / "000007", make_frames(), keyframes=[2])
    return root


def test_round_trip(dataset_root: Path) -> None:
    ds = BopDataset(dataset_root)
    assert ds.split == "test" and ds.scene_ids() == [7]
    scene = ds.scene(7)
    assert scene is ds.scene(7)  # parsed once, cached
    assert scene.im_ids == [1, 2] and scene.keyframes == [2] and scene.obj_ids() == [2, 5]
    for src in make_frames():
        frame = scene.frame(src.im_id)
        assert frame.scene_id == 7 and frame.depth.dtype == np.float32 and frame.depth.shape == (H, W)
        np.testing.assert_allclose(frame.depth, src.depth, atol=0.05e-3 + 1e-6)  # 0.1 mm units
        assert (frame.depth[0, :5] == 0).all()
        np.testing.assert_allclose(frame.K, K)
        assert frame.camera.depth_scale == 0.1
        np.testing.assert_allclose(frame.camera.cam_from_world, src.camera.cam_from_world, atol=1e-12)
        assert [a.obj_id for a in frame.gt] == [5, 2]
        for got, want in zip(frame.gt, src.gt):
            np.testing.assert_allclose(got.cam_from_model, want.cam_from_model, atol=1e-12)
        assert frame.gt[0].visib_fract == 0.75 and frame.gt[1].visib_fract is None
        for k, mask in enumerate(src.masks_visib):
            np.testing.assert_array_equal(scene.mask_visib(src.im_id, k), mask)
        assert scene.mask_visib(src.im_id, 2) is None
    info = json.loads((scene.path / "scene_gt_info.json").read_text())
    assert info["1"][0]["px_count_visib"] == int(make_frames()[0].masks_visib[0].sum())
    gt_mm = json.loads((scene.path / "scene_gt.json").read_text())["1"][0]["cam_t_m2c"]
    np.testing.assert_allclose(gt_mm, make_frames()[0].gt[0].cam_from_model[:3, 3] * 1000)


def test_scene_frame_reads_back_what_was_written_with_its_masks(dataset_root: Path) -> None:
    scene = BopDataset(dataset_root).scene(7)
    for src in make_frames():
        got = scene.scene_frame(src.im_id)
        assert got.im_id == src.im_id and [a.obj_id for a in got.gt] == [5, 2]
        np.testing.assert_allclose(got.depth, src.depth, atol=0.05e-3 + 1e-6)
        assert len(got.masks_visib) == 2
        for mask, want in zip(got.masks_visib, src.masks_visib):
            np.testing.assert_array_equal(mask, want)
    (scene.path / "mask_visib" / "000002_000001.png").unlink()
    with pytest.raises(BopError, match="000002_000001.png is missing"):
        scene.scene_frame(2)


def test_depth_png_encoding(tmp_path: Path) -> None:
    depth = np.array([[0.0, 0.00004, 0.00006, 1.0], [7.0, 6.5535, 0.5, 0.25]])
    frame = SceneFrame(im_id=0, camera=CameraInfo(K=K, depth_scale=0.1), depth=depth)
    write_scene(tmp_path / "test" / "000000", [frame], depth_scale=0.1)
    raw = np.asarray(Image.open(tmp_path / "test" / "000000" / "depth" / "000000.png"))
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, [[0, 0, 1, 10000], [65535, 65535, 5000, 2500]])
    assert not (tmp_path / "test" / "000000" / "scene_gt_info.json").exists()  # no masks, no visib


def test_write_is_atomic(tmp_path: Path) -> None:
    frames = make_frames()

    def failing():
        yield frames[0]
        raise RuntimeError("renderer crashed")

    scene_dir = tmp_path / "test" / "000001"
    with pytest.raises(RuntimeError, match="renderer crashed"):
        write_scene(scene_dir, failing())
    assert list((tmp_path / "test").iterdir()) == []  # no scene, no staging folder

    write_scene(scene_dir, frames)
    with pytest.raises(RuntimeError):
        write_scene(scene_dir, failing())
    assert sorted(p.name for p in (tmp_path / "test").iterdir()) == ["000001"]  # old scene kept
    assert BopScene(scene_dir, 1).im_ids == [1, 2]


def test_writer_rejects_bad_frames(tmp_path: Path) -> None:
    good = make_frames(1)[0]
    nan = SceneFrame(im_id=1, camera=good.camera, depth=np.full((H, W), np.nan))
    with pytest.raises(BopError, match="NaN"):
        write_scene(tmp_path / "s", [nan])
    small = SceneFrame(im_id=2, camera=good.camera, depth=np.ones((H, W - 1)))
    with pytest.raises(BopError, match="first frame"):
        write_scene(tmp_path / "s", [good, small])
    with pytest.raises(BopError, match="keyframes"):
        write_scene(tmp_path / "s", [good], keyframes=[9])
    with pytest.raises(BopError, match="no frames"):
        write_scene(tmp_path / "s", [])
    assert list(tmp_path.iterdir()) == []  # no scene, no staging folder


# -- bad input -----------------------------------------------------------------------------------


def test_missing_root_and_unknown_scene(dataset_root: Path, tmp_path: Path) -> None:
    with pytest.raises(BopError, match="dataset root not found: .*nowhere"):
        BopDataset(tmp_path / "nowhere")
    with pytest.raises(BopError, match=r"unknown scene 3 .*available scene ids \[7\]"):
        BopDataset(dataset_root).scene(3)
    with pytest.raises(BopError, match=r"unknown im_id 9 .*scene_camera.json"):
        BopDataset(dataset_root).scene(7).frame(9)
    with pytest.raises(BopError, match="split folder not found"):
        BopDataset(dataset_root, split="train")


def test_malformed_json(dataset_root: Path) -> None:
    scene_dir = dataset_root / "test" / "000007"
    path = scene_dir / "scene_gt.json"
    lines = path.read_text().splitlines()
    lines[1] = lines[1].rstrip(",")  # line 2 loses its comma: the error is on line 3
    path.write_text("\n".join(lines))
    scene = BopScene(scene_dir, 7)  # scene_gt.json is parsed lazily
    with pytest.raises(BopError, match=r"scene_gt\.json:3: malformed JSON"):
        scene.gt(1)
    (scene_dir / "scene_camera.json").write_text("{\n oops")
    with pytest.raises(BopError, match=r"scene_camera\.json:2: malformed JSON"):
        BopScene(scene_dir, 7)
    (scene_dir / "scene_camera.json").write_text('{"1": {"cam_K": [1, 2]}}')
    with pytest.raises(BopError, match=r"scene_camera\.json \(image 1\): 'cam_K' must be 9"):
        BopScene(scene_dir, 7)
    (scene_dir / "scene_camera.json").unlink()
    with pytest.raises(BopError, match=r"missing file .*scene_camera\.json"):
        BopScene(scene_dir, 7)


def test_bad_depth_pngs(dataset_root: Path) -> None:
    scene_dir = dataset_root / "test" / "000007"
    depth2 = scene_dir / "depth" / "000002.png"
    depth2.write_bytes(depth2.read_bytes()[:60])
    with pytest.raises(BopError, match=r"cannot decode depth PNG .*000002\.png"):
        BopScene(scene_dir, 7).frame(2)
    Image.fromarray(np.ones((H, W + 2), np.uint16)).save(depth2)
    with pytest.raises(BopError, match=r"000002\.png: image size 34x24 differs from the scene's 32x24"):
        BopScene(scene_dir, 7).frame(2)
    Image.fromarray(np.ones((H, W), np.uint8)).save(depth2)
    with pytest.raises(BopError, match=r"000002\.png: depth PNG must be 16-bit"):
        BopScene(scene_dir, 7).frame(2)
    depth2.unlink()
    with pytest.raises(BopError, match=r"missing depth image .*000002\.png"):
        BopScene(scene_dir, 7).frame(2)
    mask = scene_dir / "mask_visib" / "000001_000000.png"
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(mask)
    with pytest.raises(BopError, match=r"000001_000000\.png: mask PNG must be single-channel"):
        BopScene(scene_dir, 7).mask_visib(1, 0)
    BopScene(scene_dir, 7).frame(1)  # the intact frame still loads


def test_split_detection(tmp_path: Path) -> None:
    frames = make_frames(1)
    write_scene(tmp_path / "a" / "train_pbr" / "000003", frames)
    (tmp_path / "a" / "models" / "000001").mkdir(parents=True)  # models/ never counts as a split
    (tmp_path / "a" / "rgb_only").mkdir()
    ds = BopDataset(tmp_path / "a")
    assert ds.split == "train_pbr" and ds.scene_ids() == [3]
    write_scene(tmp_path / "a" / "val" / "000004", frames)
    with pytest.raises(BopError, match="several splits .*train_pbr, val"):
        BopDataset(tmp_path / "a")
    assert BopDataset(tmp_path / "a", split="val").scene_ids() == [4]
    with pytest.raises(BopError, match="this looks like a split folder"):
        BopDataset(tmp_path / "a" / "val")


def test_ignores_rgb_and_missing_optional_files(tmp_path: Path) -> None:
    scene_dir = tmp_path / "test" / "000048"
    frames = [SceneFrame(im_id=f.im_id, camera=CameraInfo(K=K, depth_scale=0.1), depth=f.depth,
                         gt=tuple(ObjectAnnotation(a.obj_id, a.cam_from_model) for a in f.gt))
              for f in make_frames()]
    write_scene(scene_dir, frames)
    (scene_dir / "rgb").mkdir()
    (scene_dir / "rgb" / "000001.png").write_bytes(b"not an image")
    scene = BopDataset(tmp_path).scene(48)
    assert scene.keyframes is None and scene.camera(1).cam_from_world is None
    assert scene.frame(1).gt[0].visib_fract is None and scene.mask_visib(1, 0) is None


# -- real YCB-V ground truth (no depth) -----------------------------------------------------------


def test_real_ycbv_gt_without_depth(shared_ycbv: Path) -> None:
    """Real poses + cameras (``shared_ycbv`` skips when ../shared is absent); no depth/ there."""
    scene = BopScene(shared_ycbv / "test_gt" / "000048", 48)
    assert scene.im_ids[0] == 1 and len(scene.im_ids) > 2000
    assert scene.keyframes[:3] == [1, 36, 47]
    cam = scene.camera(1)
    assert cam.depth_scale == 0.1 and cam.K[0, 0] == pytest.approx(1066.778)
    np.testing.assert_allclose(cam.cam_from_world[:3, 3], [0.0222779, 0.0672711, 0.8335838])
    gt = scene.gt(1)
    assert gt[0].obj_id == 1
    np.testing.assert_allclose(gt[0].cam_from_model[:3, 3], [-0.0316766, -0.0173686, 0.8650568])
    R = gt[0].cam_from_model[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    assert set(scene.obj_ids()) <= set(range(1, 22))
    with pytest.raises(BopError, match="has no depth/ folder"):
        scene.frame(1)


def test_real_keyframe_list(shared_ycbv: Path) -> None:
    kf = read_keyframe_file(shared_ycbv / "keyframes_test.txt")
    assert sorted(kf) == list(range(48, 60))
    assert sum(len(v) for v in kf.values()) == 2949
    assert kf[48][:3] == [1, 36, 47]


# -- keyframe files, results CSV, models ---------------------------------------------------------


def test_keyframe_files(tmp_path: Path) -> None:
    txt = tmp_path / "keyframe.txt"
    txt.write_text("data/0048/000036\ndata/0048/000001\n\ndata/0050/000010\n")
    assert read_keyframe_file(txt) == {48: [1, 36], 50: [10]}
    js = tmp_path / "keyframes.json"
    js.write_text(json.dumps({"keyframes": [5, 3]}))
    assert read_keyframe_file(js) == {-1: [3, 5]}
    txt.write_text("data/0048/000001\nfoo bar\n")
    with pytest.raises(BopError, match=r"keyframe\.txt:2: expected a line like"):
        read_keyframe_file(txt)
    js.write_text('{"frames": [1]}')
    with pytest.raises(BopError, match=r"keyframes\.json: expected"):
        read_keyframe_file(js)
    with pytest.raises(BopError, match="keyframe file not found"):
        read_keyframe_file(tmp_path / "none.txt")


def test_results_csv_round_trip(tmp_path: Path) -> None:
    rows = [ResultRow(scene_id=48, im_id=i, obj_id=o, score=0.5 + i, cam_from_model=_pose(i + o), time=0.02)
            for i in (1, 2) for o in (1, 14)]
    path = tmp_path / "out" / "trackagent_ycbv-test.csv"
    write_results_csv(path, rows)
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(lines) == 5
    assert len(lines[1].split(",")[4].split()) == 9
    t_mm = [float(x) for x in lines[1].split(",")[5].split()]
    np.testing.assert_allclose(t_mm, rows[0].cam_from_model[:3, 3] * 1000, atol=1e-6)
    back = read_results_csv(path)
    assert [(r.scene_id, r.im_id, r.obj_id) for r in back] == [(r.scene_id, r.im_id, r.obj_id) for r in rows]
    for got, want in zip(back, rows):
        np.testing.assert_allclose(got.cam_from_model, want.cam_from_model, atol=1e-8)
        assert got.score == pytest.approx(want.score) and got.time == pytest.approx(0.02)


def test_results_csv_errors(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n48,1,1,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1\n48,1,2\n")
    with pytest.raises(BopError, match=r"r\.csv:3: bad result row \(expected 7"):
        read_results_csv(path)
    path.write_text("48,1,1,1.0,1 0 0 0 1 0 0 0,0 0 500,-1\n")
    with pytest.raises(BopError, match=r"r\.csv:1: bad result row \(R needs 9"):
        read_results_csv(path)
    path.write_text("48,1,1,high,1 0 0 0 1 0 0 0 1,0 0 500,-1\n")
    with pytest.raises(BopError, match=r"r\.csv:1"):
        read_results_csv(path)
    with pytest.raises(BopError, match="results file not found"):
        read_results_csv(tmp_path / "none.csv")


def test_write_models_info(tmp_path: Path) -> None:
    import trimesh

    box = trimesh.creation.box(extents=(0.02, 0.04, 0.06))
    objs = [ObjectModel(obj_id=i, name=f"box{i}", vertices=np.asarray(box.vertices),
                        faces=np.asarray(box.faces), diameter=float(np.linalg.norm([0.02, 0.04, 0.06])),
                        symmetric=i == 2,
                        points=np.zeros((1, 3))) for i in (1, 2)]
    write_models_info(tmp_path / "models", objs)
    info = json.loads((tmp_path / "models" / "models_info.json").read_text())
    assert info["1"]["size_x"] == pytest.approx(20) and info["1"]["min_z"] == pytest.approx(-30)
    assert info["1"]["diameter"] == pytest.approx(1000 * objs[0].diameter)
    assert "symmetries_continuous" in info["2"] and "symmetries_continuous" not in info["1"]
    mesh = trimesh.load(tmp_path / "models" / "obj_000002.ply", process=False)
    np.testing.assert_allclose(mesh.vertices, box.vertices * 1000, atol=1e-4)
