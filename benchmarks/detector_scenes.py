"""Scenes for the loss detector's labelled rollouts (issue 16, "loss detection"): synthetic
training layouts (random YCB-V objects on a table, the generator's ``train`` split) re-shot
along windows of the real YCB-V *training* camera paths, every STRIDE-th frame, so the motion
between two tracked frames is that of a real hand-held camera at the keyframe spacing of the
test videos (their keyframes lie ~8 frames apart; ``../shared/data/ycbv/keyframes_test.txt``).
Written as a BOP dataset; track it with ``trackagent eval --frames all`` and fit with
``trackagent train-detector``. Scene ids start at 3001 (never the test ids 48–59, nor the
training scenes 1001… / validation scenes 2001… of ``trackagent train``).

    python benchmarks/detector_scenes.py --camera-paths ../shared/data/ycbv/train_camera_paths \\
        --scenes 16 --frames 30 --stride 8 --out runs/detector_scenes
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from trackagent.data.bop import write_scene
from trackagent.data.synth import SynthConfig
from trackagent.data.synth.camera import read_tum_path
from trackagent.data.synth.scenes import synth_scene_frames

FIRST_ID = 3001


def camera_window(path: Path, frames: int, stride: int, seed: int, scene_id: int) -> np.ndarray:
    """(frames, 4, 4) world_from_cam: every ``stride``-th pose of a window of a TUM path,
    starting at a frame fixed by (seed, scene id)."""
    full = read_tum_path(path)
    span = frames * stride
    start = int(np.random.default_rng([seed, scene_id]).integers(0, max(len(full) - span, 1)))
    return full[start:start + span:stride]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--camera-paths", type=Path, required=True, help="folder of TUM .txt camera paths")
    ap.add_argument("--scenes", type=int, default=16)
    ap.add_argument("--frames", type=int, default=30, help="tracked frames per scene")
    ap.add_argument("--stride", type=int, default=8, help="camera-path frames between two tracked frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/detector_scenes"))
    a = ap.parse_args()
    paths = sorted(a.camera_paths.glob("*.txt"))
    if not paths:
        raise SystemExit(f"--camera-paths {a.camera_paths}: no TUM .txt trajectories there")
    for k in range(a.scenes):
        sid = FIRST_ID + k
        dest = a.out / "test" / f"{sid:06d}"
        if (dest / "scene_gt_info.json").is_file():
            continue  # resumable: a finished scene is kept
        w_from_c = camera_window(paths[k % len(paths)], a.frames, a.stride, a.seed, sid)
        cfg = SynthConfig(split="train", scenes=(sid,), frames=len(w_from_c), seed=a.seed)
        _, frames = synth_scene_frames(cfg, sid, w_from_c)
        write_scene(dest, list(frames))
        print(f"scene {sid} ({k + 1}/{a.scenes}): {len(w_from_c)} frames along {paths[k % len(paths)].name}", flush=True)
    print(f"wrote {a.scenes} scenes to {a.out}")


if __name__ == "__main__":
    main()
