"""Synthetic YCB-V-like scenes, the depth-sensor model and the replica of real poses."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import Delaunay

from trackagent.data.bop import BopDataset, BopScene
from trackagent.data.objects import ycbv_object, ycbv_test_scenes
from trackagent.data.synth import (
    MANIFEST_NAME,
    NoiseConfig,
    ReplicaConfig,
    SynthConfig,
    apply_depth_noise,
    fit_support_plane,
    generate_synth,
    make_replica,
    scale_intrinsics,
)
from trackagent.geometry import (
    invert_transform,
    make_transform,
    rotation_from_axis_angle,
    transform_points,
)

SHARED_48 = Path(__file__).resolve().parents[2] / "shared" / "data" / "ycbv" / "test_gt" / "000048"
TINY = SynthConfig(scenes=(48,), frames=3, width=160, height=120)
K_VGA = np.array([[580.0, 0.0, 319.5], [0.0, 580.0, 239.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def tiny(egl_renderer_cls, tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    calls = []
    assert generate_synth(root, TINY, progress=lambda d, t: calls.append((d, t))) == [48]
    return root, calls


def world_vertices(scene: BopScene, im_id: int) -> dict[int, np.ndarray]:
    world_from_cam = invert_transform(scene.camera(im_id).cam_from_world)
    return {a.obj_id: transform_points(world_from_cam @ a.cam_from_model, ycbv_object(a.obj_id).vertices)
            for a in scene.gt(im_id)}


def test_tiny_dataset_is_a_readable_bop_scene(tiny):
    root, calls = tiny
    scene = BopDataset(root).scene(48)
    assert scene.im_ids == [1, 2, 3] and scene.keyframes[0] == 1
    frame = scene.frame(2)
    assert frame.depth.shape == (120, 160) and frame.depth.max() > 0
    assert [a.obj_id for a in frame.gt] == ycbv_test_scenes()[48]["obj_ids"]
    assert frame.K[0, 0] == pytest.approx(1066.778 / 4)
    for k, a in enumerate(frame.gt):
        assert 0.0 <= a.visib_fract <= 1.0
        assert scene.mask_visib(2, k) is not None
    assert (root / "models" / "models_info.json").is_file()
    assert sorted(int(p.stem[4:]) for p in (root / "models").glob("obj_*.ply")) == sorted(a.obj_id for a in frame.gt)
    manifest = json.loads((root / "test" / MANIFEST_NAME).read_text())
    assert manifest["kind"] == "synth" and manifest["config"]["scenes"] == [48]
    assert calls[0] == (0, 3) and calls[-1] == (3, 3)


def test_same_seed_same_depth_other_seed_differs(tiny, tmp_path):
    root, _ = tiny
    generate_synth(tmp_path / "a", TINY)
    generate_synth(tmp_path / "b", replace(TINY, seed=1))
    ref, same, other = (BopDataset(r).scene(48).frame(3).depth for r in (root, tmp_path / "a", tmp_path / "b"))
    np.testing.assert_array_equal(ref, same)
    assert not np.array_equal(ref, other)


def test_objects_rest_on_the_table_without_interpenetration(tiny):
    scene = BopDataset(tiny[0]).scene(48)
    for im in (1, 3):
        verts = world_vertices(scene, im)
        for v in verts.values():
            assert v[:, 2].min() == pytest.approx(0.0, abs=1e-4)  # BOP files keep ~0.1 um
        ids = list(verts)
        for i in ids:
            hull = Delaunay(verts[i][::7])
            for j in ids:
                if i != j:
                    assert (hull.find_simplex(verts[j][::5]) < 0).all(), f"objects {i} and {j} overlap"


def test_static_scene_camera_moves_smoothly(tiny):
    scene = BopDataset(tiny[0]).scene(48)
    pos = [invert_transform(scene.camera(i).cam_from_world)[:3, 3] for i in scene.im_ids]
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert (step > 1e-4).all() and (step < 0.15 / 30 * 2).all()  # moving, under ~30 cm/s
    v1, v3 = world_vertices(scene, 1), world_vertices(scene, 3)
    for oid in v1:
        np.testing.assert_allclose(v1[oid], v3[oid], atol=1e-5)


def test_worker_processes_give_identical_output(egl_renderer_cls, tmp_path):
    cfg = SynthConfig(scenes=(48, 52), frames=2, width=64, height=48)
    calls = []
    assert generate_synth(tmp_path / "p", cfg, workers=2, progress=lambda d, t: calls.append(d)) == [48, 52]
    generate_synth(tmp_path / "s", cfg, workers=1)
    for sid in (48, 52):
        a, b = (BopDataset(tmp_path / r).scene(sid) for r in ("p", "s"))
        np.testing.assert_array_equal(a.frame(2).depth, b.frame(2).depth)
        assert [g.visib_fract for g in a.gt(1)] == [g.visib_fract for g in b.gt(1)]
    assert calls[-1] == 4


def test_train_split_uses_random_subsets(egl_renderer_cls, tmp_path):
    cfg = SynthConfig(split="train", scenes=(1,), frames=1, width=64, height=48)
    generate_synth(tmp_path, cfg)
    ids = BopDataset(tmp_path, "train").scene(1).obj_ids()
    assert 3 <= len(ids) <= 6
    assert ids != ycbv_test_scenes()[48]["obj_ids"]


def test_config_validation():
    with pytest.raises(ValueError, match="split"):
        SynthConfig(split="val")
    with pytest.raises(ValueError, match="48..59"):
        SynthConfig(scenes=(3,))
    assert SynthConfig().resolved().scenes == tuple(range(48, 60))
    assert SynthConfig(split="train").resolved().scenes == tuple(range(1, 21))
    with pytest.raises(ValueError, match="keyframes"):
        ReplicaConfig(frames="some")


# ---------------------------------------------------------------------------------------------
# Depth-sensor model


def test_axial_noise_at_one_metre_matches_the_model():
    depth = np.full((480, 640), 1.0, np.float32)
    noisy = apply_depth_noise(depth, K_VGA, np.random.default_rng(0))
    valid = noisy > 0
    assert 0.02 < 1 - valid.mean() < 0.08  # holes + single-pixel dropouts only
    err = noisy[valid] - 1.0
    assert abs(err.mean()) < 2e-4
    assert err.std() == pytest.approx(0.0012 + 0.0019 * 0.6 ** 2, rel=0.1)
    # Disparity quantisation: a handful of depth levels ~2.9 mm apart at 1 m.
    levels = np.unique(np.round(noisy[valid], 5))
    assert len(levels) < 20 and np.min(np.diff(levels)) > 2e-3


def test_dropouts_concentrate_at_depth_edges():
    depth = np.full((240, 320), 1.2, np.float32)
    depth[60:180, 100:220] = 0.8
    noisy = apply_depth_noise(depth, K_VGA / [[2], [2], [1]], np.random.default_rng(1))
    fg = depth < 1.0
    band = fg & ~ndimage.binary_erosion(fg, iterations=3)
    interior = ndimage.binary_erosion(fg, iterations=3)
    band_missing = (noisy[band] == 0).mean()
    assert 0.2 < band_missing < 0.7
    assert (noisy[interior] == 0).mean() < 0.1
    # Projector shadow: the background just left of the box is missing, the right side is not.
    assert (noisy[70:170, 90:99] == 0).mean() > 0.5
    assert (noisy[70:170, 222:231] == 0).mean() < 0.3
    no_shadow = apply_depth_noise(depth, K_VGA / [[2], [2], [1]], np.random.default_rng(1), NoiseConfig(shadows=False))
    assert (no_shadow[70:170, 90:99] == 0).mean() < 0.3


def test_edge_bleed_puts_background_depth_inside_the_silhouette_band():
    depth = np.full((240, 320), 1.2, np.float32)
    depth[60:180, 100:220] = 1.0
    fg = depth < 1.1
    band = fg & ~ndimage.binary_erosion(fg, iterations=3)
    K = K_VGA / [[2], [2], [1]]
    off = apply_depth_noise(depth, K, np.random.default_rng(1))
    assert np.array_equal(off, apply_depth_noise(depth, K, np.random.default_rng(1), NoiseConfig(edge_bleed=())))
    on = apply_depth_noise(depth, K, np.random.default_rng(1), NoiseConfig(edge_bleed=((0.5, 0.0), (1.0, 0.3))))
    behind = lambda d: (d[band] > 1.1).mean()  # noqa: E731
    assert behind(on) > behind(off) + 0.05  # ~0.3 of the band bleeds, some of it then drops out
    ring1 = fg & ~ndimage.binary_erosion(fg)
    ring3 = band & ndimage.binary_erosion(fg, iterations=2)
    assert (on[ring1] > 1.1).mean() > (on[ring3] > 1.1).mean()  # most at the edge
    assert (on[ndimage.binary_erosion(fg, iterations=3)] > 1.1).mean() == 0.0  # none in the interior


def test_noise_is_deterministic_and_can_be_disabled(egl_renderer_cls, tmp_path):
    depth = np.full((48, 64), 0.9, np.float32)
    a = apply_depth_noise(depth, K_VGA / [[10], [10], [1]], np.random.default_rng(5))
    b = apply_depth_noise(depth, K_VGA / [[10], [10], [1]], np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    cfg = replace(TINY, frames=1, width=64, height=48, noise=False)
    generate_synth(tmp_path, cfg)
    clean = BopDataset(tmp_path).scene(48).frame(1).depth
    assert (clean > 0).mean() > 0.97  # no dropouts: only pixels with nothing behind them


def test_fit_support_plane_ignores_stacked_objects():
    rng = np.random.default_rng(0)
    R = rotation_from_axis_angle([0.05, -0.03, 0.4])
    world_from_table = make_transform(R, [0.1, -0.2, 0.03])
    objs = []
    for x, y, z0 in [(0, 0, 0), (0.2, 0.05, 0), (-0.1, 0.15, 0), (0.0, 0.0, 0.12)]:  # last: stacked
        pts = rng.uniform([-0.03, -0.03, 0], [0.03, 0.03, 0.1], (300, 3)) + [x, y, z0]
        pts[:40, 2] = z0  # a flat bottom
        objs.append(transform_points(world_from_table, pts))
    fit = fit_support_plane(objs, np.array([0.0, 0.0, 1.0]))
    assert np.degrees(np.arccos(fit[:3, 2] @ R[:, 2])) < 0.5
    heights = transform_points(invert_transform(fit), np.concatenate(objs[:3]))[:, 2]
    assert heights.min() == pytest.approx(0.0, abs=1e-3)


def test_scale_intrinsics_keeps_pixel_centres():
    K = np.array([[1000.0, 0, 319.5], [0, 1000.0, 239.5], [0, 0, 1]])
    half = scale_intrinsics(K, (640, 480), (320, 240))
    np.testing.assert_allclose(half[:2, 2], [159.5, 119.5])
    assert half[0, 0] == 500.0


# ---------------------------------------------------------------------------------------------
# Replica of real YCB-V poses


@pytest.mark.skipif(not SHARED_48.is_dir(), reason="../shared/data/ycbv is not present")
def test_replica_of_scene_48(egl_renderer_cls, tmp_path):
    cfg = ReplicaConfig(max_frames=2, width=160, height=120)
    assert make_replica([SHARED_48], tmp_path, cfg) == [48]
    src = BopScene(SHARED_48, 48)
    out = BopDataset(tmp_path).scene(48)
    assert out.im_ids == src.keyframes[:2] and out.keyframes == src.keyframes[:2]
    im = out.im_ids[1]
    frame = out.frame(im)
    assert frame.depth.shape == (120, 160)
    np.testing.assert_allclose(frame.K[0, 0], src.camera(im).K[0, 0] / 4)
    np.testing.assert_allclose(out.camera(im).cam_from_world, src.camera(im).cam_from_world, atol=1e-6)
    for a, b in zip(frame.gt, src.gt(im)):
        assert a.obj_id == b.obj_id
        np.testing.assert_allclose(a.cam_from_model, b.cam_from_model, atol=1e-6)
    visible = [out.mask_visib(im, k).sum() for k in range(len(frame.gt))]
    assert sum(v > 0 for v in visible) >= len(visible) - 1
    # The fitted table lies under the objects: most image pixels see a surface.
    assert (frame.depth > 0).mean() > 0.7
    manifest = json.loads((tmp_path / "test" / MANIFEST_NAME).read_text())
    assert manifest["scenes"]["000048"]["kind"] == "replica"
