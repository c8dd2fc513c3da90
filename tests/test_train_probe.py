"""The learning benchmark (probe set + figures) on tiny rendered data."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import write_synth_bop

from trackagent.agent.actions import ZERO_CLASS
from trackagent.agent.network import AgentConfig, AgentNet
from trackagent.data.bop import BopDataset
from trackagent.data.synth import SynthConfig
from trackagent.data.synth.scenes import synth_scene_frames
from trackagent.geometry import project_points
from trackagent.train.probe import (
    ProbeConfig,
    ProbeSet,
    _probe_scene_ids,
    build_probe_set,
    build_real_probe_set,
    run_probe,
)

CFG = ProbeConfig(samples=6, scene_frames=2, max_scenes=30)
SYNTH = SynthConfig(split="train", frames=2, width=160, height=120, seed=7)


@pytest.fixture(scope="module")
def probe_set(egl_renderer_cls, tmp_path_factory):
    cache = tmp_path_factory.mktemp("probe")
    ps = build_probe_set(CFG, 24, cache, objects=(2, 3), synth=SYNTH)
    again = build_probe_set(CFG, 24, cache, objects=(2, 3), synth=SYNTH)  # from the cache
    assert np.array_equal(ps.segments, again.segments) and len(list(cache.glob("*.npz"))) == 1
    return ps


def test_fewer_samples_than_objects_render_only_what_they_need(egl_renderer_cls, monkeypatch):
    """One sample of objects (2, 3): object 2's, from the one scene that first shows object 2
    (3004 of this SynthConfig; in order, 3001-3004 are the scenes up to it, and object 3
    first shows in 3009): the scenes without a needed object are not rendered."""
    import trackagent.train.probe as probe

    real, rendered = probe.scene_pools, []
    monkeypatch.setattr(probe, "scene_pools", lambda sid, *a, **k: rendered.append(sid) or real(sid, *a, **k))
    ps = build_probe_set(ProbeConfig(samples=1, scene_frames=2, max_scenes=30), 24, None, objects=(2, 3), synth=SYNTH)
    assert ps.obj_ids.tolist() == [2]
    assert rendered == probe._probe_scene_ids(SYNTH, (2,), 30, cover_only=True) == [3004]
    assert probe._probe_scene_ids(SYNTH, (2,), 30) == [3001, 3002, 3003, 3004]
    assert probe._probe_scene_ids(SYNTH, (2, 3), 30, cover_only=True) == [3004, 3009]


def test_probe_set_is_balanced_and_perturbed(probe_set: ProbeSet):
    assert probe_set.segments.shape == (6, 24, 3)
    assert sorted(set(probe_set.obj_ids.tolist())) == [2, 3]
    offsets = np.linalg.norm(probe_set.start[:, :3, 3] - probe_set.gt[:, :3, 3], axis=1)
    assert (offsets <= CFG.trans_m + 1e-9).all() and offsets.max() > 0


def assert_labels_are_the_visible_masks(ps: ProbeSet, frames) -> None:
    """Every sample's inlier labels are exactly its points that lie in the object's visible
    mask of the frame it was cut from (found by its GT pose), at the observed depth there."""
    for i, oid in enumerate(ps.obj_ids):
        found = [(f, k) for f in frames for k, a in enumerate(f.gt)
                 if a.obj_id == oid and np.allclose(a.cam_from_model, ps.gt[i], atol=1e-9)]
        assert found, f"sample {i}: no frame with its GT pose"
        f, k = found[0]
        u, v = np.rint(project_points(ps.segments[i].astype(np.float64), f.camera.K)).astype(int).T
        np.testing.assert_allclose(f.depth[v, u], ps.segments[i][:, 2], rtol=1e-6)
        np.testing.assert_array_equal(f.masks_visib[k][v, u], ps.labels[i])


def test_synthetic_labels_are_the_rendered_visible_masks(probe_set: ProbeSet):
    frames = [f for sid in _probe_scene_ids(SYNTH, (2, 3), CFG.max_scenes) for f in synth_scene_frames(SYNTH, sid)[1]]
    assert_labels_are_the_visible_masks(probe_set, frames)
    assert 0 < probe_set.labels.mean() < 1 and probe_set.labels.dtype == bool


@pytest.fixture(scope="module")
def bop_root(egl_renderer_cls, tmp_path_factory):
    """A tiny BOP folder with depth, GT and visible masks: two frames of a rendered scene 48."""
    root = tmp_path_factory.mktemp("bop") / "ds"
    return root, write_synth_bop(root, 2, 160, 120)


def test_the_real_split_cuts_labelled_samples_from_a_bop_folder(bop_root):
    root, obj_ids = bop_root
    ps = build_real_probe_set(CFG, 24, root)
    scene = BopDataset(root).scene(48)
    assert_labels_are_the_visible_masks(ps, [scene.scene_frame(i) for i in scene.im_ids])
    assert set(ps.obj_ids.tolist()) <= set(obj_ids) and len(ps.obj_ids) == CFG.samples
    offsets = np.linalg.norm(ps.start[:, :3, 3] - ps.gt[:, :3, 3], axis=1)
    assert (offsets <= CFG.trans_m + 1e-9).all() and offsets.max() > 0
    assert np.array_equal(build_real_probe_set(CFG, 24, root).segments, ps.segments)  # fixed samples


def test_the_real_split_of_real_dev(shared_ycbv):
    ps = build_real_probe_set(ProbeConfig(samples=24), 32, shared_ycbv / "real_dev", max_frames=2)
    assert len(set(ps.obj_ids.tolist())) == 12  # 13 tracks of 12 objects in videos 0000-0002
    assert 0.7 < ps.labels.mean() <= 26 / 32  # 26 foreground points of 32 where there is background
    ds = BopDataset(shared_ycbv / "real_dev")
    assert_labels_are_the_visible_masks(ps, [ds.scene(s).scene_frame(i) for s in ds.scene_ids() for i in (1, 2)])


def _stay_net(encoder: str, all_inliers: bool = False) -> AgentNet:
    """A network that always predicts 'no move' (and, with ``all_inliers``, keeps every point)."""
    net = AgentNet(AgentConfig(encoder=encoder, widths=(8, 16, 32), head_width=32, source_points=24,
                               target_points=24, gn_state=encoder == "geo"))
    with torch.no_grad():
        for lin in (net.heads[0].rot, net.heads[0].trans):
            lin.weight.zero_()
            lin.bias.zero_()
            lin.bias.view(3, -1)[:, ZERO_CLASS] = 10.0
        if all_inliers:
            net.seg.fc2.weight.zero_()
            net.seg.fc2.bias.fill_(1.0)
    return net


def test_segmentation_figures_of_a_network_that_keeps_every_point(probe_set):
    """Keeping every point: recall 1, precision = the true inliers' share; the robust weights
    of the solve reject background: at the start (up to 5 deg / 2 cm) their precision is higher."""
    r = run_probe(_stay_net("geo", all_inliers=True), probe_set, CFG)
    for when in ("start_", "after_"):
        assert r[f"{when}seg_recall"] == 1.0
        assert r[f"{when}seg_precision"] == pytest.approx(probe_set.labels.mean())
        assert r[f"{when}seg_robust_precision"] == r[f"{when}robust_precision"]
    assert r["inlier_share"] == pytest.approx(probe_set.labels.mean())
    assert r["start_robust_precision"] > r["inlier_share"] and r["start_robust_recall"] > 0.5


@pytest.mark.parametrize("encoder", ["pointnet", "geo"])
def test_a_network_that_never_moves(probe_set, encoder):
    """'Stay' is never the right sign, keeps the start error and keeps an exact start exact."""
    r = run_probe(_stay_net(encoder), probe_set, CFG)
    assert r["rot_sign_acc"] == 0.0 and r["trans_sign_acc"] == 0.0 and r["rot_sign_acc_path"] == 0.0
    assert r["after_add_mm"] == pytest.approx(r["start_add_mm"])
    assert r["exact_after_add_mm"] == pytest.approx(0.0, abs=1e-6)
    assert r["start_trans_mm"] > 0 and r["samples"] == 6
