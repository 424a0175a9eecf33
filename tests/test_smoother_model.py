"""The smoother's SO(3) Exp and Log against each other."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from posedot.smoother_model import quat_exp_right, quat_log_between


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1),
       st.lists(st.floats(-1, 1), min_size=3, max_size=3),
       st.sampled_from([1e-9, 1e-4, 0.05, 0.3, 1.5]))  # |rv| < π: Log is the shortest turn
def test_log_undoes_exp(q, direction, size):
    q = np.array(q) / np.linalg.norm(q)
    rv = np.array(direction) * size
    turned, back = np.empty(4), np.empty(3)
    quat_exp_right(q, rv, turned)
    quat_log_between(q, turned, back)
    np.testing.assert_allclose(back, rv, rtol=0, atol=1e-14)
    quat_log_between(q, -turned, back)  # whichever sign the pose has
    np.testing.assert_allclose(back, rv, rtol=0, atol=1e-14)
