"""A literal, slow transcription of Sittel, Müller & Burgard (2013), Algorithms 1-3.

The tests' oracle and the benchmarks' baseline: written line by line from the
paper, in plain Python, sharing no code with the rest of
posedot. Quaternions [q0, q1, q2, q3] = [w, x, y, z], Hamilton product.

The paper's windows are intervals of real numbers. Stored float timestamps
are rounded to an ulp of |t|, so `within` takes a sample that far from an
edge as on it: the one rule of posedot.timebase, written out again here.
"""

from __future__ import annotations


def within(t, lo, hi):
    """lo <= t <= hi in real numbers, given float stamps each rounded to half an ulp (2 eps |t| of slack)."""
    slack = 2 * 2.0**-52 * max(abs(t), abs(lo), abs(hi))
    return lo - slack <= t <= hi + slack


def motion_regression_1d(xs, ts, t):
    """Algorithm 1."""
    s_x = s_tx = s_t2x = s_t = s_t2 = s_t3 = s_t4 = 0.0
    n = len(xs)
    for i in range(n):
        ti = ts[i] - t
        xi = xs[i]
        s_x += xi
        s_tx += xi * ti
        s_t2x += xi * ti**2
        s_t += ti
        s_t2 += ti**2
        s_t3 += ti**3
        s_t4 += ti**4
    A = n * (s_t3 * s_t3 - s_t2 * s_t4) + s_t * (s_t * s_t4 - s_t2 * s_t3) + s_t2 * (s_t2 * s_t2 - s_t * s_t3)
    v = (s_x * (s_t * s_t4 - s_t2 * s_t3) + s_tx * (s_t2 * s_t2 - n * s_t4) + s_t2x * (n * s_t3 - s_t * s_t2)) / A
    a = 2 * (s_x * (s_t2 * s_t2 - s_t * s_t3) + s_tx * (n * s_t3 - s_t * s_t2) + s_t2x * (s_t * s_t - n * s_t2)) / A
    return v, a


def qmul(a, b):
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


def qconj(q):
    return (q[0], -q[1], -q[2], -q[3])


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def motion_regression_6d(window, t, q_t):
    """Algorithm 2. window: list of (p, q, t)."""
    ts = [w[2] for w in window]
    v = [0.0] * 3
    a = [0.0] * 3
    qd = [0.0] * 4
    qdd = [0.0] * 4
    for i in range(3):
        v[i], a[i] = motion_regression_1d([w[0][i] for w in window], ts, t)
    for i in range(4):
        qd[i], qdd[i] = motion_regression_1d([w[1][i] for w in window], ts, t)
    qc = qconj(q_t)
    v = qmul(qmul(qc, (0.0, *v)), q_t)[1:]
    a = qmul(qmul(qc, (0.0, *a)), q_t)[1:]
    omega = tuple(2 * c for c in qmul(qc, qd)[1:])
    alpha = tuple(2 * c for c in qmul(qc, qdd)[1:])
    wxv = cross(omega, v)
    a = tuple(a[i] - wxv[i] for i in range(3))
    return v, omega, a, alpha


def pose_time_sequence_regression(T, dt):
    """Algorithm 3. T: list of (p, q, t). Returns a list of (v, omega, a, alpha)."""
    out = []
    for _p_i, q_i, t_i in T:
        window = [(p, q, t) for p, q, t in T if within(t, t_i - dt / 2, t_i + dt / 2)]
        out.append(motion_regression_6d(window, t_i, q_i))
    return out


def causal_regression(T, dt):
    """Algorithm 3 with the causal window [t_i - dt, t_i] (posedot's mode="causal")."""
    out = []
    for _p_i, q_i, t_i in T:
        window = [(p, q, t) for p, q, t in T if within(t, t_i - dt, t_i)]
        out.append(motion_regression_6d(window, t_i, q_i))
    return out


def world_derivatives(T, dt):
    """First and second derivative of position (Algorithm 1 on x, y, z), centred window."""
    out = []
    for _, _, t_i in T:
        window = [(p, t) for p, _, t in T if within(t, t_i - dt / 2, t_i + dt / 2)]
        out.append(tuple(motion_regression_1d([w[0][k] for w in window], [w[1] for w in window], t_i) for k in range(3)))
    return out


