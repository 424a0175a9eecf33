"""Analytic rigid-body trajectories with exact derivatives, for tests, benchmarks and demos."""

from __future__ import annotations

import numpy as np

from posedot import quaternion as quat

AXIS1 = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])
AXIS2 = np.array([1.0, 0.4, -0.2]) / np.linalg.norm([1.0, 0.4, -0.2])
Q0 = quat.from_rotvec(np.array([0.4, -1.1, 2.0]))


def truth(t: np.ndarray, speed: float = 1.0) -> dict:
    """Pose and exact body/world derivatives of a smooth tumbling, swerving body.

    q(t) = Q0 ⊙ exp(θ1 a1 / 2) ⊙ exp(θ2 a2 / 2); p(t) a sum of sinusoids.
    """
    t = np.asarray(t, float)
    s = speed
    amp = np.array([0.8, 0.5, 0.3])
    fr = np.array([0.7, 1.3, 2.1]) * s
    ph = np.array([0.1, 0.7, 1.9])
    p = amp * np.sin(fr * t[:, None] + ph) + np.array([1.0, -2.0, 1.5])
    pd = amp * fr * np.cos(fr * t[:, None] + ph)
    pdd = -amp * fr**2 * np.sin(fr * t[:, None] + ph)

    th1 = 1.5 * np.sin(0.9 * s * t) + 0.4 * s * t
    th1d = 1.5 * 0.9 * s * np.cos(0.9 * s * t) + 0.4 * s
    th1dd = -1.5 * (0.9 * s) ** 2 * np.sin(0.9 * s * t)
    th2 = 2.0 * np.sin(1.7 * s * t + 0.3)
    th2d = 2.0 * 1.7 * s * np.cos(1.7 * s * t + 0.3)
    th2dd = -2.0 * (1.7 * s) ** 2 * np.sin(1.7 * s * t + 0.3)

    q1 = quat.from_rotvec(th1[:, None] * AXIS1)
    q2 = quat.from_rotvec(th2[:, None] * AXIS2)
    q = quat.multiply(quat.multiply(np.broadcast_to(Q0, q1.shape), q1), q2)
    # body rate: ω = R2ᵀ θ1' a1 + θ2' a2
    w1 = th1d[:, None] * AXIS1
    w2 = th2d[:, None] * AXIS2
    omega = quat.rotate_inverse(q2, w1) + w2
    # α = d/dt(R2ᵀ) θ1' a1 + R2ᵀ θ1'' a1 + θ2'' a2, with d/dt(R2ᵀ) x = -ω2 × (R2ᵀ x)
    r2t_w1 = quat.rotate_inverse(q2, w1)
    alpha = -np.cross(w2, r2t_w1) + quat.rotate_inverse(q2, th1dd[:, None] * AXIS1) + th2dd[:, None] * AXIS2
    v = quat.rotate_inverse(q, pd)
    a = quat.rotate_inverse(q, pdd) - np.cross(omega, v)
    return dict(p=p, q=q, v=v, omega=omega, a=a, alpha=alpha, v_world=pd, a_world=pdd)


def jittered_times(n: int, rate: float, jitter: float = 0.2, seed: int = 0, t0: float = 0.0) -> np.ndarray:
    """n strictly increasing times around rate Hz, each step jittered by ±jitter of a period."""
    rng = np.random.default_rng(seed)
    steps = (1.0 + jitter * rng.uniform(-1, 1, n)) / rate
    steps[0] = 0.0
    return t0 + np.cumsum(steps)
