"""Data-parallel training over processes (``torchrun``, or ``launch`` for local processes).

Every rank samples its own share of each batch (``batch_size / world_size`` trajectories,
its own seed streams), computes its gradients, and the gradients are averaged over the ranks
(one all-reduce per optimizer step: gloo on CPU, nccl on GPUs) before the identical optimizer
step on every rank, so the ranks' weights stay equal (checked after every epoch). This is
what ``DistributedDataParallel`` does, done explicitly: the trainer runs the network ten
times per backward (the alignment iterations) and through ``embed_targets`` outside
``forward``, which the DDP module wrapper's one-forward-per-backward reducer does not expect.
PPO steps are taken when every rank's replay buffer is full. Rank 0 renders the scene pools
first (the others then read the cache), validates, logs and writes the checkpoints.
"""

from __future__ import annotations

import hashlib
import os
import socket
from dataclasses import dataclass
from typing import Callable

import torch
import torch.distributed as dist

__all__ = ["Dist", "SINGLE", "from_env", "launch", "env_rank", "check_batch"]


@dataclass(frozen=True)
class Dist:
    """This process's place in the run (``SINGLE``: one process, every method a no-op)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False
    """This context initialised the process group (and destroys it in ``close``)."""

    @property
    def main(self) -> bool:
        """Rank 0: validates, logs and writes."""
        return self.rank == 0

    def all(self, flag: bool) -> bool:
        """True when ``flag`` is true on every rank (a collective: call it on all ranks)."""
        if self.world == 1:
            return flag
        t = torch.tensor([1 if flag else 0], dtype=torch.int32, device=self._device())
        dist.all_reduce(t, op=dist.ReduceOp.MIN)
        return bool(t.item())

    def average_gradients(self, module: torch.nn.Module) -> None:
        """Replace every gradient by its mean over the ranks (one flat all-reduce)."""
        if self.world == 1:
            return
        params = [p for p in module.parameters() if p.requires_grad]
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world
        offset = 0
        for p, g in zip(params, grads):
            n = g.numel()
            p.grad = flat[offset:offset + n].view_as(p).clone()
            offset += n

    def broadcast(self, module: torch.nn.Module) -> None:
        """Rank 0's parameters and buffers on every rank."""
        if self.world == 1:
            return
        for t in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(t.data, src=0)

    def gather(self, values: list[float]) -> list[list[float]]:
        """Every rank's ``values`` (same length on all ranks), by rank."""
        if self.world == 1:
            return [list(values)]
        t = torch.tensor(values, dtype=torch.float64, device=self._device())
        out = [torch.zeros_like(t) for _ in range(self.world)]
        dist.all_gather(out, t)
        return [o.tolist() for o in out]

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def close(self) -> None:
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()

    def _device(self) -> torch.device:
        return torch.device("cuda", self.local_rank) if dist.get_backend() == "nccl" else torch.device("cpu")


SINGLE = Dist()


def weights_digest(module: torch.nn.Module) -> float:
    """A number that differs when the weights differ (the first 6 bytes of their SHA-256, exact as a float)."""
    h = hashlib.sha256()
    for t in module.state_dict().values():
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return float(int.from_bytes(h.digest()[:6], "big"))


def env_rank() -> int:
    """This process's rank as ``torchrun`` sets it (0 outside torchrun)."""
    return int(os.environ.get("RANK", "0"))


def check_batch(batch_size: int, world: int, buffer_size: int) -> None:
    """ValueError with the fix when the world size does not divide the batch."""
    if batch_size % world:
        fits = [n for n in range(1, batch_size + 1) if batch_size % n == 0]
        raise ValueError(f"{world} processes do not divide --batch-size {batch_size} (every process trains "
                         f"batch_size / processes trajectories): use --batch-size {world * max(1, round(batch_size / world))} "
                         f"or a process count in {fits}")
    if buffer_size < world:
        raise ValueError(f"replay buffers of {buffer_size} cannot be shared by {world} processes: use fewer processes")


def from_env(device: str) -> Dist:
    """The run's context from ``torchrun``'s environment (RANK, WORLD_SIZE, LOCAL_RANK,
    MASTER_ADDR, MASTER_PORT); initialises the process group (nccl for cuda, else gloo)
    unless it already is. One process without those variables: ``SINGLE``."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return SINGLE
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    owns = not dist.is_initialized()
    if owns:
        cuda = device.startswith("cuda")
        if cuda:
            torch.cuda.set_device(local)
        dist.init_process_group("nccl" if cuda else "gloo", rank=rank, world_size=world)
    return Dist(rank, world, local, owns)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _entry(rank: int, world: int, port: int, fn: Callable, args: tuple) -> None:
    os.environ.update({"RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world),
                       "LOCAL_WORLD_SIZE": str(world), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    fn(*args)


def launch(nprocs: int, fn: Callable, args: tuple = ()) -> None:
    """Run ``fn(*args)`` in ``nprocs`` local spawned processes with the environment
    ``torchrun --standalone --nproc-per-node nprocs`` would give them; raises when one fails.
    ``fn`` must be importable (a module-level function)."""
    import torch.multiprocessing as mp  # local: torch (~1 s to import) only where tensors are needed

    mp.start_processes(_entry, args=(nprocs, _free_port(), fn, args), nprocs=nprocs, join=True,
                       start_method="spawn")
