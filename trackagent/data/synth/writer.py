"""Writing planned scenes to disk as BOP folders, serially or over processes, scene by scene:
each finished scene is recorded at once (its models, its manifest entry), so an interrupted
generation resumes where it stopped and a rerun skips what is complete. An interrupt stops the
worker processes at once; staging folders that killed writers left behind are removed.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue as queue_mod
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from trackagent.data.bop import (
    models_info_entries,
    remove_stale_staging,
    write_models_info,
    write_scene,
)
from trackagent.data.objects import ycbv_object
from trackagent.data.synth.config import DEPTH_SCALE, Progress
from trackagent.data.synth.frames import FrameRenderer, rendered_frames, ScenePlan
from trackagent.data.synth.manifest import MANIFEST_NAME, write_manifest, scene_status
from trackagent.data.synth.noise import NoiseConfig

__all__ = ["MANIFEST_NAME"]

log = logging.getLogger("trackagent")


_PlanTask = tuple[Callable[..., ScenePlan], tuple]
"""A picklable recipe for one scene: (top-level plan builder, its arguments)."""


SceneDone = Callable[[int, list[int]], None]
"""Called with (scene_id, obj_ids) as soon as a scene's folder is in place."""


def _render_scenes(tasks: Sequence[_PlanTask], root: Path, split: str, size: tuple[int, int],
                   noise: NoiseConfig | None, tick: Callable[[], None],
                   on_scene: SceneDone | None = None) -> list[tuple[int, list[int]]]:
    """Build, render and write each task's scene as ROOT/<split>/<scene:06d>/ in this
    process; ``tick()`` after every frame, ``on_scene`` after every scene. Returns
    (scene_id, obj_ids) per scene."""
    out = []
    fr = FrameRenderer(*size)
    try:
        for build, args in tasks:
            plan = build(*args)
            write_scene(root / split / f"{plan.scene_id:06d}", rendered_frames(fr, plan, noise, tick),
                        keyframes=plan.keyframes, depth_scale=DEPTH_SCALE)
            out.append((plan.scene_id, plan.obj_ids))
            log.info("scene %d: objects %s, %d frames", plan.scene_id, plan.obj_ids, len(plan.jobs))
            if on_scene is not None:
                on_scene(plan.scene_id, plan.obj_ids)
    finally:
        fr.close()
    return out


_PROGRESS_QUEUE = None
"""In a worker process: the queue that receives one item per rendered frame."""


def _init_worker(queue) -> None:
    """Worker set-up: the progress queue, and Ctrl-C left to the parent (which stops the
    workers itself), so a terminal's SIGINT to the whole group does not half-run them."""
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _scene_worker(task: _PlanTask, root: Path, split: str, size: tuple[int, int],
                  noise: NoiseConfig | None) -> list[tuple[int, list[int]]]:
    """Process-pool entry point: one scene, a queue item per frame for the progress bar."""
    return _render_scenes([task], root, split, size, noise, lambda: _PROGRESS_QUEUE.put(1))


def _render_in_processes(tasks: Sequence[_PlanTask], workers: int, args: tuple,
                         report: Callable[[int], None], on_scene: SceneDone) -> None:
    """Scenes spread over ``workers`` spawned processes (own GL context each); output is
    identical to the serial path because every scene and frame has its own seed.
    ``on_scene`` runs here, in the parent, as each scene finishes. On any exception (a
    worker's error, KeyboardInterrupt) the workers are terminated at once, not waited for."""

    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()

    def drain() -> None:
        n = 0
        while True:
            try:
                n += q.get_nowait()
            except queue_mod.Empty:
                break
        report(n)  # also with 0: the caller's interrupt check runs every poll

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q,))
    try:
        pending = {pool.submit(_scene_worker, task, *args) for task in tasks}
        while pending:
            finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for f in finished:
                for sid, obj_ids in f.result():  # re-raises a worker's error now
                    on_scene(sid, obj_ids)
        drain()
    except BaseException:
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        q.close()


def _auto_workers(workers: int | None, n_scenes: int, total_frames: int) -> int:
    if workers is not None:
        return max(1, min(int(workers), n_scenes))
    if total_frames < 64:  # not worth the process start-up (~2 s)
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, n_scenes))


class _Interrupt:
    """SIGINT during a generation: KeyboardInterrupt at once as usual, and again at the next
    frame or poll (``check``) should a library have swallowed the first one."""

    def __init__(self):
        self.hit = False
        self._previous = None

    def __enter__(self) -> _Interrupt:
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        self.hit = True
        raise KeyboardInterrupt

    def check(self) -> None:
        if self.hit:
            raise KeyboardInterrupt

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


@dataclass(frozen=True)
class SceneSpec:
    """One scene a generator asks for: its id, the picklable recipe, the manifest fields
    beyond kind / config (a replica's source), and its frame count (progress)."""

    scene_id: int
    task: _PlanTask
    frames: int
    entry: dict = field(default_factory=dict)


def _add_models(models_dir: Path, obj_ids: Sequence[int]) -> None:
    """Write the BOP models of ``obj_ids`` not in ``models_dir`` yet (merged models_info)."""
    have = models_info_entries(models_dir)
    new = [o for o in obj_ids if o not in have or not (models_dir / f"obj_{o:06d}.ply").is_file()]
    if new:
        write_models_info(models_dir, [ycbv_object(o) for o in new], merge=True)


class _Generation:
    """One ``write_scenes`` call: frame progress, the scenes finished so far (recorded in the
    manifest with their models as they finish) and the interrupt checks."""

    def __init__(self, root: Path, split_dir: Path, kind: str, config: dict, todo: Sequence[SceneSpec],
                 progress: Progress | None):
        self.root, self.split_dir, self.kind, self.config = root, split_dir, kind, config
        self.entries = {s.scene_id: s.entry for s in todo}
        self.total = sum(s.frames for s in todo)
        self.frames = {s.scene_id: s.frames for s in todo}
        self.done = 0
        self.finished: set[int] = set()
        self.progress = progress
        self.interrupt = _Interrupt()

    def report(self, n: int) -> None:
        self.interrupt.check()
        self.done += n
        if self.progress is not None:
            self.progress(self.done, self.total)

    def on_scene(self, sid: int, obj_ids: list[int]) -> None:
        _add_models(self.root / "models", obj_ids)
        write_manifest(self.split_dir, self.kind, self.config, {sid: {**self.entries[sid], "objects": list(obj_ids)}})
        self.finished.add(sid)
        self.interrupt.check()

    def render(self, todo: Sequence[SceneSpec], workers: int, args: tuple) -> None:
        """Over processes when ``workers`` > 1 (in this process when they cannot start), then
        whatever is left here; staging folders of terminated workers removed at the end."""
        try:
            with self.interrupt:
                if workers > 1:
                    self._in_processes(todo, workers, args)
                rest = [s.task for s in todo if s.scene_id not in self.finished]
                if rest:
                    _render_scenes(rest, *args, lambda: self.report(1), self.on_scene)
        finally:
            remove_stale_staging(self.split_dir)

    def _in_processes(self, todo: Sequence[SceneSpec], workers: int, args: tuple) -> None:

        try:
            _render_in_processes([s.task for s in todo], workers, args, self.report, self.on_scene)
            self.report(self.total - self.done)  # frame ticks still in flight in the queue
        except BrokenProcessPool:
            log.warning("the scene worker processes died (a calling script without "
                        "`if __name__ == '__main__':`?); generating in this process instead")
            self.done = sum(self.frames[sid] for sid in self.finished)


def write_scenes(root: Path, split: str, kind: str, config: dict, specs: Sequence[SceneSpec],
                  size: tuple[int, int], noise: NoiseConfig | None, progress: Progress | None,
                  workers: int | None) -> list[int]:
    """Render and write the scenes of ``specs`` that are not complete with these settings
    (``scene_status``), each recorded in the manifest and its models added as it finishes;
    returns every spec's scene id (all complete on return)."""
    split_dir = root / split
    for p in remove_stale_staging(split_dir):
        log.info("removed %s, left by an interrupted generation", p)
    status = scene_status(split_dir, kind, config, {s.scene_id: s.entry for s in specs})
    todo = [s for s in specs if status[s.scene_id] != "done"]
    if len(todo) < len(specs):
        log.info("%s: %d of %d scenes already complete", split_dir, len(specs) - len(todo), len(specs))
    run = _Generation(root, split_dir, kind, config, todo, progress)
    run.report(0)
    if todo:
        write_manifest(split_dir, kind, config, {}, pending=run.entries)
        run.render(todo, _auto_workers(workers, len(todo), run.total), (root, split, size, noise))
    return [s.scene_id for s in specs]
