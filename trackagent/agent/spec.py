"""The agent's forward pass, as numbers both implementations read: the torch ``AgentNet``
(``agent.network``, ``agent.geo``: training, the reference) and the compiled kernel
(``agent.kernel``: tracking). A constant of the forward pass is defined here once; neither
implementation restates it (``tests/test_agent_kernel.py`` checks the two agree on every shipped
checkpoint). The weights go from the torch network to the kernel by ``AgentNet.kernel_layers``,
the one declared order of its linear layers.

To change the network, see docs/architecture.md ("Changing the network").
"""

from __future__ import annotations

from trackagent.agent.actions import N_CLASSES

__all__ = ["GEO_FEATURES", "GN_FEATURES", "PLANE_SCALE", "DAMPING", "ROBUST_FACTOR", "ROBUST_FLOOR",
           "STEP_LINEAR", "STEP_ASINH", "N_LOGITS", "state_width"]

GEO_FEATURES = 19
"""Per-point encoder inputs of ``geo.plane_terms``: p (3), n (3), d (3), r (1), p x n (3),
r (p x n) (3), r n (3)."""
PLANE_SCALE = 10.0
"""``plane_terms``: d, r and their products are scaled by this in the features (not in J, r)."""
DAMPING = 1e-3
"""``geo.gauss_newton_step``: added to the diagonal of the mean-weight-normalised 6x6 system."""
ROBUST_FACTOR = 3.0
ROBUST_FLOOR = 0.01
"""``geo.robust_weights``: inliers lie within ROBUST_FACTOR x the median distance + ROBUST_FLOOR
(normalised units)."""
STEP_LINEAR = 20.0
STEP_ASINH = 0.002
"""``geo.gn_features``: a Gauss-Newton step x as STEP_LINEAR x and asinh(x / STEP_ASINH), for
action classes that are log-spaced (``actions.STEPS``)."""
GN_FEATURES = 12
"""Global features of one Gauss-Newton step (``gn_features``): 6 linear, 6 asinh."""
N_LOGITS = 3 * N_CLASSES
"""Rotation (or translation) logits of the policy head: 3 axes x ``actions.N_CLASSES``."""


def state_width(width: int) -> int:
    """Width of one encoder's part of the policy state: mean- and max-pooled features (``width``
    each) and its Gauss-Newton step's ``GN_FEATURES``."""
    return 2 * width + GN_FEATURES
