"""The agent as a pose updater of the tracking loop: all objects of a frame go through the
network together, 10 iterations, argmax actions; per-iteration records for the tracer."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from trackagent.agent.actions import (
    STEP_VALUES,
    expected_step_size,
    step_transform,
    values_of,
)
from trackagent.agent.align import ObjectBank, apply_transform, clouds, refined_pose
from trackagent.agent.geo import GridTarget, plane_terms, robust_weights
from trackagent.agent.checkpoint import load_agent
from trackagent.agent.config import kernel_supports, use_kernel
from trackagent.agent.network import AgentNet
from trackagent.files import shipped_path
from trackagent.runtime import check_device
from trackagent.timing import section
from trackagent.track.tracing import IterationRecord
from trackagent.track.updater import UpdateRequest, UpdateResult

__all__ = ["AgentUpdater", "DEFAULT_CHECKPOINT", "default_checkpoint", "warm_up_kernels"]

DEFAULT_CHECKPOINT = "trackagent_{fusion}.pt"
"""File name of the shipped checkpoint of a fusion variant in ``data/checkpoints``."""

def default_checkpoint(fusion: str = "hybrid") -> Path:
    """The shipped checkpoint of ``fusion`` (``trackagent_<fusion>.pt``; ``trackagent.files.shipped_path``)."""
    return shipped_path(DEFAULT_CHECKPOINT.format(fusion=fusion))


class AgentUpdater:
    """TrackAgent pose updates for a batch of objects (see ``trackagent.agent.network``)."""

    def __init__(self, net: AgentNet, name: str | None = None, trace_iterations: bool = False,
                 device: str = "cpu", checkpoint: str | Path | None = None, seed: int = 0,
                 kernel: bool | None = None):
        self.net = net.to(check_device(device)).eval()
        self.config = net.config
        self.name = name or ("trackagent" if net.config.fusion == "hybrid" else net.config.fusion)
        self.trace_iterations = trace_iterations
        self.device = torch.device(device)
        self.checkpoint = str(checkpoint) if checkpoint else None
        self.points_per_segment = net.config.source_points
        """The tracker samples this many points per segment: exactly what the network sees."""
        self.auto_step_max: float | None = None
        """The checkpoint's own step threshold for plain ``auto`` (``trackagent calibrate-auto``;
        None: the policy's)."""
        self.dense_prev_points = net.config.dense_prev
        """The tracker passes this many of the previous frame's points with pixel-grid normals
        (``UpdateRequest.prev_dense``; 0: none, the loop computes nothing)."""
        self.bank = ObjectBank(net.config.target_points, net.config.model_grid, flat_grids=True)
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        supported = kernel_supports(net.config) and type(net) is AgentNet
        self.kernel = use_kernel(self.device, supported) if kernel is None else bool(kernel) and supported
        """Run each frame's steps in the compiled kernel (``trackagent.agent.kernel``); False: the
        torch forward, and always for a subclass of ``AgentNet`` (its own ``forward``).
        ``kernel``: None = where ``use_kernel`` says."""

    def reset(self) -> None:
        """Start a new sequence: reseed the point resampling, so every sequence's result is
        independent of what was tracked before (an eval resumed mid-way matches a full run)."""
        self._rng = np.random.default_rng(self.seed)

    @classmethod
    def from_checkpoint(cls, path: str | Path, name: str | None = None, trace_iterations: bool = False,
                        device: str = "cpu") -> "AgentUpdater":
        net, ckpt = load_agent(path)
        updater = cls(net, name, trace_iterations, device, checkpoint=path)
        updater.auto_step_max = (ckpt.stats.get("auto") or {}).get("step_max")
        return updater

    def config_dict(self) -> dict:
        return {"checkpoint": self.checkpoint, **self.config.to_dict(), **({"solver": "kernel"} if self.kernel else {})}

    def _inputs(self, requests: Sequence[UpdateRequest]):
        src, prev, model, norms = [], [], [], []
        for r in requests:
            e = self.bank.get(r.model)
            s, p = clouds(e, r.cam_from_model, r.segment, r.prev_segment, self.config.source_points, self._rng,
                          self.config.dense_prev, r.prev_dense)
            src.append(s)
            prev.append(p)
            model.append(e.points_normals)
            norms.append(e.norm)
        t = lambda a: torch.as_tensor(np.stack(a), dtype=torch.float32, device=self.device)  # noqa: E731
        return t(src), t(prev), t(model), norms

    @torch.inference_mode()
    def update(self, requests: Sequence[UpdateRequest]) -> list[UpdateResult]:
        if not requests:
            return []
        with section("inputs"):
            src0, prev, model, norms = self._inputs(requests)
            grid = self.bank.grid_target([r.model for r in requests], self.device)
        with section("targets"):
            if self.kernel and prev.shape[-1] == 3:  # P_{t-1}'s normals by the kernel too (2x faster)
                from trackagent.agent.kernel import knn_normals  # local: numba (~0.5 s) only for a first kernel update

                prev = torch.cat([prev, torch.from_numpy(knn_normals(prev.numpy(), 10))], -1)
            targets = self.net.embed_targets(prev, model, grid)
        if self.kernel:
            return self._kernel_update(requests, src0, targets, norms)
        B = len(requests)
        A = torch.eye(4, device=self.device).repeat(B, 1, 1)
        traces: list[list[IterationRecord]] = [[] for _ in range(B)]
        out = None
        for k in range(self.config.iterations):
            with section("network"):
                src = apply_transform(A, src0)
                out = self.net(src, targets)
            with section("action"):
                rot, trans = out.rot_logits.argmax(-1), out.trans_logits.argmax(-1)
                A = step_transform(rot, trans, src.mean(1)) @ A
            if self.trace_iterations:
                self._trace(traces, k, requests, norms, A, out, rot, trans)
        with section("outputs"):
            step = expected_step_size(out.rot_logits.exp(), out.trans_logits.exp()).cpu().numpy()
            inliers = (out.seg_logits > 0).cpu().numpy()
            A_np = A.double().cpu().numpy()
            results = []
            for b, r in enumerate(requests):
                pose = refined_pose(r.cam_from_model, norms[b], A_np[b])
                results.append(UpdateResult(pose, tuple(traces[b]), {"inlier_fraction": float(inliers[b].mean())},
                                            inliers[b], step_size=float(step[b])))
        return results

    def _kernel_update(self, requests, src0, targets, norms) -> list[UpdateResult]:
        """``update`` through ``kernel.run_agent``: the same steps, one compiled call."""
        from trackagent.agent.kernel import run_agent  # local: numba (~0.5 s) only for a first kernel update

        K, B = self.config.iterations, len(requests)
        with section("kernel"):
            A, rot, trans, value, seg = run_agent(self.net, src0.cpu().numpy(), targets, K)
        with section("outputs"):
            rot_lp = torch.log_softmax(torch.from_numpy(rot).view(K, B, 3, -1), -1)
            trans_lp = torch.log_softmax(torch.from_numpy(trans).view(K, B, 3, -1), -1)
            steps = expected_step_size(rot_lp.flatten(0, 1).exp(), trans_lp.flatten(0, 1).exp()).view(K, B).numpy()
            A_np = A.astype(np.float64)
            inliers = seg[-1] > 0
            traces: list[list[IterationRecord]] = [[] for _ in range(B)]
            if self.trace_iterations:
                rp, tp = rot_lp.exp().numpy(), trans_lp.exp().numpy()
                action = np.concatenate([STEP_VALUES[rp.argmax(-1)], STEP_VALUES[tp.argmax(-1)]], -1)
                for k in range(K):
                    for b, r in enumerate(requests):
                        traces[b].append(IterationRecord(k, refined_pose(r.cam_from_model, norms[b], A_np[k, b]), {
                            "action": [round(float(a), 5) for a in action[k, b]],
                            "rotation_probs": rp[k, b], "translation_probs": tp[k, b],
                            "rotation_steps": STEP_VALUES, "translation_steps": STEP_VALUES,
                            "value": float(value[k, b])}, step_size=float(steps[k, b])))
            return [UpdateResult(refined_pose(r.cam_from_model, norms[b], A_np[-1, b]), tuple(traces[b]),
                                 {"inlier_fraction": float(inliers[b].mean())}, inliers[b], step_size=float(steps[-1, b]))
                    for b, r in enumerate(requests)]

    @torch.inference_mode()
    def inlier_masks(self, requests: Sequence[UpdateRequest]) -> tuple[np.ndarray, np.ndarray]:
        """Which points of each segment count as the object's, at each request's pose (before
        any step): (B, N) the segmentation branch's inliers (``seg_logits > 0``) and (B, N) the
        robust median-distance weights of the point-to-plane solve against O_t over all points
        (``agent.geo.robust_weights``, what ``--tracker gn`` keeps); N = ``points_per_segment``,
        rows in segment order when a segment has exactly N points (else resampled, drawing from
        the updater's generator)."""
        src, prev, model, _ = self._inputs(requests)
        grid = self.bank.grid_target([r.model for r in requests], self.device)
        out = self.net(src, self.net.embed_targets(prev, model, grid))
        dist = plane_terms(src, grid if grid is not None else model)[3]
        return (out.seg_logits > 0).cpu().numpy(), (robust_weights(dist) > 0).cpu().numpy()

    def _trace(self, traces, k, requests, norms, A, out, rot, trans) -> None:
        A_np = A.double().cpu().numpy()
        rp, tp = out.rot_logits.exp().cpu().numpy(), out.trans_logits.exp().cpu().numpy()
        step = expected_step_size(out.rot_logits.exp(), out.trans_logits.exp()).cpu().numpy()
        action = torch.cat([values_of(rot), values_of(trans)], -1).cpu().numpy()
        for b, r in enumerate(requests):
            traces[b].append(IterationRecord(k, refined_pose(r.cam_from_model, norms[b], A_np[b]), {
                "action": [round(float(a), 5) for a in action[b]],
                "rotation_probs": rp[b], "translation_probs": tp[b],
                "rotation_steps": STEP_VALUES, "translation_steps": STEP_VALUES,
                "value": float(out.value[b])}, step_size=float(step[b])))


def warm_up_kernels() -> None:
    """Build (or load) the compiled kernels the agent and ``gn`` run (``trackagent.agent.kernel``:
    one build serves every network shape) and the nearest-neighbour searches of the loop's
    metrics and quality signals and the ``icp`` tracker's ICP, on a tiny input: what ``scripts/setup.sh`` calls so that no
    command compiles them later."""
    from trackagent.agent.kernel import knn_normals, run_agent, run_gn  # local: numba (~0.5 s) only when asked
    from trackagent.nearest import (  # local: as above
        neighbour_table, pose_error_terms, surface_distances, surface_grid)
    from trackagent.pixels import masked_points, pose_box  # local: as above
    from trackagent.score.kernels import fit_numbers, jump, projection_counts  # local: as above
    from trackagent.track.icp_kernel import icp_point_to_plane, icp_stages  # local: as above

    net, _ = load_agent(default_checkpoint())
    rng = np.random.default_rng(0)
    src = rng.normal(size=(1, 8, 3)).astype(np.float32)
    cloud = torch.as_tensor(rng.normal(size=(1, 8, 6)), dtype=torch.float32)
    table = torch.as_tensor(rng.normal(size=(8, 6)), dtype=torch.float32)
    grid = GridTarget(table.view(1, 8, 6).half(), torch.zeros(1, dtype=torch.long), table)
    knn_normals(src, 10)
    pts = src[0].astype(np.float64)
    pose_error_terms(pts, np.eye(4), np.diag([2.0, 2, 2, 1]), *neighbour_table(pts, 4))  # ADD / ADI, both searches
    sg = surface_grid(pts)
    surface_distances(pts, sg)  # the quality signals' search (trackagent.score.quality)
    g = sg.grid
    index = (np.ones((len(pts), 3)), sg.origin, sg.dims, sg.cell, sg.starts, sg.rows, sg.cands, g.points, g.starts,
             g.origin, g.dims, g.cell)
    icp_stages(pts, np.eye(4), np.array([0.5]), 2, 0.05, *index)  # the icp tracker (trackagent.track.icp)
    icp_point_to_plane(pts, np.eye(4), 0.5, 2, *index)  # and its traced iterations
    projection_counts(np.eye(4), pts, np.ones((4, 4), dtype=np.float32), np.eye(3), 0.01, 0.02)  # and their projection
    fit_numbers(np.eye(4), pts, sg.origin, sg.dims, sg.cell, sg.starts, sg.rows, sg.cands, g.points, g.starts, g.origin,
                g.dims, g.cell, 0.005)  # their fit
    jump(np.eye(4), np.eye(4))  # and the update's size
    masked_points(np.ones((4, 4), dtype=np.float32), np.eye(3), np.ones((4, 4), dtype=bool))  # the loop's back-projection
    pose_box(np.ones((4, 3)), np.eye(4), np.eye(3), 0.05, 8, 8, np.empty(4, dtype=np.int64))  # the masks' pixel boxes
    run_agent(net, src, net.embed_targets(cloud, cloud, grid), 2)
    run_gn(src, grid, 2, 2, True)
    run_gn(src, cloud, 2, 2, False)
