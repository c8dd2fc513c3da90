"""The geometry-aware state: normals, point-to-plane terms, the Gauss-Newton step, the geo net."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trackagent.agent.actions import euler_to_matrix
from trackagent.agent.geo import (
    gauss_newton_step,
    knn_normals,
    plane_terms,
)
from trackagent.agent.network import FUSIONS, AgentConfig, AgentNet
from trackagent.agent.spec import GEO_FEATURES
from trackagent.data.objects import model_point_normals

from conftest import solve_batch

SMALL = dict(widths=(8, 16, 32), head_width=32, seg_width=8, source_points=24, target_points=40)


def _sphere(n=400, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_knn_normals_of_a_sphere_point_outwards():
    pts = _sphere(2000)
    n = knn_normals(torch.as_tensor(pts[None], dtype=torch.float32))[0].numpy()
    err = np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", n, pts), -1, 1)))
    assert np.median(err) < 3.0 and err.max() < 15.0


def test_knn_normals_of_a_plane_are_its_normal():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-1, 1, (200, 2)), np.zeros(200)]
    n = knn_normals(torch.as_tensor(pts[None], dtype=torch.float32))[0].numpy()
    assert np.abs(n[:, 2]).min() > 0.99


def test_mesh_normals_of_a_box_are_axis_aligned_and_outward(tmp_path):
    from tests.conftest import box_model

    m = box_model(1)
    n = model_point_normals(m)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert np.abs(n).max(1).min() > 0.999  # every normal is a face axis
    assert (np.einsum("ni,ni->n", n, m.points - m.center) > 0).mean() > 0.99


@pytest.mark.parametrize("axis", range(6))
def test_gauss_newton_step_recovers_a_small_motion(axis):
    """Source = target moved by a small rotation about its centroid (or a translation): the
    step has the sign and roughly the size of the motion that undoes it."""
    tgt = _sphere(600)
    x = np.zeros(6)
    x[axis] = 0.02
    src_c = tgt.mean(0)
    R = euler_to_matrix(torch.tensor(x[None, :3]))[0].numpy()
    src = (tgt - src_c) @ R.T + src_c + x[3:]
    t = lambda a: torch.as_tensor(a[None], dtype=torch.float32)  # noqa: E731
    _, J, r, _ = plane_terms(t(src), t(np.c_[tgt, tgt]))  # unit sphere: normal = point
    step = gauss_newton_step(J, r, torch.ones(1, len(src)))[0].numpy()
    if axis >= 3:  # a translation: undone along its axis, nothing much elsewhere
        assert np.sign(step[axis]) == -1 and abs(step[axis] + 0.02) < 0.006
        assert np.abs(np.delete(step[3:], axis - 3)).max() < 0.004
    else:  # a rotation of a sphere about its centre is unobservable (the residuals are only the
        # sampling's ~1 mm): the step must not invent a motion (measured: at most 0.0018)
        assert np.abs(step).max() < 0.004


def test_gauss_newton_step_sees_the_rotation_of_a_box():
    from tests.conftest import box_model

    m = box_model(1)
    tgt = m.points - m.center
    normals = model_point_normals(m)
    for axis in range(3):
        w = np.zeros(3)
        w[axis] = 0.03
        R = euler_to_matrix(torch.tensor(w[None]))[0].numpy()
        c = tgt.mean(0)
        src = (tgt - c) @ R.T + c
        t = lambda a: torch.as_tensor(a[None], dtype=torch.float32)  # noqa: E731
        _, J, r, _ = plane_terms(t(src), t(np.c_[tgt, normals]))
        step = gauss_newton_step(J, r, torch.ones(1, len(src)))[0].numpy()
        assert np.sign(step[axis]) == -1 and np.argmax(np.abs(step[:3])) == axis


def test_plane_terms_shapes():
    feats, J, r, dist = plane_terms(torch.randn(2, 10, 3), torch.randn(2, 7, 6))
    assert feats.shape == (2, 10, GEO_FEATURES) and J.shape == (2, 10, 6) and r.shape == dist.shape == (2, 10)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_geo_network_shapes_of_every_fusion(fusion):
    net = AgentNet(AgentConfig(fusion=fusion, encoder="geo", gn_state=True, separate_trunks=True, **SMALL))
    prev, model, src = torch.randn(3, 40, 6), torch.randn(3, 40, 6), torch.randn(3, 24, 3)
    out = net(src, net.embed_targets(prev, model))
    assert out.rot_logits.shape == out.trans_logits.shape == (3, 3, 11)
    assert out.value.shape == (3,) and out.seg_logits.shape == (3, 24)
    out.rot_logits.sum().backward()


def test_geo_network_accepts_targets_without_normals():
    net = AgentNet(AgentConfig(encoder="geo", **SMALL))
    targets = net.embed_targets(torch.randn(2, 40, 3), torch.randn(2, 40, 3))
    assert [t.shape for t in targets] == [(2, 40, 6), (2, 40, 6)]


def test_bad_encoder_settings_are_refused():
    with pytest.raises(ValueError, match="unknown encoder 'mlp'"):
        AgentConfig(encoder="mlp")
    with pytest.raises(ValueError, match="gn_state needs encoder='geo'"):
        AgentConfig(gn_state=True)


def test_linear_last_layer():
    net = AgentNet(AgentConfig(final_relu=False, **SMALL))
    _, last = net.encoders["reg"](torch.randn(2, 24, 3))
    assert (last < 0).any()


def test_surface_grid_lookup_matches_exact_nearest_neighbours():
    """The grid's answer is the exact nearest surface point of the cell centre: for points on
    and near a box's surface it is within a cell of the true nearest point."""
    from tests.conftest import box_model
    from trackagent.agent.geo import (
        GRID_EXTENT,
        GridTarget,
        correspondences,
        surface_grid,
    )

    m = box_model(1)
    pts = (m.points - m.center) / (m.diameter / 2)
    normals = model_point_normals(m)
    R = 48
    grid = GridTarget(torch.as_tensor(surface_grid(pts, normals, R))[None], torch.zeros(2, dtype=torch.long))
    rng = np.random.default_rng(0)
    query = torch.as_tensor((pts[rng.choice(len(pts), 64)] + rng.normal(scale=0.02, size=(64, 3)))[None].repeat(2, 0),
                            dtype=torch.float32)
    exact = torch.as_tensor(np.c_[pts, normals][None].repeat(2, 0), dtype=torch.float32)
    q_grid, n_grid = correspondences(query, grid)
    q_exact, _ = correspondences(query, exact)
    d_grid = (q_grid - query).norm(dim=-1)
    d_exact = (q_exact - query).norm(dim=-1)
    cell = 2 * GRID_EXTENT / R
    assert (d_grid - d_exact).max() < np.sqrt(3) * cell
    assert torch.allclose(n_grid.norm(dim=-1), torch.ones(2, 64), atol=2e-3)


def test_flat_float32_grid_lookup_is_the_float16_lookup():
    src, _, grid, flat, _ = solve_batch()
    assert torch.equal(grid.lookup(src), flat.lookup(src))


def test_joint_batched_solve_agrees_with_per_object_solves():
    """All objects x both targets in one batched Gauss-Newton solve (``icp_step_joint``) give
    each object's own ``icp_step`` (batch of one, one target at a time) to 1e-6."""
    from trackagent.agent.geo import icp_step, icp_step_joint

    src, exact, grid, flat, w = solve_batch()
    firsts = [plane_terms(src, t)[1:] for t in (exact, flat)]
    joint = icp_step_joint(src, [exact, flat], w, 3, firsts)
    no_firsts = icp_step_joint(src, [exact, flat], w, 3)
    for e, target in enumerate((exact, grid)):
        per_object = torch.cat([
            icp_step(src[b:b + 1], target[b:b + 1] if e == 0 else type(grid)(grid.grids, grid.slots[b:b + 1]), w[b:b + 1], 3)
            for b in range(len(src))])
        assert per_object.abs().max() > 1e-3  # a real motion, not zeros
        assert torch.allclose(joint[e], per_object, atol=1e-6, rtol=0)
        assert torch.allclose(no_firsts[e], per_object, atol=1e-6, rtol=0)


def test_surface_grids_are_kept_on_disk_for_the_next_process(tmp_path, monkeypatch):
    """A second process (the in-memory grids cleared, building made impossible) reads the
    object's grid from the data folder, bit for bit the one built; another resolution builds."""
    from conftest import box_model
    from trackagent.agent import align

    monkeypatch.setenv("TRACKAGENT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(align, "_GRIDS", {})
    model = box_model(7)
    grid = align._model_grid(model, 8)
    assert grid.shape == (8 ** 3, 6) and len(list((tmp_path / "cache" / "grids").glob("*.npz"))) == 1
    monkeypatch.setattr(align, "_GRIDS", {})
    monkeypatch.setattr(align, "surface_grid", lambda *a: pytest.fail("built again"))
    again = align._model_grid(model, 8)
    assert again.dtype == grid.dtype and np.array_equal(again, grid)
    monkeypatch.setattr(align, "surface_grid", lambda p, n, r: np.zeros((r ** 3, 6), np.float16))
    assert align._model_grid(model, 4).shape == (64, 6)
