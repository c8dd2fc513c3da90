"""The TrackAgent network: PointNet-like encoders, a segmentation branch and a discrete
policy with a value head, in five fusion variants.

State (``hybrid``, the paper's TrackAgent): [φ_reg(P_t), φ_reg(P_{t-1}), φ_ref(P_t),
φ_ref(O_t)], global max-pooled features; P_t is the observed segment moved by the current
estimate into the normalised model frame, P_{t-1} the previous segment under the previous
estimate, O_t the model's points. The targets do not move within a frame, so their
embeddings are computed once (``embed_targets``) and reused for all iterations.

The segmentation branch (SporeAgent, Bauer et al. 2022) predicts per-point inlier logits of
P_t from local + global features of the first encoder; the state's source max-pool runs over
the predicted inliers only.

Encoders (``AgentConfig.encoder``): ``pointnet`` embeds each cloud on its own (the paper's
design); ``geo`` embeds P_t *against* each target — per-point point-to-plane terms against
the nearest target point (``trackagent.agent.geo``), mean + max pooled over the inliers, plus
optionally the Gauss-Newton step of those terms (``gn_state``). O_t comes with the mesh's
normals, P_{t-1} with normals from its own neighbourhoods.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from trackagent.agent.actions import N_CLASSES
from trackagent.agent.config import FUSIONS, AgentConfig
from trackagent.agent.geo import (
    GridTarget,
    gn_features,
    icp_step_joint,
    knn_normals,
    plane_terms,
)
from trackagent.agent.spec import GEO_FEATURES, GN_FEATURES
from trackagent.timing import section

__all__ = ["FUSIONS", "AgentConfig", "AgentNet", "PolicyOutput"]

class PointEncoder(nn.Module):
    """Shared per-point MLP (ReLU), returning (first-layer features, last-layer features)."""

    def __init__(self, widths: tuple[int, ...], input_scale: float = 1.0, inputs: int = 3,
                 final_relu: bool = True):
        super().__init__()
        dims = (inputs, *widths)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.input_scale = input_scale
        self.final_relu = final_relu

    def forward(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, C) -> ((B, N, widths[0]), (B, N, widths[-1]))."""
        x = torch.relu(self.layers[0](pts * self.input_scale))
        first = x
        last = len(self.layers) - 2
        for k, layer in enumerate(self.layers[1:]):
            x = layer(x)
            x = torch.relu(x) if (k < last or self.final_relu) else x
        return first, x

    def embed(self, pts: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) -> (B, F + 9) global feature: max over points, then the cloud's moments."""
        return torch.cat([self.forward(pts)[1].amax(1), moments(pts)], -1)


_IU = torch.triu_indices(3, 3)


def moments(pts: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """(B, N, 3) points (optionally (B, N) 0/1 weights) -> (B, 9): centroid and the upper
    triangle of the covariance (x10). Max-pooled features learn offsets and rotations slowly
    (measured: translation-direction accuracy 0.73 vs 0.77 after 800 supervised steps, with
    20 % outliers); first and second moments give the policy both directly."""
    w = torch.ones(pts.shape[:2], dtype=pts.dtype, device=pts.device) if weights is None else weights
    w = w / w.sum(1, keepdim=True).clamp_min(1.0)
    c = (pts * w.unsqueeze(-1)).sum(1)
    d = (pts - c.unsqueeze(1)) * w.unsqueeze(-1).sqrt()
    C = d.transpose(1, 2) @ d
    return torch.cat([c, 10.0 * C[:, _IU[0], _IU[1]]], -1)


class SegmentationHead(nn.Module):
    """Per-point inlier logits from local + global features."""

    def __init__(self, local: int, global_: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(local + global_, hidden)
        self.fc2 = nn.Linear(hidden, 1)

    def forward(self, local: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
        """(B, N, L), (B, F) -> (B, N) logits."""
        g = glob.unsqueeze(1).expand(-1, local.shape[1], -1)
        return self.fc2(torch.relu(self.fc1(torch.cat([local, g], -1)))).squeeze(-1)


MOMENTS = 9
"""Extra global features per cloud (``moments``)."""


class PolicyHead(nn.Module):
    """State -> rotation logits (B, 3, 11), translation logits (B, 3, 11), value (B,)."""

    def __init__(self, state: int, hidden: int, separate: bool = False):
        super().__init__()
        trunk = lambda: nn.Sequential(nn.Linear(state, hidden), nn.ReLU(),  # noqa: E731
                                      nn.Linear(hidden, hidden // 2), nn.ReLU())
        self.trunk = trunk()
        self.trunk_trans = trunk() if separate else None
        self.rot = nn.Linear(hidden // 2, 3 * N_CLASSES)
        self.trans = nn.Linear(hidden // 2, 3 * N_CLASSES)
        self.value = nn.Linear(hidden // 2 * (2 if separate else 1), 1)

    def forward(self, state: torch.Tensor):
        h = self.trunk(state)
        b = len(state)
        if self.trunk_trans is None:
            return (self.rot(h).view(b, 3, N_CLASSES), self.trans(h).view(b, 3, N_CLASSES),
                    self.value(h).squeeze(-1))
        ht = self.trunk_trans(state)
        return (self.rot(h).view(b, 3, N_CLASSES), self.trans(ht).view(b, 3, N_CLASSES),
                self.value(torch.cat([h, ht], -1)).squeeze(-1))


@dataclass
class PolicyOutput:
    """One forward pass over a batch of B objects."""

    rot_logits: torch.Tensor
    """(B, 3, 11) rotation action log-probabilities per axis."""
    trans_logits: torch.Tensor
    """(B, 3, 11) translation action log-probabilities per axis."""
    value: torch.Tensor
    """(B,) state value."""
    seg_logits: torch.Tensor
    """(B, N) inlier logits of the source points."""
    parts: tuple = ()
    """``late`` only: the two policies' (rot, trans) log-probabilities, for their own losses."""


def _masked_max(feat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over points of (B, N, F) features where mask (B, N) is True (at least one per row)."""
    return feat.masked_fill(~mask.unsqueeze(-1), float("-inf")).amax(1)


def _masked_mean(feat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    w = mask.unsqueeze(-1).to(feat.dtype)
    return (feat * w).sum(1) / w.sum(1).clamp_min(1.0)


class GeoEncoder(nn.Module):
    """P_t against one target: per-point MLP over point-to-plane terms (``plane_terms``),
    pooled by inlier mean + max, optionally with the Gauss-Newton step of the inliers."""

    def __init__(self, widths: tuple[int, ...], gn_state: bool, final_relu: bool = True, gn_iterations: int = 3):
        super().__init__()
        self.mlp = PointEncoder(widths, 1.0, GEO_FEATURES, final_relu)
        self.gn_state, self.gn_iterations = gn_state, gn_iterations
        self.out_features = 2 * widths[-1] + (GN_FEATURES if gn_state else 0)

    def local(self, source: torch.Tensor, target: torch.Tensor):
        """Per-point features of (B, N, 3) source against a target ((B, M, 6) points + normals, or
        a ``GridTarget``): ((B, N, widths[0]), (B, N, widths[-1]), what ``pool`` needs for the
        Gauss-Newton solve: (source, target, the first iteration's (J, r, dist)))."""
        with section("plane_terms"):
            feats, J, r, dist = plane_terms(source, target)
        with section("mlp"):
            first, last = self.mlp(feats)
        return first, last, (source, target, (J, r, dist))

    def pool(self, last: torch.Tensor, inliers: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        """(B, out_features) global feature over the inlier points; ``step``: the encoder's (B, 6)
        Gauss-Newton step of the inliers (``AgentNet._solve``; None without ``gn_state``)."""
        parts = [_masked_mean(last, inliers), _masked_max(last, inliers)]
        if self.gn_state:
            parts.append(gn_features(step))
        return torch.cat(parts, -1)


class AgentNet(nn.Module):
    """The agent in one of the fusion variants (see ``AgentConfig.fusion``)."""

    def __init__(self, config: AgentConfig | None = None):
        super().__init__()
        self.config = c = config or AgentConfig()
        F = c.widths[-1]
        names = {"hybrid": ("reg", "ref"), "reg": ("reg",), "ref": ("ref",), "early": ("early",),
                 "late": ("reg", "ref")}[c.fusion]
        self.encoder_names = names
        if c.encoder == "geo":
            self.encoders = nn.ModuleDict({n: GeoEncoder(c.widths, c.gn_state, c.final_relu, c.gn_iterations) for n in names})
            state_per_encoder = self.encoders[names[0]].out_features
        else:
            self.encoders = nn.ModuleDict({n: PointEncoder(c.widths, c.input_scale, final_relu=c.final_relu)
                                           for n in names})
            state_per_encoder = 2 * (F + MOMENTS)
        self.seg = SegmentationHead(c.widths[0], F, c.seg_width)
        if c.fusion == "late":
            self.heads = nn.ModuleList(PolicyHead(state_per_encoder, c.head_width, c.separate_trunks) for _ in names)
        else:
            self.heads = nn.ModuleList([PolicyHead(state_per_encoder * len(names), c.head_width, c.separate_trunks)])

    def _solve(self, locals_, inliers: torch.Tensor) -> list:
        """Each geo encoder's Gauss-Newton step of the inliers, all encoders' alignments of a
        batch in one batch of systems (``icp_step_joint``; None without ``gn_state``)."""
        if not self.config.gn_state:
            return [None] * len(locals_)
        source = locals_[0][2][0]
        w = inliers.to(source.dtype)
        its = self.config.gn_iterations
        with section("gauss_newton"):
            return icp_step_joint(source, [jr[1] for _, _, jr in locals_], w, its, [jr[2] for _, _, jr in locals_])

    def kernel_layers(self) -> list[nn.Linear]:
        """The linear layers in the one order the compiled kernel reads them
        (``agent.kernel_network._pack``): each encoder's point MLP (``encoder_names`` order), the
        segmentation head's two layers, the policy head's trunk (then its translation trunk, when
        separate), its rotation, translation and value layers. A layer added to the network is
        added here and read in ``agent.kernel.agent_frame`` (docs/architecture.md)."""
        head = self.heads[0]
        trunk = [head.trunk[0], head.trunk[2]]
        if head.trunk_trans is not None:
            trunk += [head.trunk_trans[0], head.trunk_trans[2]]
        points = [layer for n in self.encoder_names for layer in self.encoders[n].mlp.layers]
        return [*points, self.seg.fc1, self.seg.fc2, *trunk, head.rot, head.trans, head.value]

    def embed_targets(self, prev: torch.Tensor, model: torch.Tensor, grid: GridTarget | None = None):
        """What the source is compared against, computed once per frame: P_{t-1} and O_t as
        (B, M, 6) points + unit normals (or (B, M, 3): normals estimated here), in the
        normalised model frame. ``pointnet``: (B, E, F + 9) one global feature per encoder, in
        ``encoder_names`` order; ``geo``: a list of targets, (B, M_k, 6) clouds with normals, or
        ``grid`` (the dense O_t of ``AgentConfig.model_grid``) for the refinement encoder."""
        if self.config.encoder == "geo":
            with torch.no_grad():
                prev6, model6 = (c if c.shape[-1] == 6 else torch.cat([c, knn_normals(c)], -1) for c in (prev, model))
                clouds = {"reg": prev6, "ref": grid if grid is not None else model6}
                if "early" in self.encoder_names:
                    clouds["early"] = torch.cat([prev6[:, :prev6.shape[1] // 2], model6[:, model6.shape[1] // 2:]], 1)
                return [clouds[n] for n in self.encoder_names]
        prev, model = prev[..., :3], model[..., :3]
        feats = []
        for n in self.encoder_names:
            if n == "reg":
                feats.append(self.encoders[n].embed(prev))
            elif n == "ref":
                feats.append(self.encoders[n].embed(model))
            else:  # early: one merged target cloud
                half = prev.shape[1] // 2
                feats.append(self.encoders[n].embed(torch.cat([prev[:, :half], model[:, half:]], 1)))
        return torch.stack(feats, 1)

    def _source_states(self, source: torch.Tensor, targets):
        """Per-encoder state parts of the source and the segmentation logits."""
        if self.config.encoder == "geo":
            locals_ = [self.encoders[n].local(source, targets[k]) for k, n in enumerate(self.encoder_names)]
            first, last, _ = locals_[0]
            with section("seg_head"):
                seg_logits = self.seg(first, last.amax(1))
            inliers = (seg_logits > 0).detach()
            inliers = inliers | ~inliers.any(1, keepdim=True)  # none predicted: use every point
            steps = self._solve(locals_, inliers)
            states = [self.encoders[n].pool(la, inliers, st)
                      for n, (_, la, jr), st in zip(self.encoder_names, locals_, steps)]
            return states, seg_logits
        first_name = self.encoder_names[0]
        local, feat = self.encoders[first_name](source)
        seg_logits = self.seg(local, feat.amax(1))
        inliers = (seg_logits > 0).detach()
        inliers = inliers | ~inliers.any(1, keepdim=True)  # none predicted: use every point
        mom = moments(source, inliers.to(source.dtype))
        src_feats = [torch.cat([_masked_max(feat, inliers), mom], -1)]
        for n in self.encoder_names[1:]:
            src_feats.append(torch.cat([_masked_max(self.encoders[n](source)[1], inliers), mom], -1))
        return [torch.cat([s, targets[:, k]], -1) for k, s in enumerate(src_feats)], seg_logits

    def forward(self, source: torch.Tensor, targets) -> PolicyOutput:
        """(B, N, 3) source in the normalised model frame and the targets of ``embed_targets``."""
        states, seg_logits = self._source_states(source, targets)
        if self.config.fusion != "late":
            with section("policy_head"):
                r, t, v = self.heads[0](torch.cat(states, -1))
            return PolicyOutput(torch.log_softmax(r, -1), torch.log_softmax(t, -1), v, seg_logits)
        outs = [h(s) for h, s in zip(self.heads, states)]
        parts = tuple((torch.log_softmax(r, -1), torch.log_softmax(t, -1)) for r, t, _ in outs)
        # merged distribution: the renormalised geometric mean of the two policies'
        rot = torch.log_softmax(sum(p[0] for p in parts) / len(parts), -1)
        trans = torch.log_softmax(sum(p[1] for p in parts) / len(parts), -1)
        value = sum(o[2] for o in outs) / len(outs)
        return PolicyOutput(rot, trans, value, seg_logits, parts)
