"""smoothing="adaptive": the time scales follow the motion (smoother_adapt), on exact truths and white-box."""

import numpy as np
import pytest
from test_smoother import BODY, FIXED, _awkward

import posedot
from posedot.smoother import MultiSmoother
from posedot.smoother_adapt import CONFIRM, DECIDE, SCALES, choose
from posedot.smoother_kernel import I_LEVEL, I_RECHECK, I_WANTED, N_SLOT_I
from posedot.smoother_settings import LAG_PER_SCALE, Smoothing
from posedot.synthetic import jittered_times, truth

from helpers import noisy


def test_adaptive_time_scales_follow_slow_motion_and_keep_fast_motion_s():
    """Slow motion with mocap-like noise: the adaptive scales grow, and ω and a come out far better than at the
    fixed defaults (which were tuned for BROAD's fast trials); fast motion keeps them near the defaults."""
    t = jittered_times(3000, 285.7, jitter=0.05, seed=11)
    for speed, better in ((0.3, 0.35), (6.0, 1.05)):
        tr = truth(t, speed=speed)
        p, q = noisy(tr, 2e-4, 0.05, seed=12)
        rows = slice(400, -100)
        err = {}
        for smoothing in (FIXED, "adaptive"):
            est = posedot.estimate(t, p, q, method="smoother", smoothing=smoothing)
            err[smoothing] = [float(np.sqrt(np.mean((getattr(est, k)[rows] - tr[k][rows]) ** 2))) for k in ("omega", "a")]
        assert all(a < better * f for a, f in zip(err["adaptive"], err[FIXED])), (speed, err)


def test_each_level_s_lag_is_two_of_its_time_scales_within_lag_and_max_lag():
    cfg = Smoothing.of(0.06, "adaptive", max_lag=0.3)
    lags = np.array(cfg.lags())
    assert lags[0] == 0.06 and lags[-1] == 0.3 and (np.diff(lags) >= 0).all()
    free = (lags > 0.06) & (lags < 0.3)
    assert free.any()
    np.testing.assert_allclose(lags[free], LAG_PER_SCALE * 0.007 * np.array(SCALES)[free], rtol=1e-12)
    assert Smoothing.of(0.06, FIXED).lags() == (0.06,) * len(SCALES)
    assert Smoothing.of(0.06, "adaptive", mode="causal").lags() == (0.0,) * len(SCALES)  # causal stays the filter


@pytest.mark.parametrize("max_lag", [None, 0.1, 0.06])  # here the level it settles at wants a lag of ~0.11 s
def test_in_slow_motion_the_lag_grows_with_the_time_scales_and_never_past_max_lag(max_lag):
    """Longer time scales average over more of the future, so the adaptive lag grows with them (slow motion: the
    delay reaches the longest levels' lags); every estimate still comes out once a pose past its lag arrives."""
    h = 1 / 285.7
    t = jittered_times(2500, 285.7, jitter=0.05, seed=11)
    tr = truth(t, speed=0.3)
    p, q = noisy(tr, 2e-4, 0.05, seed=12)
    s = posedot.StreamingEstimator(method="smoother", max_lag=max_lag)
    delays = np.concatenate([t[i] - s.push(float(t[i]), p[i], q[i]).estimates.t for i in range(len(t))])
    bound = 0.5 if max_lag is None else max_lag
    assert len(delays) > 2000 and delays.max() <= bound + 1.1 * 1.05 * h  # at most one (jittered) step past it
    assert np.median(delays[1500:]) > min(0.105, bound - 1.1 * h)  # it grew, to its bound where that is less


def test_adaptive_causal_with_a_tiny_ring_equals_the_batch():
    """Causal mode keeps no pending poses, so its ring never grows; the scouts still see HORIZON samples back."""
    keys, p, q, valid = _awkward(False)
    ref = posedot.estimate(keys, p, q, method="smoother", mode="causal", smoothing="adaptive", valid=valid)
    engine = MultiSmoother(1, mode="causal", smoothing="adaptive", capacity=1)
    _, est, codes = engine.push(np.zeros(len(keys), np.int64), keys, p, q, valid)
    assert not codes.any() and engine._ring.shape[1] >= 5
    for k in BODY:  # the batch normalises q first: rounding apart
        want = getattr(ref, k)[valid]
        np.testing.assert_allclose(getattr(est, k), want, rtol=0, atol=1e-9 * np.nanmax(np.abs(want)), equal_nan=True, err_msg=k)


def test_a_switch_of_time_scale_leaves_every_pending_estimate_as_it_was():
    """rescale (white-box): the live ring in the new scale gives the same physical estimates, to rounding."""
    from posedot.regression import N_OUT
    from posedot.smoother_adapt import rescale
    from posedot.smoother_back import estimate_row
    from posedot.smoother_kernel import I_END, I_FROZEN, I_NEXT, I_STEADY, S_T

    t = jittered_times(800, 285.7, jitter=0.1, seed=13)
    tr = truth(t, speed=1.5)
    p, q = noisy(tr, 2e-4, 0.1, seed=14)
    engine = MultiSmoother(1, lag=0.1, smoothing=FIXED)
    engine.push(np.zeros(len(t), np.int64), t, p, q)
    st_ = (engine._ring, engine._slot_f, engine._slot_i, engine._ctab)

    def pending_rows():
        out = []
        for k in range(int(st_[2][0, I_NEXT]), int(st_[2][0, I_END])):
            row = np.zeros(N_OUT)
            estimate_row(0, k, int(st_[2][0, I_END]) - 1, *st_, st_[1][0, S_T], st_[1][0, S_T + 1], 5, engine._work, row)
            out.append(row)
        return np.array(out)

    engine._slot_i[0, I_FROZEN] = engine._slot_i[0, I_STEADY] = 0  # both by the full pass (the frozen one tables σ)
    before = pending_rows()
    rescale(0, 2.0 ** 1.5, engine._ring, engine._slot_f, engine._slot_i, engine._work)
    engine._slot_f[0, S_T:S_T + 2] *= 2.0 ** 1.5
    after = pending_rows()
    assert len(before) > 20
    np.testing.assert_allclose(after, before, rtol=1e-9, atol=1e-12 * np.abs(before).max())


def test_a_drop_of_more_than_one_level_needs_a_second_look_that_still_wants_it():
    """choose (white-box): rises and one-level drops at once; a larger drop first goes one level down and looks
    again `confirm` samples on, where it goes all the way only if it is still wanted."""
    slot_i = np.zeros((1, N_SLOT_I), np.int64)
    slot_i[0, I_RECHECK] = -1

    def decide(best, level, n):
        return int(choose(best, level, 0, n, 36, slot_i)), int(slot_i[0, I_RECHECK])

    slot_i[0, I_WANTED] = 8
    assert decide(9, 8, 100) == (9, -1)  # up: at once
    assert decide(8, 9, 200) == (8, -1)  # one down: at once
    assert decide(3, 8, 300) == (7, 336)  # five down, not wanted before: one, and a look 36 samples on
    assert decide(3, 7, 336) == (3, 336)  # still wanted: all the way
    slot_i[0, I_WANTED] = 9
    assert decide(4, 9, 400) == (8, 436)
    assert decide(8, 8, 436) == (8, 436)  # a burst: gone by the second look, the level stays
    assert decide(2, 8, 500) == (7, 536)  # the look before wanted 8: this drop is new
    slot_i[0, I_WANTED] = 1
    assert decide(2, 8, 600) == (2, 536)  # wanted (or more) the decision before: at once


@pytest.mark.parametrize("speed", [2.0, 4.0])
def test_at_a_motion_onset_the_level_falls_within_a_decision_and_a_second_look(speed):
    """Near rest the scales are long; once the body moves fast, the level falls to the motion's within DECIDE and
    CONFIRM (the second look's cost), plus the prediction horizon's few samples."""
    t = jittered_times(3000, 285.7, jitter=0.05, seed=11)
    onset = t[1500]
    tr = truth(np.where(t < onset, 0.01 * t, 0.01 * onset + speed * (t - onset)))  # 1 % of the motion's speed, then all
    p, q = noisy(tr, 2e-4, 0.05, seed=12)
    engine, levels = MultiSmoother(1), []
    for i in range(len(t)):
        engine.push(np.zeros(1, np.int64), t[i:i + 1], p[i:i + 1], q[i:i + 1])
        levels.append(int(engine._slot_i[0, I_LEVEL]))
    levels = np.array(levels)
    assert levels[1400:1500].min() >= 6 and levels[-1] <= 5  # long scales before, short after
    fallen = t[(t >= onset) & (levels <= levels[-1])][0] - onset
    assert fallen <= DECIDE + CONFIRM + 0.02, fallen
