"""How far the propagated masks move when the meshes are decimated (``TrackerConfig.render_faces``):
each YCB-V object rendered alone at random poses 0.9 m in front of a YCB-V camera (640x480),
full mesh against quadric-decimated copies; the differing silhouette pixels over the full
mesh's silhouette, and the draw time of each copy.

    python benchmarks/mask_faces.py --faces 4000,2000,1000 --poses 6 --json runs/mask_faces.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy.spatial.transform import Rotation

from trackagent.data.objects import decimated_mesh, ycbv_object
from trackagent.render import Renderer

K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])  # YCB-V's camera (BOP camera_uw.json)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", default="4000,2000,1000")
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    faces = [int(f) for f in args.faces.split(",")]
    r = Renderer(640, 480)
    share: dict[int, list[float]] = {f: [] for f in faces}
    ms: dict[int, list[float]] = {f: [] for f in faces}
    for oid in range(1, 22):
        model = ycbv_object(oid)
        r.add_mesh(("full", oid), model.vertices, model.faces)
        for f in faces:
            r.add_mesh((f, oid), *decimated_mesh(model, f))
        for seed in range(args.poses):
            T = np.eye(4)
            T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
            T[:3, 3] = [0.02, -0.01, 0.9]
            full = r.render(K, [(("full", oid), T)]).instance >= 0
            for f in faces:
                t0 = time.perf_counter()
                mask = r.render(K, [((f, oid), T)]).instance >= 0
                ms[f].append((time.perf_counter() - t0) * 1000)
                share[f].append(float((mask ^ full).sum() / max(full.sum(), 1)))
    out = {str(f): {"median_pct": 100 * float(np.median(share[f])), "mean_pct": 100 * float(np.mean(share[f])),
                    "max_pct": 100 * float(np.max(share[f])), "render_ms_median": float(np.median(ms[f]))}
           for f in faces}
    for f, v in out.items():
        print(f"{f} faces: differing silhouette pixels median {v['median_pct']:.2f} %, mean {v['mean_pct']:.2f} %, "
              f"max {v['max_pct']:.2f} %; one object's render {v['render_ms_median']:.2f} ms")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"objects": 21, "poses": args.poses, "faces": out}, fh, indent=1)


if __name__ == "__main__":
    main()
