"""Training of the agent from scratch on synthetic depth: Behavioural Cloning + PPO.

Per batch: B trajectories of ``trajectory_frames`` consecutive frames (a random stride of
1..``max_stride``, so the motion covers the keyframe gaps of the benchmark too), each frame
aligned in ``agent.iterations`` steps, starting near the ground truth of the first frame;
later frames start from the previous frame's final estimate, as in tracking. At every step
the network is trained to imitate the expert (cross-entropy per axis) and to segment the
foreground (BCE); the actions taken are the policy's (sampled, or argmax with ``rollout``
greedy), each replaced by the expert's with probability ``expert_mix`` (moving linearly to
``expert_mix_final`` over ``expert_mix_epochs``; by default a constant 0.2), rewarded by the
Chamfer step reward, and stored in two replay buffers (in-frame steps; final steps across
frames) from which PPO updates are made (``ppo``; off: behavioural cloning only).
Every epoch: validation ADD/ADI AUC on held-out synthetic scenes, a JSONL log line and an
atomic checkpoint that ``train`` resumes from.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from trackagent.agent.actions import N_CLASSES, expert_classes, step_transform
from trackagent.agent.align import ObjectBank, apply_transform, clouds, refined_pose
from trackagent.agent.checkpoint import (
    Checkpoint,
    CheckpointError,
    build_network,
    load_checkpoint,
    save_checkpoint,
)
from trackagent.agent.network import AgentNet
from trackagent.agent.updater import AgentUpdater
from trackagent.data.bop import BopDataset, BopError
from trackagent.data.objects import ycbv_object
from trackagent.data.synth import SynthConfig
from trackagent.data.synth.noise import NOISE_PRESETS
from trackagent.geometry import invert_transform, perturb_transform
from trackagent.runtime import DeviceError, check_device, git_revision
from trackagent.score.metrics import add_error, adi_error, auc
from trackagent.score.stats import grouped_auc_interval
from trackagent.track.updater import UpdateRequest
from trackagent.train.config import TrainConfig
from trackagent.train.data import PoolConfig, TrajectorySampler, build_pools
from trackagent.train.distributed import (
    SINGLE,
    Dist,
    check_batch,
    from_env,
    weights_digest,
)
from trackagent.train.ppo import (
    ReplayBuffer,
    Transition,
    chamfer,
    gae,
    log_prob,
    ppo_loss,
    step_reward,
)
from trackagent.train.probe import ProbeConfig, build_probe_set, run_probe
from trackagent.train.real_depth import track_real_depth

__all__ = ["TrainConfig", "TrainError", "train", "validate", "export_checkpoint", "LAST", "FINAL", "LOG"]

log = logging.getLogger("trackagent")

LAST, FINAL, LOG = "last.pt", "final.pt", "log.jsonl"
TRAIN_SCENE_BASE, VAL_SCENE_BASE = 1000, 2000
"""Training scenes get ids 1001.., validation scenes 2001.. (never the test ids 48-59)."""


class TrainError(RuntimeError):
    """Training cannot start or resume (message names the fix)."""


# Settings that may change when a run resumes (more epochs; another device or thread count).
_RESUMABLE = {"epochs", "device", "threads", "snapshot_every", "probe_samples", "real_depth", "real_depth_frames"}
"""Settings a resumed run may change: they do not change what is learned."""


def _pools(cfg: TrainConfig, cache: Path, progress):
    if cfg.noise not in NOISE_PRESETS:
        raise TrainError(f"noise {cfg.noise!r}: use one of {', '.join(NOISE_PRESETS)}")
    synth = SynthConfig(split="train", frames=cfg.scene_frames, seed=cfg.seed, noise_model=NOISE_PRESETS[cfg.noise])
    pool_cfg = PoolConfig(frames=cfg.scene_frames, normals=cfg.agent.dense_prev > 0)
    paths = None
    if cfg.camera_paths:
        if Path(cfg.camera_paths).is_file():
            raise TrainError(f"--camera-paths {cfg.camera_paths} is a file: give the folder of TUM .txt trajectories "
                             f"(e.g. {Path(cfg.camera_paths).parent}); each scene takes one of them")
        paths = sorted(Path(cfg.camera_paths).glob("*.txt"))
        if not paths:
            raise TrainError(f"--camera-paths {cfg.camera_paths}: no TUM .txt trajectories there")
    train_ids = [TRAIN_SCENE_BASE + k for k in range(1, cfg.scenes + 1)]
    val_ids = [VAL_SCENE_BASE + k for k in range(1, cfg.val_scenes + 1)]
    n = len(train_ids) + len(val_ids)
    tick = (lambda k, _: progress("scenes", k, n)) if progress else None
    train = build_pools(cache, train_ids, synth, pool_cfg, paths, tick)
    tick_v = (lambda k, _: progress("scenes", len(train_ids) + k, n)) if progress else None
    val = build_pools(cache, val_ids, synth, pool_cfg, None, tick_v)
    return train, val


class _Rollout:
    """Per-frame inputs of a trajectory batch in the agent's normalised space."""

    def __init__(self, bank: ObjectBank, device: torch.device):
        self.bank, self.device = bank, device

    def tensor(self, a) -> torch.Tensor:
        return torch.as_tensor(np.stack(a), dtype=torch.float32, device=self.device)

    def frame(self, obj_ids, est, gt, seg, prev_seg, rng, dense_points: int = 0, prev_dense=None):
        src, prev, model, dbase = [], [], [], []
        objs = [ycbv_object(int(oid)) for oid in obj_ids]
        grid = self.bank.grid_target(objs, self.device)
        for b, obj in enumerate(objs):
            e = self.bank.get(obj)
            s, p = clouds(e, est[b], seg[b], None if prev_seg is None else prev_seg[b], len(seg[b]), rng,
                          dense_points, None if prev_dense is None else prev_dense[b])
            src.append(s)
            prev.append(p)
            model.append(e.points_normals)
            G = e.target_pose(gt[b], est[b])
            dbase.append(e.norm @ invert_transform(G) @ est[b] @ np.linalg.inv(e.norm))
        return self.tensor(src), self.tensor(prev), self.tensor(model), self.tensor(dbase), grid


def _bc_loss(out, rot_exp, trans_exp) -> torch.Tensor:
    pairs = out.parts or ((out.rot_logits, out.trans_logits),)
    loss = 0.0
    for rl, tl in pairs:
        loss = loss + F.nll_loss(rl.reshape(-1, N_CLASSES), rot_exp.reshape(-1)) \
            + F.nll_loss(tl.reshape(-1, N_CLASSES), trans_exp.reshape(-1))
    return loss / len(pairs)


def _tick(acc: dict, key: str, since: float) -> None:
    """Accumulate the seconds since ``since`` under ``key`` (the epoch's time profile)."""
    acc.setdefault(key, []).append(time.perf_counter() - since)


def _sample(logp: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    B, A, C = logp.shape
    return torch.multinomial(logp.exp().reshape(-1, C), 1, generator=gen).view(B, A)


class _Trainer:
    def __init__(self, cfg: TrainConfig, net: AgentNet, out: Path, ddp: Dist = SINGLE):
        self.cfg, self.net, self.out, self.ddp = cfg, net, out, ddp
        self.device = torch.device(cfg.device)
        self.opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        self.bank = ObjectBank(cfg.agent.target_points, cfg.agent.model_grid)
        self.roll = _Rollout(self.bank, self.device)
        self.in_frame = ReplayBuffer(cfg.buffer_size // ddp.world)  # the ranks' buffers make up one PPO batch
        self.cross = ReplayBuffer(cfg.buffer_size // ddp.world)
        self.gen = torch.Generator(device="cpu").manual_seed(cfg.seed)

    def step(self, loss: torch.Tensor) -> None:
        """Backward, gradients averaged over the ranks, clip, optimizer step."""
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.ddp.average_gradients(self.net)
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
        self.opt.step()

    def ppo_ready(self, buf: ReplayBuffer) -> bool:
        """Time for a PPO step from ``buf`` (when every rank's buffer is full)."""
        return self.cfg.ppo and self.ddp.all(buf.full)

    def lr_at(self, epoch: int) -> float:
        return self.cfg.lr * (0.3 if epoch >= self.cfg.lr_drop_epoch else 1.0)

    def mix_at(self, epoch: int) -> float:
        c = self.cfg
        frac = min(1.0, epoch / max(c.expert_mix_epochs, 1e-9))
        return c.expert_mix + (c.expert_mix_final - c.expert_mix) * frac

    def _ppo(self, buf: ReplayBuffer, acc: dict) -> None:
        t_ppo = time.perf_counter()
        batch = buf.drain()
        grid = self.bank.grid_of_slots(batch.slots) if self.cfg.agent.model_grid else None
        targets = self.net.embed_targets(batch.prev, batch.model, grid)
        out = self.net(batch.source, targets)
        loss, info = ppo_loss(out, batch, self.cfg.ppo_clip, self.cfg.value_coef, self.cfg.entropy_coef)
        self.step(loss)
        for k, v in info.items():
            acc.setdefault(k, []).append(v)
        _tick(acc, "time_ppo", t_ppo)

    def batch(self, traj, mix: float, rng: np.random.Generator, acc: dict) -> None:
        cfg, dev = self.cfg, self.device
        B, L = len(traj.obj_ids), cfg.trajectory_frames
        est = np.stack([perturb_transform(g, rng.uniform(0, cfg.init_rot_deg), rng.uniform(0, cfg.init_trans_m), rng)
                        for g in traj.gt[:, 0]])
        prev_seg = None
        err_prev = torch.zeros(B, device=dev)
        cross_steps, cross_rewards, cross_values = [], [], []
        for j in range(L):
            if j > 0:
                est = np.stack([perturb_transform(e, rng.uniform(0, cfg.frame_rot_deg),
                                                  rng.uniform(0, cfg.frame_trans_m), rng) for e in est])
            seg = traj.segments[:, j]
            t_prep = time.perf_counter()
            src0, prev, model, dbase, grid = self.roll.frame(
                traj.obj_ids, est, traj.gt[:, j], seg, prev_seg, rng, cfg.agent.dense_prev,
                traj.dense[:, j - 1] if j > 0 and traj.dense is not None else None)
            slots = grid.slots if grid is not None else torch.zeros(B, dtype=torch.long, device=dev)
            _tick(acc, "time_prep", t_prep)
            t_roll = time.perf_counter()
            labels = torch.as_tensor(traj.labels[:, j], dtype=torch.float32, device=dev)
            o_sub = model[:, ::4, :3]
            targets = self.net.embed_targets(prev, model, grid)
            A = torch.eye(4, device=dev).repeat(B, 1, 1)
            resid = dbase  # maps the current source onto its GT placement; A = I so far
            err = chamfer(apply_transform(resid, o_sub), o_sub)
            bc = seg_loss = 0.0
            agree = []
            rewards, values, steps = [], [], []
            for k in range(cfg.agent.iterations):
                src = apply_transform(A, src0)
                out = self.net(src, targets)
                centroid = src.mean(1)
                er, et = expert_classes(resid, centroid)
                bc = bc + _bc_loss(out, er, et)
                seg_loss = seg_loss + F.binary_cross_entropy_with_logits(out.seg_logits, labels)
                with torch.no_grad():
                    if cfg.rollout == "greedy":
                        ar, at = out.rot_logits.argmax(-1), out.trans_logits.argmax(-1)
                    else:
                        ar, at = _sample(out.rot_logits, self.gen), _sample(out.trans_logits, self.gen)
                    use_expert = torch.rand(B, generator=self.gen) < mix
                    ar = torch.where(use_expert[:, None], er, ar)
                    at = torch.where(use_expert[:, None], et, at)
                    logp = log_prob(out.rot_logits, out.trans_logits, ar, at)
                    agree.append(float(((out.rot_logits.argmax(-1) == er).float().mean()
                                        + (out.trans_logits.argmax(-1) == et).float().mean()) / 2))
                    A = step_transform(ar, at, centroid) @ A
                    resid = dbase @ torch.linalg.inv(A)
                    new_err = chamfer(apply_transform(resid, o_sub), o_sub)
                    rewards.append(step_reward(err, new_err))
                    values.append(out.value.detach())
                    steps.append((src.detach(), ar, at, logp, ~use_expert))
                    err = new_err
            loss = (cfg.bc_coef * bc + cfg.seg_coef * seg_loss) / cfg.agent.iterations
            _tick(acc, "time_forward", t_roll)
            t_back = time.perf_counter()
            self.step(loss)
            _tick(acc, "time_backward", t_back)
            acc.setdefault("bc_loss", []).append(float(bc.detach()) / cfg.agent.iterations)
            acc.setdefault("seg_loss", []).append(float(seg_loss.detach()) / cfg.agent.iterations)
            acc.setdefault("expert_agreement", []).append(float(np.mean(agree)))
            # in-frame PPO buffer: GAE over the frame's steps
            rw, vl = torch.stack(rewards, 1), torch.stack(values, 1)
            adv, ret = gae(rw, vl, cfg.gamma, cfg.gae_lambda)
            acc.setdefault("reward_in_frame", []).append(float(rw.mean()))
            keep = torch.rand(B, cfg.agent.iterations, generator=self.gen) < (cfg.buffer_fraction if cfg.ppo else 0.0)
            for k, (s, ar, at, lp, own) in enumerate(steps):
                sel = (keep[:, k] & own).to(dev)  # PPO learns from the policy's own actions only
                if sel.any():
                    self.in_frame.add(Transition(s[sel], prev[sel], model[sel], ar[sel], at[sel], lp[sel],
                                                 adv[sel, k], ret[sel, k], slots[sel]))
                if self.ppo_ready(self.in_frame):
                    self._ppo(self.in_frame, acc)
            # cross-frame: the final estimate against the previous frame's
            cross_rewards.append(step_reward(err_prev, err))
            cross_values.append(values[-1])
            cross_steps.append((steps[-1], prev, model, slots))
            err_prev = err
            acc.setdefault("final_error", []).append(float(err.mean()))
            A_np = A.double().cpu().numpy()
            for b, oid in enumerate(traj.obj_ids):
                est[b] = refined_pose(est[b], self.bank.get(ycbv_object(int(oid))).norm, A_np[b])
            prev_seg = seg
        rw, vl = torch.stack(cross_rewards, 1), torch.stack(cross_values, 1)
        adv, ret = gae(rw, vl, cfg.gamma, cfg.gae_lambda)
        acc.setdefault("reward_cross_frame", []).append(float(rw.mean()))
        for j, ((s, ar, at, lp, own), prev, model, slots) in enumerate(cross_steps):
            if own.any():
                o = own.to(dev)
                self.cross.add(Transition(s[o], prev[o], model[o], ar[o], at[o], lp[o], adv[o, j], ret[o, j], slots[o]))
            if self.ppo_ready(self.cross):
                self._ppo(self.cross, acc)


def validate(net: AgentNet, sampler: TrajectorySampler, n: int, seed: int, device: str = "cpu") -> dict:
    """ADD / ADI AUC of the greedy agent on fixed validation trajectories (GT start, no
    reinit; every frame's final estimate is one sample). Also the AUC of holding the start
    pose, for scale."""
    rng = np.random.default_rng(seed)
    traj = sampler.sample(rng, n)
    updater = AgentUpdater(net, device=device, seed=seed)
    models = [ycbv_object(int(o)) for o in traj.obj_ids]
    est = traj.gt[:, 0].copy()
    prev = [None] * n
    add, adi, hold, traj_of = [], [], [], []
    was_training = net.training
    net.eval()
    for j in range(traj.segments.shape[1]):
        reqs = [UpdateRequest(models[b], traj.segments[b, j].astype(np.float64), prev[b], est[b], j == 0,
                              traj.dense[b, j - 1].astype(np.float64) if j > 0 and traj.dense is not None else None)
                for b in range(n)]
        res = updater.update(reqs)
        for b in range(n):
            gt = traj.gt[b, j]
            est[b] = res[b].cam_from_model
            prev[b] = reqs[b].segment
            add.append(add_error(models[b].points, est[b], gt))
            adi.append(adi_error(models[b].points, est[b], gt))
            hold.append(add_error(models[b].points, traj.gt[b, 0], gt))
            traj_of.append(b)
    net.train(was_training)
    ci = grouped_auc_interval(add, traj_of)  # a trajectory's frames together
    return {"val_add_auc": auc(add), "val_adi_auc": auc(adi), "val_hold_add_auc": auc(hold),
            "val_add_auc_low": ci.low, "val_add_auc_high": ci.high}


def _check_resume(ckpt: Checkpoint, cfg: TrainConfig, path: Path) -> None:
    """TrainError unless ``cfg`` continues the run of ``ckpt`` (nested or older flat config;
    the network it holds is ``ckpt.agent``)."""
    old = TrainConfig.from_dict(ckpt.train_config, agent=ckpt.agent).settings()
    new = cfg.settings()
    diff = [k for k in new if k not in _RESUMABLE and old[k] != new[k]]
    if diff:
        raise TrainError(f"{path} was trained with other settings ({', '.join(diff)}); resume with the same "
                         "settings, or use another --out (or --restart) to start afresh")


def train(cfg: TrainConfig, out_dir: str | Path, progress: Callable | None = None,
          restart: bool = False, cache_dir: str | Path | None = None) -> Path:
    """Train (or resume) into ``out_dir``: last.pt (every epoch), final.pt, log.jsonl and
    the rendered scene pools in ``cache_dir`` (default ``out_dir/cache``; runs with the same
    scene settings can share one).

    Under ``torchrun`` (WORLD_SIZE > 1) every process runs this function as one rank of a
    data-parallel run (``trackagent.train.distributed``): ``batch_size`` is the global batch,
    split over the ranks; rank 0 reports ``progress`` and writes the files.

    ``progress(stage, done, total, info)`` reports ``scenes`` (rendering), ``batches`` and
    ``epoch`` (info: the epoch's log line).
    Returns the final checkpoint's path."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    try:
        check_batch(cfg.batch_size, world, cfg.buffer_size)
    except ValueError as exc:
        raise TrainError(str(exc)) from None
    try:
        check_device(cfg.device)
    except DeviceError as exc:
        raise TrainError(f"--{exc}") from None
    if cfg.real_depth:
        try:
            if not BopDataset(cfg.real_depth).scene_ids():
                raise BopError(f"{cfg.real_depth} holds no scenes")
        except BopError as exc:
            raise TrainError(f"--real-depth: {exc}") from None
    ddp = from_env(cfg.device)
    try:
        return _train(cfg, Path(out_dir), progress if ddp.main else None, restart, cache_dir, ddp)
    finally:
        ddp.close()


def _rank0_first(ddp: Dist, fn: Callable):
    """``fn()`` on rank 0, then on the others (which then read what rank 0 cached)."""
    if not ddp.main:
        ddp.barrier()
    result = fn()
    if ddp.main:
        ddp.barrier()
    return result


def _train(cfg: TrainConfig, out: Path, progress: Callable | None, restart: bool,
           cache_dir: str | Path | None, ddp: Dist) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    device = f"cuda:{ddp.local_rank}" if cfg.device.startswith("cuda") and ddp.world > 1 else cfg.device
    last = out / LAST
    stats = {"epoch": 0, "batches": 0, "seconds": 0.0}
    net = AgentNet(cfg.agent)
    ckpt = None
    if last.is_file() and not restart:
        try:
            ckpt = load_checkpoint(last)
        except CheckpointError as e:
            raise TrainError(f"{e} (or pass --restart to train afresh in {out})") from None
        _check_resume(ckpt, cfg, last)
        net = build_network(ckpt, last)
        stats = dict(ckpt.stats)
        log.info("resuming %s at epoch %d", last, stats["epoch"])
    elif restart and (out / LOG).exists() and ddp.main:
        (out / LOG).unlink()
    if ddp.main:
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    net.to(device).train()
    epochs = [e[0] for e in ddp.gather([float(stats["epoch"])])]
    if len(set(epochs)) != 1:
        raise TrainError(f"the ranks resume from different epochs {epochs} (a node does not see {last}): put --out "
                         "on a file system every node sees")
    ddp.broadcast(net)  # the ranks start from rank 0's weights
    trainer = _Trainer(replace(cfg, device=device), net, out, ddp)
    rng = np.random.default_rng([cfg.seed, stats["epoch"]])
    if ckpt is not None and ckpt.optimizer:
        trainer.opt.load_state_dict(ckpt.optimizer)
    if ckpt is not None and ckpt.rng:
        trainer.gen.set_state(ckpt.rng["torch"])
        rng.bit_generator.state = json.loads(ckpt.rng["numpy"])

    t_data = time.perf_counter()
    cache = Path(cache_dir) if cache_dir else out / "cache"
    train_pools, val_pools = _rank0_first(ddp, lambda: _pools(
        cfg, cache, (lambda s, d, n: progress(s, d, n, {})) if progress else None))
    dense = cfg.agent.dense_prev
    sampler = TrajectorySampler(train_pools, cfg.trajectory_frames, cfg.agent.source_points, max_stride=cfg.max_stride,
                                dense_points=dense)
    val_sampler = TrajectorySampler(val_pools, cfg.trajectory_frames, cfg.agent.source_points,
                                    max_stride=cfg.max_stride, dense_points=dense)
    if ckpt is None:
        stats["data_seconds"] = time.perf_counter() - t_data
    probe_cfg = ProbeConfig(samples=cfg.probe_samples)
    probe_set = build_probe_set(probe_cfg, cfg.agent.source_points, cache) if cfg.probe_samples and ddp.main else None
    total = cfg.epochs * cfg.batches_per_epoch
    steps_per_batch = cfg.batch_size * cfg.trajectory_frames * cfg.agent.iterations
    for epoch in range(stats["epoch"], cfg.epochs):
        t0 = time.perf_counter()
        if ddp.world > 1:  # every rank its own streams, restarted per epoch: a resumed run repeats them
            rng = np.random.default_rng([cfg.seed, epoch, ddp.rank])
            trainer.gen.manual_seed(int(np.random.SeedSequence([cfg.seed, epoch, ddp.rank]).generate_state(1)[0]))
        for g in trainer.opt.param_groups:
            g["lr"] = trainer.lr_at(epoch)
        mix = trainer.mix_at(epoch)
        acc: dict = {}
        for b in range(cfg.batches_per_epoch):
            trainer.batch(sampler.sample(rng, cfg.batch_size // ddp.world), mix, rng, acc)
            stats["batches"] += 1
            stats["steps"] = stats.get("steps", 0) + steps_per_batch
            if progress:
                progress("batches", stats["batches"], total,
                         {"epoch": epoch + 1, "bc": np.mean(acc["bc_loss"][-10:]),
                          "agree": np.mean(acc["expert_agreement"][-10:])})
        train_s = time.perf_counter() - t0
        ranks = _check_ranks(ddp, net, acc)
        t1 = time.perf_counter()
        stats["seconds"] += t1 - t0
        stats["epoch"] = epoch + 1
        stats["world_size"] = ddp.world
        if not ddp.main:
            continue
        val = validate(net, val_sampler, cfg.val_trajectories, cfg.seed + 1, device)
        probe = {}
        if probe_set is not None:
            t_p = time.perf_counter()
            probe = {f"probe_{k}": v for k, v in run_probe(net, probe_set, probe_cfg, device).items()}
            probe["probe_seconds"] = round(time.perf_counter() - t_p, 1)
        if cfg.real_depth:
            probe.update(track_real_depth(net, cfg.real_depth, max_frames=cfg.real_depth_frames, device=device))
        stats["seconds"] += time.perf_counter() - t1
        line = {"epoch": epoch + 1, "batches": stats["batches"], "steps": stats["steps"],
                "seconds": round(stats["seconds"], 1), "steps_per_s": round(cfg.batches_per_epoch * steps_per_batch / train_s, 1),
                "lr": trainer.lr_at(epoch), "expert_mix": mix,
                **{k: float(np.mean(v)) for k, v in acc.items() if not k.startswith("time_")},
                **{k: round(float(np.sum(v)), 2) for k, v in acc.items() if k.startswith("time_")}, **val, **probe,
                **ranks}
        stats["last"] = line
        if progress:
            progress("epoch", epoch + 1, cfg.epochs, line)
        with open(out / LOG, "a") as f:
            f.write(json.dumps(line) + "\n")
        log.info("epoch %d: %s", epoch + 1, line)
        save_checkpoint(last, Checkpoint(
            cfg.agent, {k: v.detach().cpu() for k, v in net.state_dict().items()}, cfg.to_dict(),
            dict(stats), trainer.opt.state_dict(),
            {"torch": trainer.gen.get_state(), "numpy": json.dumps(rng.bit_generator.state)}, git_revision()))
        if cfg.snapshot_every and (epoch + 1) % cfg.snapshot_every == 0:
            export_checkpoint(last, out / f"epoch_{epoch + 1:03d}.pt")
    final = out / FINAL
    if ddp.main:
        export_checkpoint(last, final)
    ddp.barrier()
    return final


def _check_ranks(ddp: Dist, net: AgentNet, acc: dict) -> dict:
    """Several ranks: their weight digests must agree (TrainError otherwise); returns the
    log fields ``world_size``, ``rank_weights`` and ``rank_bc_loss`` (per rank)."""
    if ddp.world == 1:
        return {}
    got = ddp.gather([weights_digest(net), float(np.mean(acc.get("bc_loss", [np.nan])))])
    digests = [g[0] for g in got]
    if len(set(digests)) != 1:
        raise TrainError(f"the {ddp.world} ranks' weights differ after a synchronised step (digests {digests}); "
                         "this is a bug: report it with the command line")
    return {"world_size": ddp.world, "rank_weights": [f"{int(d):012x}" for d in digests],
            "rank_bc_loss": [g[1] for g in got]}


def export_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy a training checkpoint without optimizer / RNG state (what ships)."""
    ckpt = load_checkpoint(src)
    return save_checkpoint(dst, replace(ckpt, optimizer=None, rng=None))
