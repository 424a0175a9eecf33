"""Real OptiTrack + IMU data (BROAD excerpts, tests/data): omega against the gyroscope."""

from pathlib import Path

import numpy as np
import pytest

import posedot
from posedot import paper
from posedot.compare import compare_gyro, interior
from posedot.recordings import read_pose_csv

DATA = Path(__file__).parent / "data"


def _load(name):
    tab = read_pose_csv(DATA / name, extra_columns=("gx", "gy", "gz"))
    gyro = np.stack([tab.extra[c] for c in ("gx", "gy", "gz")], axis=1)
    q = np.where(tab.present[:, None], tab.q, [1.0, 0, 0, 0])
    return tab.t, np.nan_to_num(tab.p), q, tab.present, gyro


def _literal_omega(t, p, q, targets, window):
    """The paper's Algorithms 2-3 on each target: window by the literal interval test, signs continuous."""
    qc = [tuple(q[0])]
    for k in range(1, len(q)):
        prev = qc[-1]
        cur = tuple(q[k])
        qc.append(cur if sum(a * b for a, b in zip(prev, cur)) >= 0 else tuple(-c for c in cur))
    out = np.empty((len(targets), 3))
    for r, i in enumerate(targets):
        cand = range(max(0, i - 100), min(len(t), i + 101))
        win = [(tuple(p[j]), qc[j], float(t[j])) for j in cand if paper.within(t[j], t[i] - window / 2, t[i] + window / 2)]
        out[r] = paper.motion_regression_6d(win, float(t[i]), qc[i])[1]
    return out


@pytest.mark.parametrize(
    "name, window, bound",
    [
        ("broad_07_excerpt.csv", 0.02, 0.40),
        ("broad_07_excerpt.csv", 0.05, 0.43),
        ("broad_15_excerpt.csv", 0.02, 0.17),
        ("broad_15_excerpt.csv", 0.05, 0.21),
    ],
)
def test_omega_on_real_data_is_the_papers_sample_by_sample(name, window, bound):
    t, p, q, present, gyro = _load(name)
    est = posedot.estimate(t, p, q, window=window, valid=present)
    use = interior(est)
    # the paper's algorithm on every 5th interior sample, and posedot on the same samples
    targets = np.flatnonzero(use)[::5]
    mask = np.zeros(len(t), dtype=bool)
    mask[targets] = True
    ours = compare_gyro(est, gyro, mask)
    lit = est.take(slice(None))
    lit.omega = np.full_like(est.omega, np.nan)
    lit.omega[targets] = _literal_omega(t, p, q, targets, window)
    theirs = compare_gyro(lit, gyro, mask)
    assert ours.samples == theirs.samples == len(targets)
    # sample by sample: posedot is the paper's algorithm on real data too
    scale = np.abs(lit.omega[targets]).max()
    np.testing.assert_allclose(est.omega[targets], lit.omega[targets], rtol=0, atol=1e-9 * scale)
    assert ours.rms == pytest.approx(theirs.rms, rel=1e-9)
    assert ours.rms < bound  # what these excerpts give today (rad/s), against regressions
    # and the full excerpt, every interior sample
    assert compare_gyro(est, gyro).rms < bound


def test_dropout_rows_are_invalid_and_split():
    t, p, q, present, gyro = _load("broad_15_excerpt.csv")
    assert (~present).sum() == 17
    est = posedot.estimate(t, p, q, window=0.05, valid=present)
    assert not est.valid[~present].any()
    gap = np.flatnonzero(~present)
    # no window reaches across the dropout
    before = gap[0] - 1
    assert t[before] - t[before - est.n[before] + 1] <= 0.025 + 1e-12
