"""Actions, their application and the expert (trackagent.agent.actions / align / symmetry)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import box_model

from trackagent.agent.actions import (
    N_CLASSES,
    STEP_VALUES,
    ZERO_CLASS,
    euler_to_matrix,
    expected_step_size,
    expert_classes,
    matrix_to_euler,
    step_transform,
)
from trackagent.agent.align import (
    ObjectBank,
    apply_transform,
    refined_pose,
    to_normalised,
)
from trackagent.agent.symmetry import closest_symmetric_pose, symmetry_transforms
from trackagent.geometry import invert_transform, make_transform, perturb_transform
from trackagent.score.metrics import add_error


def test_action_table_is_symmetric_with_zero_in_the_middle():
    assert N_CLASSES == 11 and STEP_VALUES[ZERO_CLASS] == 0
    assert np.allclose(STEP_VALUES, -STEP_VALUES[::-1])
    assert STEP_VALUES.max() == pytest.approx(0.054) and STEP_VALUES[ZERO_CLASS + 1] == pytest.approx(0.00066)


def test_step_rotates_about_the_centroid():
    c = torch.tensor([[0.2, -0.1, 0.5]])
    rot = torch.tensor([[ZERO_CLASS + 5, ZERO_CLASS, ZERO_CLASS]])
    S = step_transform(rot, torch.full((1, 3), ZERO_CLASS), c)
    assert torch.allclose(apply_transform(S, c[:, None])[0, 0], c[0], atol=1e-6)  # the centroid stays
    assert torch.allclose(S[0, :3, :3], euler_to_matrix(torch.tensor([[0.054, 0.0, 0.0]]))[0])


def test_expert_takes_the_largest_step_not_exceeding_the_residual():
    D = torch.eye(4)[None].clone()
    D[0, :3, 3] = torch.tensor([0.01, -0.1, 0.0])
    r, t = expert_classes(D, torch.zeros(1, 3))
    assert r.tolist() == [[ZERO_CLASS] * 3]
    assert [STEP_VALUES[k] for k in t[0].tolist()] == pytest.approx([0.006, -0.054, 0.0])


@pytest.mark.parametrize("deg,mm", [(1, 2), (8, 15), (15, 30)])
def test_expert_recovers_a_known_perturbation(deg, mm):
    model = box_model(1, (0.12, 0.08, 0.2))
    e = ObjectBank(256).get(model)
    gt = make_transform(np.eye(3), [0.05, -0.02, 0.8])
    est = perturb_transform(gt, deg, mm / 1000, np.random.default_rng(deg))
    seg = model.points[:256] @ gt[:3, :3].T + gt[:3, 3]
    src0 = torch.tensor(to_normalised(e.norm, est, seg), dtype=torch.float32)[None]
    dbase = torch.tensor(e.norm @ invert_transform(gt) @ est @ np.linalg.inv(e.norm), dtype=torch.float32)[None]
    A = torch.eye(4)[None]
    for _ in range(30):
        src = apply_transform(A, src0)
        r, t = expert_classes(dbase @ torch.linalg.inv(A), src.mean(1))
        A = step_transform(r, t, src.mean(1)) @ A
    final = refined_pose(est, e.norm, A[0].double().numpy())
    assert add_error(model.points, est, gt) > 0.002
    assert add_error(model.points, final, gt) < 0.0005


def test_step_size_is_zero_for_certain_no_move_and_grows_with_spread():
    still = torch.zeros(1, 3, N_CLASSES)
    still[..., ZERO_CLASS] = 1
    uniform = torch.full((1, 3, N_CLASSES), 1 / N_CLASSES)
    assert expected_step_size(still, still).item() == 0
    assert expected_step_size(uniform, uniform).item() == pytest.approx(6 * np.abs(STEP_VALUES).mean(), rel=1e-5)


def test_symmetries_of_a_box_and_the_closest_variant():
    box = box_model(3, (0.1, 0.06, 0.04), symmetric=True)
    syms = symmetry_transforms(box)
    assert len(syms) == 4  # identity and three half-turns of a box with distinct sides
    assert len(symmetry_transforms(box_model(4, (0.1, 0.06, 0.04), symmetric=False))) == 1
    gt = make_transform(np.eye(3), [0, 0, 0.7])
    est = gt @ syms[2]
    best = closest_symmetric_pose(gt, est, syms, box.points)
    assert np.allclose(best, est, atol=1e-6)


def test_every_euler_to_matrix_is_scipys_extrinsic_xyz_and_round_trips():
    """The rotation of an action's (x, y, z) angles, R = Rz Ry Rx, in its two implementations:
    the torch ``actions.euler_to_matrix`` (~10 ops: elementary rotations + two matmuls; training)
    and the compiled ``rigid.fill_rotation_zyx`` (the kernel and the ICP), each in float64 and
    float32, against scipy; ``matrix_to_euler`` inverts the torch one."""
    from scipy.spatial.transform import Rotation

    from trackagent.rigid import fill_rotation_zyx

    a = np.random.default_rng(0).uniform(-3, 3, (7, 3))
    want = Rotation.from_euler("xyz", a).as_matrix()
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-6)):
        R = euler_to_matrix(torch.as_tensor(a).to(dtype)).double().numpy()
        assert np.abs(R - want).max() < tol
    for dtype, tol in ((np.float64, 1e-12), (np.float32, 1e-6)):
        for k, (ax, ay, az) in enumerate(a):
            R = np.zeros((3, 3), dtype=dtype)
            fill_rotation_zyx(ax, ay, az, R)
            assert np.abs(R - want[k]).max() < tol
    ang = torch.tensor([[0.3, -0.2, 1.1], [0.0, 0.0, 0.0], [-1.0, 0.5, -2.5]])  # inside (-pi/2, pi/2) for y
    R = euler_to_matrix(ang)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-6)
    assert torch.allclose(matrix_to_euler(R), ang, atol=1e-5)


def test_symmetries_are_kept_on_disk_for_the_next_process(tmp_path, monkeypatch):
    import trackagent.agent.symmetry as symmetry

    monkeypatch.setenv("TRACKAGENT_CACHE", str(tmp_path / "cache"))
    box = box_model(5, (0.1, 0.06, 0.04), symmetric=True)
    found = symmetry_transforms(box)
    assert len(found) == 4 and len(list((tmp_path / "cache" / "symmetries").glob("*.npz"))) == 1
    symmetry._cached.cache_clear()
    monkeypatch.setattr(symmetry, "_search", lambda *a: pytest.fail("searched again"))
    assert np.array_equal(symmetry_transforms(box), found)
    symmetry._cached.cache_clear()
