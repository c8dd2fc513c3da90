"""The "your own object" example that needs nothing external: a YCB-V mesh stands in for a
user's mesh, the project's synthetic generator renders it (with clutter and the depth-sensor
model) along a camera path into a depth-PNG folder and a ROS 2 bag, and the tracker follows
it from each source starting from ``--init-pose``; the generator's poses give the ADD.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from trackagent.api import Tracker
from trackagent.data.objects import ycbv_object
from trackagent.data.sources import open_source
from trackagent.data.sources.folder import write_depth_folder
from trackagent.data.sources.rosbag import write_depth_bag
from trackagent.data.synth import SynthConfig, synth_scene_frames
from trackagent.track.policies import DEFAULT_LIVE
from trackagent.run.config import DEFAULT_TRACKER
from trackagent.runtime import DEFAULT_THREADS
from trackagent.score.metrics import add_error, adi_error, auc, evaluation_points

__all__ = ["OwnObjectExample", "make_own_object_example", "score_poses", "run_own_object_demo"]

EXAMPLE_SCENE = 52
"""Synthetic twin of YCB-V test video 52 (mustard bottle, tuna can, pitcher)."""
EXAMPLE_OBJECT = 5
"""006_mustard_bottle: the object the user "brings" (an asymmetric one, so ADD is meaningful)."""


@dataclass(frozen=True)
class OwnObjectExample:
    """Where the example's files are."""

    root: Path
    mesh: Path
    """The stand-in user mesh, PLY in millimetres (``--model``)."""
    init_pose: Path
    """JSON 4x4 camera-from-model of the first frame, metres (``--init-pose``)."""
    folder: Path
    """Depth-PNG folder (``depth/*.png``, 16-bit mm, and ``intrinsics.json``)."""
    bag: Path
    """ROS 2 bag folder (MCAP storage): ``sensor_msgs/Image`` 16UC1 + ``CameraInfo``."""
    gt_poses: Path
    """(n, 4, 4) ``.npy``: the generator's camera-from-model of every frame, metres."""

    @property
    def intrinsics(self) -> Path:
        return self.folder / "intrinsics.json"


def make_own_object_example(root: str | Path, frames: int = 90, size: tuple[int, int] = (640, 480),
                            scene_id: int = EXAMPLE_SCENE, obj_id: int = EXAMPLE_OBJECT, seed: int = 0,
                            progress: Callable[[int, int], None] | None = None) -> OwnObjectExample:
    """Render the example into ``root`` (``progress(done, total)`` per rendered frame)."""
    import trimesh  # local: trimesh (~0.3 s to import) only for mesh I/O


    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    cfg = SynthConfig(split="test", scenes=(scene_id,), frames=frames, width=size[0], height=size[1], seed=seed)
    _, it = synth_scene_frames(cfg, scene_id)
    depths, poses, K = [], [], None
    for k, sf in enumerate(it):
        depths.append(sf.depth)
        poses.append(next(a.cam_from_model for a in sf.gt if a.obj_id == obj_id))
        K = sf.camera.K
        if progress:
            progress(k + 1, frames)
    model = ycbv_object(obj_id)
    ex = OwnObjectExample(root, root / "mesh.ply", root / "init_pose.json", root / "depth_folder",
                          root / "bag", root / "gt_poses.npy")
    trimesh.Trimesh(model.vertices * 1000.0, model.faces, process=False).export(ex.mesh)
    ex.init_pose.write_text(json.dumps(np.round(poses[0], 9).tolist()) + "\n")
    np.save(ex.gt_poses, np.stack(poses))
    write_depth_folder(ex.folder, depths, K)
    if ex.bag.exists():

        shutil.rmtree(ex.bag)
    write_depth_bag(ex.bag, depths, K, fmt="mcap")
    return ex


EXAMPLE_FILES = ("mesh.ply", "init_pose.json", "depth_folder", "bag", "gt_poses.npy", "results.json")
"""What the own-object example writes into its folder (``demo own-object --overwrite`` removes these, only)."""


def existing_example_files(root: str | Path) -> list[Path]:
    """The ``EXAMPLE_FILES`` present in ``root``."""
    return [Path(root) / n for n in EXAMPLE_FILES if (Path(root) / n).exists()]


def remove_example(root: str | Path) -> None:
    """Remove an earlier example's ``EXAMPLE_FILES`` from ``root`` (nothing else)."""
    for p in existing_example_files(root):
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def score_poses(points: np.ndarray, estimates: Sequence[np.ndarray], gt: np.ndarray) -> dict:
    """ADD / ADI of estimated poses against ground truth on ``points`` (the evaluation points,
    ``metrics.evaluation_points``): AUC on (0, 0.1 m] (%, exact area), median / max mm."""
    add = np.array([add_error(points, T, G) if np.isfinite(T).all() else np.inf for T, G in zip(estimates, gt)])
    adi = np.array([adi_error(points, T, G) if np.isfinite(T).all() else np.inf for T, G in zip(estimates, gt)])
    return {"frames": len(add), "add_auc": auc(add), "adi_auc": auc(adi),
            "add_median_mm": float(np.median(add) * 1000), "add_max_mm": float(np.max(add) * 1000)}


def run_own_object_demo(example: OwnObjectExample, tracker: str = DEFAULT_TRACKER, checkpoint: str | Path | None = None,
                        reinit: str = DEFAULT_LIVE, progress: Callable[[str, int, int], None] | None = None,
                        threads: int | None = DEFAULT_THREADS) -> dict:
    """Track the example's object from its folder and from its bag (the ``Tracker`` API, as
    ``trackagent track --source`` does) and score each against the generator's poses
    (``threads``: torch CPU threads, as ``Tracker.from_checkpoint``)."""

    gt = np.load(example.gt_poses)
    out = {}
    for name, spec, kw in (("folder", example.folder, {"intrinsics": example.intrinsics}),
                           ("bag", example.bag, {})):
        source = open_source(spec, **kw)
        trk = Tracker.from_checkpoint([example.mesh], checkpoint, tracker=tracker,
                                      init_pose=example.init_pose, reinit=reinit, threads=threads)
        estimates, lost = [], 0
        with trk:
            for k, frame in enumerate(source):
                p = trk.step(frame)[1]
                estimates.append(p.cam_from_model)
                lost += p.event == "lost"
                if progress:
                    progress(name, k + 1, len(gt))
        out[name] = {**score_poses(evaluation_points(trk.models[1]), estimates, gt), "lost_events": lost,
                     "source": source.description}
    return out
