"""The compiled alignment kernel (``trackagent.agent.kernel``) against the torch code it replaces
at inference: the same network outputs, steps and poses to float rounding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import frames_of, solve_batch

pytest.importorskip("numba")

from trackagent.agent import kernel, kernel_geometry, kernel_normals  # noqa: E402
from trackagent.agent.actions import step_transform  # noqa: E402
from trackagent.agent.align import apply_transform  # noqa: E402
from trackagent.agent.geo import icp_step_joint, knn_normals, nearest, plane_terms, robust_weights  # noqa: E402
from trackagent.agent.gn import GnConfig, GnUpdater  # noqa: E402
from trackagent.agent.network import AgentConfig, AgentNet  # noqa: E402
from trackagent.agent.config import KERNEL_FUSIONS, kernel_supports  # noqa: E402
from trackagent.agent.updater import AgentUpdater  # noqa: E402
from trackagent.track.loop import TrackingLoop  # noqa: E402
from trackagent.track.reinit import GtSource, parse_reinit_policy  # noqa: E402

SMALL = dict(widths=(8, 16, 32), head_width=32, seg_width=8, source_points=48, target_points=96,
             encoder="geo", gn_state=True, model_grid=16)


def _net(seed=0, **kw) -> AgentNet:
    torch.manual_seed(seed)
    return AgentNet(AgentConfig(**{**SMALL, **kw})).eval()


def _torch_frame(net, src0, targets, iterations):
    """The torch updater's steps: (A after each step, rot / trans log-probs, seg logits, value)."""
    A = torch.eye(4).repeat(len(src0), 1, 1)
    out = []
    with torch.no_grad():
        for _ in range(iterations):
            src = apply_transform(A, src0)
            o = net(src, targets)
            A = step_transform(o.rot_logits.argmax(-1), o.trans_logits.argmax(-1), src.mean(1)) @ A
            out.append((A.clone(), o))
    return out


@pytest.mark.parametrize("fusion", KERNEL_FUSIONS)
@pytest.mark.parametrize("separate", [True, False], ids=["two_trunks", "one_trunk"])
@pytest.mark.parametrize("final_relu", [True, False], ids=["final_relu", "linear_last"])
@pytest.mark.parametrize("grid", [True, False], ids=["grid", "cloud"])
def test_agent_frame_is_the_torch_forward(fusion, separate, final_relu, grid):
    """Every network the kernel takes (``kernel_supports``: each fusion of ``KERNEL_FUSIONS``,
    one or two trunks, with or without the last layer's ReLU, O_t as a grid or a cloud): every
    step's logits, segmentation logits, value and transform agree with ``AgentNet`` to float
    rounding (one compiled kernel for every network shape and fusion)."""
    net = _net(fusion=fusion, separate_trunks=separate, final_relu=final_relu)
    assert kernel_supports(net.config)
    src, exact, _, flat, _ = solve_batch(N=48)
    targets = net.embed_targets(exact[:, :40], exact, flat if grid else None)
    A, rot, trans, value, seg = kernel.run_agent(net, src.numpy(), targets, 4)
    ref = _torch_frame(net, src, targets, 4)
    for k, (A_t, o) in enumerate(ref):
        assert torch.allclose(torch.log_softmax(torch.from_numpy(rot[k]).view(-1, 3, 11), -1), o.rot_logits, atol=1e-4)
        assert torch.allclose(torch.log_softmax(torch.from_numpy(trans[k]).view(-1, 3, 11), -1), o.trans_logits, atol=1e-4)
        assert np.allclose(seg[k], o.seg_logits.numpy(), atol=1e-4) and np.allclose(value[k], o.value.numpy(), atol=1e-4)
        assert np.allclose(A[k], A_t.numpy(), atol=1e-5)
    assert np.abs(A[-1] - np.eye(4)).max() > 1e-3  # it moved


SHIPPED = sorted((Path(__file__).resolve().parents[1] / "data" / "checkpoints").glob("*.pt"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_checkpoint_runs_the_same_in_the_kernel_and_in_torch(path):
    """The two implementations of the forward pass (``agent.spec``: one set of constants, one
    declared layer order) agree on the shipped weights, every fusion the kernel takes."""
    from trackagent.agent.checkpoint import load_agent
    from trackagent.agent.config import kernel_supports

    net, _ = load_agent(path)
    if not kernel_supports(net.config):
        pytest.skip(f"{path.name}: {net.config.fusion} / {net.config.encoder} runs in torch only")
    net.eval()
    src, exact, _, flat, _ = solve_batch(N=net.config.source_points)
    targets = net.embed_targets(exact[:, :40], exact, flat)
    A, rot, trans, value, seg = kernel.run_agent(net, src.numpy(), targets, 3, stop_early=False)
    for k, (A_t, o) in enumerate(_torch_frame(net, src, targets, 3)):
        assert torch.allclose(torch.log_softmax(torch.from_numpy(rot[k]).view(-1, 3, 11), -1), o.rot_logits, atol=1e-4)
        assert torch.allclose(torch.log_softmax(torch.from_numpy(trans[k]).view(-1, 3, 11), -1), o.trans_logits, atol=1e-4)
        assert np.allclose(seg[k], o.seg_logits.numpy(), atol=1e-4) and np.allclose(value[k], o.value.numpy(), atol=1e-4)
        assert np.allclose(A[k], A_t.numpy(), atol=1e-5)


def test_the_layers_the_kernel_reads_are_every_linear_layer_of_the_network():
    """``AgentNet.kernel_layers`` names each linear layer once: a layer added to the network and
    not to that list fails here, not silently in the kernel."""
    for fusion, separate in (("hybrid", True), ("hybrid", False), ("ref", True)):
        net = _net(fusion=fusion, separate_trunks=separate)
        layers = net.kernel_layers()
        linear = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
        assert len({id(m) for m in layers}) == len(layers) == len(linear)
        assert {id(m) for m in layers} == {id(m) for m in linear}


def test_batched_and_per_object_frames_agree():
    """Objects go through the kernel's layers together; alone, each gets the same result (1e-6)."""
    net = _net()
    src, exact, _, flat, _ = solve_batch(B=3, N=48)
    targets = net.embed_targets(exact[:, :40], exact, flat)
    together = kernel.run_agent(net, src.numpy(), targets, 5)
    for b in range(3):
        one = type(flat)(flat.grids, flat.slots[b:b + 1], flat.flat)
        alone = kernel.run_agent(net, src[b:b + 1].numpy(), [targets[0][b:b + 1], one], 5)
        for x, y in zip(together, alone):
            assert np.allclose(x[:, b], y[:, 0], atol=1e-6, rtol=0)


def test_gn_frame_is_the_torch_solve():
    """``gn_frame`` 's first step is ``icp_step_joint`` 's (grid and cloud targets, 1e-5) and its
    final inliers are the robust weights at the final pose."""
    src, exact, _, flat, _ = solve_batch(B=3, N=48)
    ones = torch.ones(src.shape[:2])
    for target in (flat, exact):
        A, steps, size, inliers = kernel.run_gn(src.numpy(), target, 3, 3, quantise=False)
        x = icp_step_joint(src, [target], ones, 3)[0]
        assert np.allclose(steps[0], x.numpy(), atol=1e-5)
        assert np.allclose(size, np.abs(steps[-1]).sum(-1), atol=1e-6)
        final = apply_transform(torch.from_numpy(A[-1]), src)
        dist = plane_terms(final, target)[3]
        assert (inliers == (robust_weights(dist) > 0).numpy()).mean() > 0.97


def test_early_stopping_never_changes_a_pose():
    """An object whose step is zero stops; the poses are exactly those of all the steps."""
    src, exact, _, flat, _ = solve_batch(B=3, N=48)
    aligned = exact[:, :48, :3].clone()  # on the model's own surface: the solve's step rounds to 0
    for s in (src, aligned):
        stop = kernel.run_gn(s.numpy(), flat, 10, 3, True, stop_early=True)
        full = kernel.run_gn(s.numpy(), flat, 10, 3, True, stop_early=False)
        for x, y in zip(stop, full):
            assert np.array_equal(x, y)
    assert (kernel.run_gn(aligned.numpy(), exact, 10, 3, True)[2] == 0).any()  # a stop did happen
    net = _net()
    targets = net.embed_targets(exact[:, :40], exact, flat)
    for x, y in zip(kernel.run_agent(net, src.numpy(), targets, 6, stop_early=True),
                    kernel.run_agent(net, src.numpy(), targets, 6, stop_early=False)):
        assert np.array_equal(x, y)


def test_nearest_points_and_median_match_torch():
    """The kernel's x-sorted nearest-neighbour search (duplicated points included) and its
    lower median are torch's."""
    rng = np.random.default_rng(1)
    cloud = rng.normal(size=(2, 60, 6)).astype(np.float32)
    cloud[:, 30:40] = cloud[:, :10]  # repeated points, as a resampled segment has
    pts = rng.normal(size=(2, 50, 3)).astype(np.float32)
    sorted_ = kernel._by_x(torch.from_numpy(cloud))
    d2, idx = nearest(torch.from_numpy(pts), torch.from_numpy(cloud[..., :3]))
    for b in range(2):
        q, n = np.empty((50, 3), np.float32), np.empty((50, 3), np.float32)
        kernel_geometry._correspond(pts[b], 0, sorted_[b], np.zeros((1, 6), np.float32), 0, 0, q, n)
        assert np.allclose(q, cloud[b, idx[b].numpy(), :3]) and np.allclose(n, cloud[b, idx[b].numpy(), 3:])
    for n in (7, 8, 128):
        x = rng.integers(0, 5, size=n).astype(np.float32)  # ties
        assert kernel_geometry._lower_median(x) == torch.from_numpy(x).median().item()


@pytest.mark.parametrize("dense_prev", [0, 64], ids=["resampled_prev", "dense_prev"])
def test_updaters_track_alike_with_and_without_the_kernel(moving_box, dense_prev):
    """A tracked sequence, every iteration traced (what the viewer draws at ``--viz-level
    iteration``): the agent's and gn's poses with the kernel are the torch updaters' to float
    rounding, frame by frame and iteration by iteration (the discrete actions are the same here);
    with P_{t-1} as a resampled segment and as the dense pixel-grid cloud (``dense_prev``)."""
    model, poses, depths = moving_box
    made = {"agent": lambda k: AgentUpdater(_net(source_points=64, iterations=4, dense_prev=dense_prev),
                                            trace_iterations=True, kernel=k),
            "gn": lambda k: GnUpdater(GnConfig(source_points=64, model_grid=16, iterations=4),
                                      trace_iterations=True, kernel=k)}
    for name, make in made.items():
        recs = {}
        for k in (False, True):
            up = make(k)
            assert up.kernel is k and (up.config_dict().get("solver") == "kernel") is k
            loop = TrackingLoop({1: model}, up, parse_reinit_policy("none"), GtSource())
            recs[k] = loop.track(frames_of(poses, depths), [1])
        for a, b in zip(recs[False], recs[True], strict=True):
            oa, ob = a.objects[0], b.objects[0]
            assert np.allclose(oa.cam_from_model, ob.cam_from_model, atol=1e-5), name
            assert oa.step_size == pytest.approx(ob.step_size, rel=1e-4, abs=1e-6)
            assert len(oa.iterations) == len(ob.iterations) == 4, name
            for ia, ib in zip(oa.iterations, ob.iterations, strict=True):
                assert ia.iteration == ib.iteration
                assert np.allclose(ia.cam_from_model, ib.cam_from_model, atol=1e-5), (name, ia.iteration)
                if name == "agent":  # the actions and distributions the viewer's bar charts show
                    assert ia.info["action"] == ib.info["action"]
                    for key in ("rotation_probs", "translation_probs", "value"):  # inputs apart by the poses' rounding
                        assert np.allclose(ia.info[key], ib.info[key], atol=1e-3), key


def test_a_subclassed_network_keeps_its_own_forward():
    class Custom(AgentNet):
        pass

    assert not AgentUpdater(Custom(AgentConfig(**SMALL))).kernel
    assert AgentUpdater(_net(), kernel=True).kernel
    assert not AgentUpdater(_net(encoder="pointnet", gn_state=False, model_grid=0), kernel=True).kernel  # unsupported: torch


def test_packed_weights_follow_the_network():
    """The kernel's copy of the weights is kept between frames and renewed when the network
    changes (an optimiser step)."""
    net = _net()
    w0, _ = kernel.network_weights(net)
    assert kernel.network_weights(net)[0] is w0
    with torch.no_grad():
        net.heads[0].rot.bias.add_(1.0)
    w1, _ = kernel.network_weights(net)
    assert w1 is not w0 and not np.array_equal(w0, w1)


def test_previous_segment_normals_are_torch_s():
    """The kernel's k-nearest-neighbour normals of P_{t-1} are ``geo.knn_normals`` (noisy
    ellipsoid: same orientation, to float rounding)."""
    rng = np.random.default_rng(0)
    u = rng.normal(size=(2, 128, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    pts = (u * [0.8, 0.5, 0.3] + rng.normal(scale=0.003, size=u.shape)).astype(np.float32)
    ours, ref = kernel.knn_normals(pts, 10), knn_normals(torch.from_numpy(pts)).numpy()
    assert np.allclose(ours, ref, atol=1e-4)


@pytest.mark.parametrize("spread", [(1.0, 0.5, 1e-3), (1.0, 1.0, 1e-4), (1.0, 1e-4, 1e-4), (1.0, 1.0, 1.0), (3.0, 2.0, 1.0)])
def test_smallest_eigenvector_is_lapack_s(spread):
    """The closed-form eigenvector (normals of P_{t-1}) against LAPACK's float64 ``eigh``: surface-,
    disc-, line-like and isotropic spreads, random orientations. Where the smallest eigenvalue is
    simple its vector is LAPACK's up to sign; where it is not, any vector of its eigenspace."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        lam = np.asarray(spread) * rng.uniform(0.9, 1.1, size=3)
        A = (R * lam) @ R.T
        n = kernel_normals.smallest_eigenvector(A.astype(np.float32))
        assert abs(np.linalg.norm(n) - 1) < 1e-12
        w, V = np.linalg.eigh(A.astype(np.float32).astype(np.float64))
        if w[1] - w[0] > 1e-3 * w[2]:
            assert abs(n @ V[:, 0]) > 1 - 1e-6
        else:  # a double (or triple) smallest: n within the eigenspace of the small ones
            small = V[:, w < w[0] + 1e-3 * w[2] + 1e-12]
            assert np.linalg.norm(small.T @ n) > 1 - 1e-6
    assert np.array_equal(np.abs(kernel_normals.smallest_eigenvector(np.eye(3, dtype=np.float32))), [1.0, 0.0, 0.0])


def test_previous_segment_neighbours_are_the_brute_force_scan_s():
    """``_nearest_k`` (the x-sorted search behind the kernel's normals) returns the k nearest rows
    in the brute-force scan's order — float32 squared distance, then row — duplicated points
    (exact ties) and rows sharing an x included, so the normals are those of that scan bit for bit."""
    rng = np.random.default_rng(1)
    for trial in range(6):
        P = rng.normal(size=(128, 3)).astype(np.float32)
        P[100:120] = P[:20]  # duplicates: ties at distance 0 and between twins
        P[60:70, 0] = P[0, 0]  # the same x
        order = np.argsort(P[:, 0], kind="mergesort")
        pos = np.empty(len(P), dtype=np.int64)
        pos[order] = np.arange(len(P))
        k = [1, 5, 10, 16, 64, 128][trial]
        best, idx = np.empty(k, dtype=np.float32), np.empty(k, dtype=np.int64)
        for i in range(len(P)):
            kernel_normals._nearest_k(P, order, pos, i, best, idx)
            d = P - P[i]
            d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
            ref = np.lexsort((np.arange(len(P)), d2))[:k]
            np.testing.assert_array_equal(idx, ref)
            np.testing.assert_array_equal(best, d2[ref])
