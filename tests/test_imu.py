"""Virtual IMU (paper eq. 47-48) against an independent computation."""

import numpy as np
import pytest

import posedot
from posedot import quaternion as quat
from posedot.synthetic import truth


def _truth_estimates(t):
    tr = truth(t)
    n = len(t)
    est = posedot.Estimates.empty(n, 0.1, "centered", t=t)
    for k in ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world"):
        getattr(est, k)[:] = tr[k]
    est.valid[:] = True
    return est


def test_specific_force_matches_second_derivative_of_imu_position():
    t = np.linspace(0, 3, 301)
    lever = np.array([0.05, -0.03, 0.02])
    q_bi = quat.from_rotvec(np.array([0.2, 0.1, -1.0]))
    imu = posedot.VirtualImu(lever_arm=lever, orientation=q_bi, gravity=9.81)
    reading = imu.measure(_truth_estimates(t))

    # independent: IMU position p + R r, differentiated twice by central differences
    def pos(tt):
        tr = truth(tt)
        return tr["p"] + quat.rotate(tr["q"], np.broadcast_to(lever, (len(tt), 3)))

    h = 1e-4
    acc_world = (pos(t + h) - 2 * pos(t) + pos(t - h)) / h**2
    q = truth(t)["q"]
    f_body = quat.rotate_inverse(q, acc_world + np.array([0, 0, 9.81]))
    f_imu = quat.rotate_inverse(np.broadcast_to(q_bi, q.shape), f_body)
    np.testing.assert_allclose(reading.accel, f_imu, rtol=0, atol=1e-4)
    gyro = quat.rotate_inverse(np.broadcast_to(q_bi, q.shape), truth(t)["omega"])
    np.testing.assert_allclose(reading.gyro, gyro, rtol=0, atol=1e-12)


def test_at_rest_reads_gravity_up():
    n = 50
    t = np.arange(n) / 100.0
    q0 = quat.from_rotvec(np.array([0.0, np.pi / 2, 0.0]))  # body x points down
    est = posedot.estimate(t, np.zeros((n, 3)), np.tile(q0, (n, 1)), window=0.1)
    r = posedot.VirtualImu(lever_arm=(0.1, 0.2, 0.3)).measure(est)
    np.testing.assert_allclose(r.accel[est.valid], np.broadcast_to([-9.80665, 0, 0], (est.valid.sum(), 3)), atol=1e-9)
    np.testing.assert_allclose(r.gyro[est.valid], 0.0, atol=1e-12)


def test_bad_imu_settings():
    with pytest.raises(ValueError, match="lever_arm"):
        posedot.VirtualImu(lever_arm=(1, 2))
    with pytest.raises(ValueError, match="orientation"):
        posedot.VirtualImu(orientation=(2, 0, 0, 0))
