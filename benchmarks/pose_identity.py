"""Poses of a fixed scene tracked by the code of a checkout, to show that a refactor changes
no result: run it with two checkouts and compare the files (``--compare A.npz B.npz``).

    python benchmarks/pose_identity.py CHECKOUT DATASET_ROOT OUT.npz
    python benchmarks/pose_identity.py --compare OLD.npz NEW.npz

Scene 48 of ``DATASET_ROOT`` (e.g. ``data/ycbv-synth``), its first 12 keyframes, every
object, trackers icp and trackagent, reinit every:5 and auto. Works with the layered package
(``trackagent.run``) and the flat layout before it (``trackagent.evaluate``, commit ea7eed5).
"""
import sys

import numpy as np

if sys.argv[1] == "--compare":
    a, b = np.load(sys.argv[2]), np.load(sys.argv[3])
    same = True
    for k in a.files:
        ok = np.array_equal(a[k], b[k], equal_nan=True)
        same &= ok
        print(f"{k}: {'bit-identical' if ok else 'DIFFERENT'}")
    sys.exit(0 if same else 1)
root, data, out = sys.argv[1:4]
sys.path.insert(0, root)
import torch  # noqa: E402

torch.set_num_threads(1)
try:
    from trackagent.data.bop import BopDataset
    from trackagent.run.sequence import RunConfig, track_sequence
except ImportError:  # the flat layout before the layers
    from trackagent.bop import BopDataset
    from trackagent.evaluate import RunConfig, track_sequence
import trackagent  # noqa: E402

print(trackagent.__file__)
ds = BopDataset(data)
res = {}
for trk in ("icp", "trackagent"):
    for reinit in ("every:5", "auto"):
        run = track_sequence(ds, 48, RunConfig(tracker=trk, reinit=reinit, max_frames=12))
        res[f"{trk}_{reinit}"] = np.array([[o.cam_from_model for o in r.objects] for r in run.records])
        res[f"{trk}_{reinit}_reinit"] = np.array([[o.reinit for o in r.objects] for r in run.records])
np.savez(out, **res)
print("ok", {k: v.shape for k, v in res.items()})
