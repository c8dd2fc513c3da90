import numpy as np
from trackagent.track.plausibility import (
    MIN_PIXELS,
    check_frame_depth,
    depth_agreement,
    diagnose,
    frame_depth_median,
)


def _scene(obs_scale=1.0, hole=False):
    rendered = np.zeros((40, 40), np.float32)
    instance = np.full((40, 40), -1, np.int16)
    rendered[10:30, 10:30] = 0.7
    instance[10:30, 10:30] = 0
    observed = np.full((40, 40), 1.0, np.float32)
    observed[10:30, 10:30] = 0.7 * obs_scale
    observed[10:14, 10:30] = 0.4  # an occluder in front of a fifth of it
    if hole:
        observed[10:30, 10:30] = 0.0
    return rendered, instance, observed


def test_agreement_of_a_right_setup_is_near_one_and_passes():
    a = depth_agreement(*_scene()[:2], 0, _scene()[2])
    assert a.pixels == 400 and a.coverage == 1.0 and abs(a.ratio - 1.0) < 1e-6
    assert diagnose(1, a) is None


def test_unit_mistakes_and_missing_depth_are_named():
    r, i, o = _scene(obs_scale=10.0)
    assert "10x the rendered depth" in diagnose(3, depth_agreement(r, i, 0, o))
    r, i, o = _scene(hole=True)
    msg = diagnose(3, depth_agreement(r, i, 0, o))
    assert msg.startswith("object 3") and "only 0 %" in msg and "transposed" in msg


def test_small_or_absent_silhouettes_are_not_judged():
    r, i, o = _scene(obs_scale=10.0)
    i[:] = -1
    i[10:10 + 4, 10:10 + 4] = 0  # 16 pixels
    assert 16 < MIN_PIXELS and diagnose(1, depth_agreement(r, i, 0, o)) is None
    assert depth_agreement(r, i, 5, o).pixels == 0


def test_the_per_frame_units_check():
    d = np.full((48, 64), 0.8, np.float32)
    assert frame_depth_median(d) == np.float32(0.8) and check_frame_depth(d, 7) is None
    assert check_frame_depth(d * 1000, 7).startswith("frame 7: the median depth is 800 m")
    assert check_frame_depth(np.zeros_like(d), 7) is None  # no depth: nothing to judge
