"""The ``trackagent`` CLI with the updaters' inputs perturbed at float32 rounding level: every
coordinate of P_t and P_{t-1} in the normalised model frame multiplied by 1 +- 2^-23 (one float32
ulp, a random sign per coordinate, fixed seed). A control for how far float rounding alone
moves tracking results (docs/results.md, "The compiled kernel"): compare its records with an
unperturbed run of the same command. ICP (``icp``, ``icp-open3d``) gets its segment scaled by
1 + 1e-12 (picometres) instead (docs/results.md, "A compiled ICP").

    python benchmarks/perturb_eval.py eval --dataset data/ycbv-replica --scenes 48-53 --trackers icp-open3d \
        --reinit every:30 --frames keyframes --threads 1 --out runs/ctl_perturbed_icp
"""

from dataclasses import replace

import sys

import numpy as np

import trackagent.agent.align as align

_unperturbed = align.to_normalised
_rng = np.random.default_rng(123)


def _perturbed(norm, cam_from_model, pts_in_cam):
    out = _unperturbed(norm, cam_from_model, pts_in_cam)
    return out * (1 + np.float32(2 ** -23) * _rng.choice([-1.0, 1.0], size=out.shape))


align.to_normalised = _perturbed  # clouds() looks the name up at call time

import trackagent.track.icp as icp  # noqa: E402

_icp_update_one = icp.IcpUpdater._update_one


def _icp_perturbed(self, req):
    return _icp_update_one(self, replace(req, segment=np.asarray(req.segment, np.float64) * (1 + 1e-12)))


icp.IcpUpdater._update_one = _icp_perturbed

if __name__ == "__main__":
    from trackagent.cli.main import run

    sys.argv[0] = "trackagent"
    run()
