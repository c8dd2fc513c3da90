"""Rewards, advantages, replay buffers and the PPO loss (Schulman et al. 2017) of training.

Reward (ReAgent / TrackAgent): +0.5 when a step brings the estimate closer to the ground
truth (Chamfer distance of the model points under both poses), -0.1 when it stays equal,
-0.6 when it moves away. Applied over the iterations of a frame and, on the frames' final
estimates, across frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["REWARD_CLOSER", "REWARD_EQUAL", "REWARD_FARTHER", "chamfer", "step_reward", "gae",
           "ReplayBuffer", "ppo_loss"]

REWARD_CLOSER, REWARD_EQUAL, REWARD_FARTHER = 0.5, -0.1, -0.6
DUAL_CLIP = 3.0
"""Lower bound of the surrogate for negative advantages, in units of the advantage."""


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance of (B, N, 3) and (B, M, 3) point sets: (B,)."""
    d = torch.cdist(a, b)
    return 0.5 * (d.min(2).values.mean(1) + d.min(1).values.mean(1))


def step_reward(before: torch.Tensor, after: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(B,) rewards from the distances before and after a step."""
    r = torch.full_like(after, REWARD_EQUAL)
    r = torch.where(after < before - eps, torch.full_like(r, REWARD_CLOSER), r)
    return torch.where(after > before + eps, torch.full_like(r, REWARD_FARTHER), r)


def gae(rewards: torch.Tensor, values: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over (B, K) rewards and values of one episode
    (terminal after the last step). Returns (advantages, returns), both (B, K)."""
    B, K = rewards.shape
    adv = torch.zeros_like(rewards)
    last = torch.zeros(B, dtype=rewards.dtype, device=rewards.device)
    for k in reversed(range(K)):
        nxt = values[:, k + 1] if k + 1 < K else torch.zeros_like(last)
        delta = rewards[:, k] + gamma * nxt - values[:, k]
        last = delta + gamma * lam * last
        adv[:, k] = last
    return adv, adv + values


@dataclass
class Transition:
    """A batch of stored steps (all tensors share the first dimension)."""

    source: torch.Tensor
    prev: torch.Tensor
    model: torch.Tensor
    rot: torch.Tensor
    trans: torch.Tensor
    logp: torch.Tensor
    advantage: torch.Tensor
    ret: torch.Tensor
    slots: torch.Tensor
    """(B,) surface-grid slots of the objects (``ObjectBank.grid_target``; zeros without grids)."""


class ReplayBuffer:
    """Fixed-capacity store of transitions; ``full`` once ``capacity`` steps are in."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._items: list[Transition] = []
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def full(self) -> bool:
        return self._n >= self.capacity

    def add(self, t: Transition) -> None:
        room = self.capacity - self._n
        if room <= 0:
            return
        if len(t.rot) > room:
            t = Transition(*(getattr(t, f)[:room] for f in Transition.__dataclass_fields__))
        self._items.append(t)
        self._n += len(t.rot)

    def drain(self) -> Transition:
        """All stored steps as one batch; empties the buffer."""
        out = Transition(*(torch.cat([getattr(i, f) for i in self._items])
                           for f in Transition.__dataclass_fields__))
        self._items, self._n = [], 0
        return out


def log_prob(rot_logp: torch.Tensor, trans_logp: torch.Tensor, rot: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """Joint log-probability of the six per-axis actions: (B,)."""
    return (rot_logp.gather(-1, rot.unsqueeze(-1)).squeeze(-1).sum(-1)
            + trans_logp.gather(-1, trans.unsqueeze(-1)).squeeze(-1).sum(-1))


def entropy(rot_logp: torch.Tensor, trans_logp: torch.Tensor) -> torch.Tensor:
    """Summed per-axis entropy: (B,)."""
    return -(rot_logp.exp() * rot_logp).sum((-1, -2)) - (trans_logp.exp() * trans_logp).sum((-1, -2))


def ppo_loss(out, batch: Transition, clip: float, value_coef: float, entropy_coef: float) -> tuple[torch.Tensor, dict]:
    """Clipped surrogate + value + entropy loss of a network output on stored transitions."""
    lp = log_prob(out.rot_logits, out.trans_logits, batch.rot, batch.trans)
    # the log-ratio is clamped and, for negative advantages, the ratio capped (dual-clip PPO,
    # Ye et al. 2020): replayed steps are a few updates old, and one far-off ratio must not
    # dominate the batch
    ratio = (lp - batch.logp).clamp(-20.0, 5.0).exp()
    adv = batch.advantage
    adv = (adv - adv.mean()) / (adv.std() + 1e-6) if len(adv) > 1 else adv
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
    surrogate = torch.where(adv < 0, torch.max(surrogate, DUAL_CLIP * adv), surrogate)
    policy = -surrogate.mean()
    value = (out.value - batch.ret).pow(2).mean()
    ent = entropy(out.rot_logits, out.trans_logits).mean()
    loss = policy + value_coef * value - entropy_coef * ent
    return loss, {"ppo_policy": float(policy.detach()), "ppo_value": float(value.detach()), "entropy": float(ent.detach())}
