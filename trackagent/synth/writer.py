"""Writing planned scenes to disk as BOP folders (serially or over processes), the models and
the generation manifest ``synth_config.json``."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from ..bop import write_models_info, write_scene
from ..objects import ycbv_object
from .config import DEPTH_SCALE, Progress
from .frames import _FrameRenderer, _rendered_frames, _ScenePlan
from .noise import NoiseConfig

__all__ = ["MANIFEST_NAME"]

log = logging.getLogger("trackagent")


MANIFEST_NAME = "synth_config.json"
"""Marker written to ROOT/<split>/ after generation: the resolved config of every scene."""



_PlanTask = tuple[Callable[..., _ScenePlan], tuple]
"""A picklable recipe for one scene: (top-level plan builder, its arguments)."""



def _render_scenes(tasks: Sequence[_PlanTask], root: Path, split: str, size: tuple[int, int],
                   noise: NoiseConfig | None, tick: Callable[[], None]) -> list[tuple[int, list[int]]]:
    """Build, render and write each task's scene as ROOT/<split>/<scene:06d>/ in this
    process; ``tick()`` after every frame. Returns (scene_id, obj_ids) per scene."""
    out = []
    fr = _FrameRenderer(*size)
    try:
        for build, args in tasks:
            plan = build(*args)
            write_scene(root / split / f"{plan.scene_id:06d}", _rendered_frames(fr, plan, noise, tick),
                        keyframes=plan.keyframes, depth_scale=DEPTH_SCALE)
            out.append((plan.scene_id, plan.obj_ids))
            log.info("scene %d: objects %s, %d frames", plan.scene_id, plan.obj_ids, len(plan.jobs))
    finally:
        fr.close()
    return out



_PROGRESS_QUEUE = None
"""In a worker process: the queue that receives one item per rendered frame."""



def _init_worker(queue) -> None:
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue



def _scene_worker(task: _PlanTask, root: Path, split: str, size: tuple[int, int],
                  noise: NoiseConfig | None) -> list[tuple[int, list[int]]]:
    """Process-pool entry point: one scene, a queue item per frame for the progress bar."""
    return _render_scenes([task], root, split, size, noise, lambda: _PROGRESS_QUEUE.put(1))



def _render_in_processes(tasks: Sequence[_PlanTask], workers: int, args: tuple,
                         report: Callable[[int], None]) -> list[tuple[int, list[int]]]:
    """Scenes spread over ``workers`` spawned processes (own GL context each); output is
    identical to the serial path because every scene and frame has its own seed."""
    import multiprocessing
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()

    def drain() -> None:
        n = 0
        while True:
            try:
                n += q.get_nowait()
            except queue_mod.Empty:
                break
        if n:
            report(n)

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q,))
    try:
        futures = [pool.submit(_scene_worker, task, *args) for task in tasks]
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for f in finished:
                f.result()  # re-raise a worker's error now
        drain()
        return [r for f in futures for r in f.result()]
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        q.close()



def _auto_workers(workers: int | None, n_scenes: int, total_frames: int) -> int:
    if workers is not None:
        return max(1, min(int(workers), n_scenes))
    if total_frames < 64:  # not worth the process start-up (~2 s)
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, n_scenes))



def _write_scenes(root: Path, split: str, tasks: Sequence[_PlanTask], size: tuple[int, int],
                  noise: NoiseConfig | None, total_frames: int, progress: Progress | None,
                  workers: int | None) -> list[int]:
    """Render and write every task's scene and the used models; returns the scene ids."""
    done = 0

    def report(n: int) -> None:
        nonlocal done
        done += n
        if progress is not None:
            progress(done, total_frames)

    report(0)
    n_workers = _auto_workers(workers, len(tasks), total_frames)
    args = (root, split, size, noise)
    results = None
    if n_workers > 1:
        from concurrent.futures.process import BrokenProcessPool

        try:
            results = _render_in_processes(tasks, n_workers, args, report)
            report(total_frames - done)  # frame ticks still in flight in the queue
        except BrokenProcessPool:
            log.warning("the scene worker processes died (a calling script without "
                        "`if __name__ == '__main__':`?); generating in this process instead")
            done = 0
    if results is None:
        results = _render_scenes(tasks, *args, lambda: report(1))
    used = sorted({oid for _, ids in results for oid in ids})
    write_models_info(root / "models", [ycbv_object(i) for i in used])
    return [sid for sid, _ in results]



def _write_manifest(split_dir: Path, kind: str, config: dict, scenes: dict[int, dict]) -> None:
    """Merge per-scene entries into ROOT/<split>/synth_config.json (written last: complete)."""
    path = split_dir / MANIFEST_NAME
    data: dict = {"generator": "trackagent.synth", "scenes": {}}
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            if isinstance(old.get("scenes"), dict):
                data["scenes"] = old["scenes"]
        except (OSError, ValueError, AttributeError):
            log.warning("replacing unreadable %s", path)
    data["kind"], data["config"] = kind, config
    for sid, entry in scenes.items():
        data["scenes"][f"{sid:06d}"] = {"kind": kind, "config": config, **entry}
    data["scenes"] = dict(sorted(data["scenes"].items()))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)
