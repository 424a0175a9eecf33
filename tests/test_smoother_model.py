"""The smoother's small-angle series against libm, and its SO(3) Exp and Log against each other."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from posedot.smoother_model import SERIES_ANGLE2, SERIES_RATIO2, half_angle_terms, log_factor, quat_exp_right, quat_log_between

ULPS = 4e-16  # relative: the series are exact to rounding, so a few units in the last place of 1

# angles across the series' thresholds (0.25 rad for Exp, ~0.1 rad for Log), and at them
ANGLES = np.concatenate([np.geomspace(1e-12, 3.0, 400), [math.sqrt(SERIES_ANGLE2) * (1 + d) for d in (-1e-15, 0.0, 1e-15)],
                         [2 * math.atan(math.sqrt(SERIES_RATIO2)) * (1 + d) for d in (-1e-15, 0.0, 1e-15)]])


def test_the_half_angle_terms_equal_libms_on_both_sides_of_the_series_threshold():
    for a in ANGLES:
        c, k = half_angle_terms(a * a)
        assert abs(c - math.cos(a / 2)) <= ULPS, a
        assert abs(k - math.sin(a / 2) / a) <= ULPS * 0.5, a


def test_the_log_factor_equals_libms_on_both_sides_of_the_series_threshold():
    for a in ANGLES:
        w, s = math.cos(a / 2), math.sin(a / 2)
        assert abs(log_factor(s * s, w) / (2 * math.atan2(s, w) / s) - 1) <= ULPS, a


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1),
       st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.sampled_from([1e-9, 1e-4, 0.05, 0.3, 1.5]))  # |rv| < π: Log is the shortest turn
def test_log_undoes_exp(q, direction, size):
    q = np.array(q) / np.linalg.norm(q)
    rv = np.array(direction) * size
    turned, back = np.empty(4), np.empty(3)
    quat_exp_right(q, rv, turned)
    quat_log_between(q, turned, back)
    np.testing.assert_allclose(back, rv, rtol=0, atol=1e-14)
    quat_log_between(q, -turned, back)  # whichever sign the pose has
    np.testing.assert_allclose(back, rv, rtol=0, atol=1e-14)
