"""The agent's state solve as a tracker of its own, without a network (``--tracker gn``).

Every step of the geo agent is offered the robust point-to-plane Gauss-Newton solve of the
observed segment P_t against the model's surface grid O_t (``trackagent.agent.geo.icp_step``).
``GnUpdater`` takes that solve as the step itself: per frame ``iterations`` steps, each of
``gn_iterations`` Gauss-Newton iterations (correspondences re-found each time, robust
median-distance weights, all segment points; no segmentation branch), applied through the
agent's action space — quantised to the largest action class not exceeding each axis's
value (``quantise=True``, exactly the actions the agent could take) or as solved.

It is the floor every learned variant must clear: the same segment points, surface grid,
iterations and step quantisation as the shipped agent, and no checkpoint. It reports the
agent's uncertainty signal too (``step_size``: the magnitude of the final step), so the
``auto`` reinit policy works with it.

The same solve, quantised, as an ``AgentNet`` stand-in for the learning benchmark:
``gn_motion`` + ``largest_step_classes`` (``benchmarks/learning.py --gn-policy``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from trackagent.agent.actions import largest_step_classes, motion_transform, values_of
from trackagent.agent.align import ObjectBank, apply_transform, clouds, refined_pose
from trackagent.agent.checkpoint import load_checkpoint
from trackagent.agent.config import use_kernel
from trackagent.agent.geo import icp_step_joint, plane_terms, robust_weights
from trackagent.agent.network import AgentConfig
from trackagent.timing import section
from trackagent.track.tracing import IterationRecord
from trackagent.track.updater import UpdateRequest, UpdateResult

__all__ = ["GnConfig", "GnUpdater", "gn_motion", "gn_step"]


@dataclass(frozen=True)
class GnConfig:
    """Settings of the network-free Gauss-Newton tracker. The defaults are the shipped agent's
    (``data/checkpoints/trackagent_hybrid.pt``: ``tests/test_agent_gn.py`` checks they agree);
    ``GnConfig.from_agent`` takes them from any agent checkpoint's config instead."""

    source_points: int = 128
    """Points of P_t per object (count): the tracker samples this many observed points per
    segment (the agent's ``source_points``)."""
    target_points: int = 256
    """Model points of O_t per object (count); the target only when ``model_grid`` is 0."""
    model_grid: int = 96
    """Cells per axis (count) of the surface grid that gives every source point its nearest
    model surface point and normal (``trackagent.agent.geo.surface_grid``, over ±1.5
    normalised units = ±0.75 object diameters); 0: exact nearest neighbours among
    ``target_points`` samples."""
    iterations: int = 10
    """Steps per frame (count), as the agent's alignment iterations."""
    gn_iterations: int = 3
    """Gauss-Newton iterations inside each step (count; correspondences re-found each time)."""
    quantise: bool = True
    """True: per axis, each step is the largest of the agent's action values not exceeding the
    solve's (``trackagent.agent.actions.STEPS``: 0, ±0.00066 ... ±0.054 radians for rotation,
    normalised units = object half-diameters for translation). False: the solve's step as it
    is (tracker name ``gn-unquantised``)."""

    def __post_init__(self):
        for f in ("source_points", "target_points", "iterations", "gn_iterations"):
            if getattr(self, f) < 1:
                raise ValueError(f"GnConfig.{f} must be >= 1, got {getattr(self, f)}")
        if self.model_grid < 0:
            raise ValueError(f"GnConfig.model_grid must be >= 0 (0: no grid), got {self.model_grid}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GnConfig":
        """The config of ``to_dict`` (e.g. ``config.json``'s ``updater``); other keys are ignored."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def build(self, name: str | None = None, trace_iterations: bool = False, device: str = "cpu") -> "GnUpdater":
        """The updater these settings describe."""
        return GnUpdater(self, name, trace_iterations, device)

    @classmethod
    def from_agent(cls, agent: AgentConfig, quantise: bool = True) -> "GnConfig":
        """The solve of ``agent``'s state: its points, grid and iterations."""
        return cls(agent.source_points, agent.target_points, agent.model_grid, agent.iterations,
                   agent.gn_iterations, quantise)


@torch.no_grad()
def gn_motion(src: torch.Tensor, target, gn_iterations: int = 3) -> torch.Tensor:
    """The state's solve: (B, N, 3) source (normalised model frame) against the target ((B, M, 6)
    points + normals, or a ``GridTarget``), every point weighted 1 before the robust weights ->
    (B, 6) [Euler angles (rad) about the source centroid, translation (normalised units)].
    Solved by ``icp_step_joint`` (the agent's lean solve: no encoder features, no motion after
    the last iteration): the steps of ``icp_step`` — bitwise on the bench scenes (1 and 5
    objects, 12 frames), 12-17 % less update time."""
    return icp_step_joint(src, [target], torch.ones(src.shape[:2], dtype=src.dtype, device=src.device),
                          gn_iterations)[0]


@torch.no_grad()
def gn_step(src: torch.Tensor, target, gn_iterations: int = 3,
            quantise: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """One step of the tracker: (rotation (B, 3) rad, translation (B, 3) normalised units), to
    apply about the source centroid (``motion_transform``); quantised to action values or not."""
    x = gn_motion(src, target, gn_iterations)
    if quantise:
        with section("action"):
            return values_of(largest_step_classes(x[:, :3])), values_of(largest_step_classes(x[:, 3:]))
    return x[:, :3], x[:, 3:]


class GnUpdater:
    """Pose updates by the agent's Gauss-Newton solve alone, for a batch of objects (see the
    module docstring). No checkpoint, no network; ``torch`` on the CPU (or ``device``)."""

    def __init__(self, config: GnConfig | None = None, name: str | None = None, trace_iterations: bool = False,
                 device: str = "cpu", checkpoint: str | Path | None = None, seed: int = 0,
                 kernel: bool | None = None):
        self.config = config or GnConfig()
        self.name = name or ("gn" if self.config.quantise else "gn-unquantised")
        self.trace_iterations = trace_iterations
        self.device = torch.device(device)
        self.checkpoint = str(checkpoint) if checkpoint else None
        """The agent checkpoint the settings were read from (None: the defaults); no weights are used."""
        self.points_per_segment = self.config.source_points
        """The tracker samples this many points per segment."""
        self.kernel = use_kernel(self.device) if kernel is None else bool(kernel)
        """Run each frame's steps in the compiled kernel (``trackagent.agent.kernel.gn_frame``);
        False (``kernel=False``, or off the CPU): the torch solve."""
        self.bank = ObjectBank(self.config.target_points, self.config.model_grid, flat_grids=self.kernel)
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    @classmethod
    def from_checkpoint(cls, path: str | Path, quantise: bool = True, name: str | None = None,
                        trace_iterations: bool = False, device: str = "cpu") -> "GnUpdater":
        """The solve with the settings of an agent checkpoint's config (its weights are not used)."""
        return cls(GnConfig.from_agent(load_checkpoint(path).agent, quantise), name, trace_iterations, device,
                   checkpoint=path)

    def reset(self) -> None:
        """Start a new sequence: reseed the point resampling (as ``AgentUpdater.reset``)."""
        self._rng = np.random.default_rng(self.seed)

    def config_dict(self) -> dict:
        return {"checkpoint": self.checkpoint, **self.config.to_dict(), **({"solver": "kernel"} if self.kernel else {})}

    def _inputs(self, requests: Sequence[UpdateRequest]):
        src, norms = [], []
        for r in requests:
            e = self.bank.get(r.model)
            # the agent's own inputs, so the same points are drawn from the same generator (P_{t-1} unused)
            s, _ = clouds(e, r.cam_from_model, r.segment, r.prev_segment, self.config.source_points, self._rng)
            src.append(s)
            norms.append(e.norm)
        grid = self.bank.grid_target([r.model for r in requests], self.device)
        target = grid if grid is not None else torch.as_tensor(
            np.stack([self.bank.get(r.model).points_normals for r in requests]), dtype=torch.float32,
            device=self.device)
        return torch.as_tensor(np.stack(src), dtype=torch.float32, device=self.device), target, norms

    @torch.inference_mode()
    def update(self, requests: Sequence[UpdateRequest]) -> list[UpdateResult]:
        if not requests:
            return []
        c = self.config
        with section("inputs"):
            src0, target, norms = self._inputs(requests)
        if self.kernel:
            return self._kernel_update(requests, src0, target, norms)
        B = len(requests)
        A = torch.eye(4, device=self.device).repeat(B, 1, 1)
        traces: list[list[IterationRecord]] = [[] for _ in range(B)]
        step = torch.zeros(B, device=self.device)
        for k in range(c.iterations):
            with section("gauss_newton"):  # the motions; the solve's own stages nest inside
                src = apply_transform(A, src0)
                rot, trans = gn_step(src, target, c.gn_iterations, c.quantise)
                A = motion_transform(rot, trans, src.mean(1)) @ A
                step = rot.abs().sum(-1) + trans.abs().sum(-1)
            if self.trace_iterations:
                self._trace(traces, k, requests, norms, A, rot, trans, step)
        with section("outputs"):
            # the points the solve relied on, at the final pose: its robust median-distance weights
            inliers = (robust_weights(plane_terms(apply_transform(A, src0), target)[3]) > 0).cpu().numpy()
            step_np = step.cpu().numpy()
            A_np = A.double().cpu().numpy()
        return [UpdateResult(refined_pose(r.cam_from_model, norms[b], A_np[b]), tuple(traces[b]),
                             {"inlier_fraction": float(inliers[b].mean())}, inliers[b],
                             step_size=float(step_np[b]))
                for b, r in enumerate(requests)]

    def _kernel_update(self, requests, src0, target, norms) -> list[UpdateResult]:
        """``update`` through ``kernel.run_gn``: the same steps, one compiled call."""
        from trackagent.agent.kernel import run_gn  # local: numba (~0.5 s) only for a first kernel update

        c = self.config
        with section("kernel"):
            A, steps, size, inliers = run_gn(src0.numpy(), target, c.iterations, c.gn_iterations, c.quantise)
        with section("outputs"):
            A_np = A.astype(np.float64)
            traces: list[list[IterationRecord]] = [[] for _ in requests]
            if self.trace_iterations:
                for k in range(c.iterations):
                    for b, r in enumerate(requests):
                        traces[b].append(IterationRecord(k, refined_pose(r.cam_from_model, norms[b], A_np[k, b]), {
                            "action": [round(float(a), 5) for a in steps[k, b]]},
                            step_size=float(np.abs(steps[k, b]).sum())))
        return [UpdateResult(refined_pose(r.cam_from_model, norms[b], A_np[-1, b]), tuple(traces[b]),
                             {"inlier_fraction": float(inliers[b].mean())}, inliers[b], step_size=float(size[b]))
                for b, r in enumerate(requests)]

    def _trace(self, traces, k, requests, norms, A, rot, trans, step) -> None:
        A_np = A.double().cpu().numpy()
        action = torch.cat([rot, trans], -1).cpu().numpy()
        for b, r in enumerate(requests):
            traces[b].append(IterationRecord(k, refined_pose(r.cam_from_model, norms[b], A_np[b]), {
                "action": [round(float(a), 5) for a in action[b]]}, step_size=float(step[b])))
