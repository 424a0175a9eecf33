"""posedot bench slow: accuracy on slow motion with a real mocap's noise, where the truth is known.

BROAD's trials are fast; its held-out trials include slow ones. This builds
slow trials from a BROAD-format file: a known smooth motion (synthetic.truth
at a speed factor), sampled at 120 Hz and linearly interpolated to the file's
rate as BROAD's mocap was, composed with the noise of the file's longest rest
phase (the real poses minus their mean, in the world frame). Every method is
then scored against the exact ω and a_world.
"""

from __future__ import annotations

import numpy as np

from . import quaternion as quat
from .batch import estimate
from .smoother_settings import DEFAULT_SMOOTHING
from .synthetic import truth

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0)
WINDOWS = (0.02, 0.03, 0.05, 0.1, 0.2, 0.3)
KNOTS_HZ = 120.0  # BROAD's cameras
EDGE = 0.3  # s left out at each end
SETTLED = 1.0  # s from the start after which the adaptive smoother has climbed to its level (also scored from there)
MIN_REST = 5.0  # s: a rest phase shorter than this leaves too few poses for the 0.3 s windows and the edges


def rest_noise(path):
    """(times from 0, position noise, world-frame orientation noise) of the file's longest rest run."""
    from .recordings import read_pose_csv

    tab = read_pose_csv(path, extra_columns=("moving",))
    ok = tab.present & (np.asarray(tab.extra["moving"]) == 0)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    starts, ends = edges[::2], edges[1::2]
    if len(starts) == 0:
        raise ValueError(f"{path}: no rest phase (moving == 0 with a pose) to take the noise from")
    i = int(np.argmax(ends - starts))
    sl = slice(starts[i], ends[i])
    t = np.asarray(tab.t, float)[sl]
    if t[-1] - t[0] < MIN_REST:
        raise ValueError(f"{path}: its longest rest phase (moving == 0 with a pose) is {t[-1] - t[0]:.2f} s, "
                         f"under the {MIN_REST:g} s the slow trials need")
    p, q = tab.p[sl], quat.make_continuous(tab.q[sl])
    mean_q = q.mean(axis=0) / np.linalg.norm(q.mean(axis=0))
    return t - t[0], p - p.mean(axis=0), quat.multiply(q, np.broadcast_to(quat.conjugate(mean_q), q.shape))


def slow_trial(t, p_noise, q_noise, speed):
    """Poses of the known motion at this speed, as 120 Hz mocap interpolated to t, with the rest noise."""
    knots = np.arange(int(t[-1] * KNOTS_HZ) + 2) / KNOTS_HZ
    at = truth(knots, speed)
    qk = quat.make_continuous(at["q"])
    lerp = lambda v: np.stack([np.interp(t, knots, v[:, i]) for i in range(v.shape[1])], axis=1)  # noqa: E731
    q = lerp(qk)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return lerp(at["p"]) + p_noise, quat.multiply(q_noise, q), truth(t, speed)


def _rms(est, ref, key, t, start=EDGE):
    use = est.valid & (t > t[0] + start) & (t < t[-1] - EDGE)
    return float(np.sqrt(np.mean((getattr(est, key)[use] - ref[key][use]) ** 2)))


def _errors(runs, ref, t, start) -> dict:
    """Each run's (ω, a_world) RMS error over the rows from start s on."""
    return {k: (_rms(e, ref, "omega", t, start), _rms(e, ref, "a_world", t, start)) for k, e in runs.items()}


def _best_windows(err) -> tuple[str, str]:
    """The windows with the least ω and the least a_world error."""
    windows = [k for k in err if k.startswith("window")]
    return min(windows, key=lambda k: err[k][0]), min(windows, key=lambda k: err[k][1])


def run(path) -> list[dict]:
    t, p_noise, q_noise = rest_noise(path)
    rows = []
    for speed in SPEEDS:
        p, q, ref = slow_trial(t, p_noise, q_noise, speed)
        runs = {f"window {w:g}": estimate(t, p, q, window=w) for w in WINDOWS}
        runs["fixed"] = estimate(t, p, q, method="smoother", smoothing=DEFAULT_SMOOTHING)  # the smoother at 0.012, 0.007 s
        runs["adaptive"] = estimate(t, p, q, method="smoother")
        rows.append({"speed": speed, "omega_rms": float(np.sqrt(np.mean(ref["omega"] ** 2))),
                     "errors": _errors(runs, ref, t, EDGE), "settled": _errors(runs, ref, t, SETTLED)})
    return rows


def main(args) -> int:
    from .offline import CommandError

    if not args.input:
        raise CommandError("bench slow needs --input FILE: a BROAD-format CSV with a moving column (e.g. ../shared/data/broad/07_*.csv)")
    for path in args.input:
        try:
            rows = run(path)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        print(f"{path}: slow trials from its rest-phase noise; RMS error against the exact motion, ω rad/s and a_world m/s²")
        for r in rows:
            err = r["errors"]
            best_w, best_a = _best_windows(err)
            line = f"  speed {r['speed']:>4g} (|ω| RMS {r['omega_rms']:.2f}): best window ω {err[best_w][0]:.4f} ({best_w[7:]} s), " \
                   f"a {err[best_a][1]:.3f} ({best_a[7:]} s)"
            for k in ("fixed", "adaptive"):  # the smoother at fixed time scales, and adaptive (its default)
                w, a = err[k]
                line += f"; {k} ω {w:.4f} ({w / err[best_w][0]:.2f}x), a {a:.3f} ({a / err[best_a][1]:.2f}x)"
            settled = r["settled"]
            settled_w, settled_a = _best_windows(settled)
            sw, sa = settled[settled_w][0], settled[settled_a][1]
            w, a = settled["adaptive"]
            print(line + f"; from {SETTLED:g} s on (its climb left out, as from every method): adaptive ω {w:.4f} "
                         f"({w / sw:.2f}x the best window's {sw:.4f}), a {a:.3f} ({a / sa:.2f}x)")
    return 0
