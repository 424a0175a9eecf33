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


def test_imu_covariances_are_the_first_order_propagation_of_sigma_through_eq_47():
    from types import SimpleNamespace

    from posedot import quaternion as quat

    rng = np.random.default_rng(3)
    n = 4
    est = SimpleNamespace(v=rng.normal(size=(n, 3)), omega=rng.normal(size=(n, 3)), a=rng.normal(size=(n, 3)),
                          alpha=rng.normal(size=(n, 3)), q=quat.from_rotvec(rng.normal(size=(n, 3))),
                          sigma_v=rng.uniform(0.01, 0.1, (n, 3)), sigma_omega=rng.uniform(0.01, 0.1, (n, 3)),
                          sigma_a=rng.uniform(0.01, 0.1, (n, 3)), sigma_alpha=rng.uniform(0.01, 0.1, (n, 3)))
    imu = posedot.VirtualImu(lever_arm=(0.1, -0.2, 0.05), orientation=quat.from_rotvec(np.array([[0.3, -0.2, 1.0]]))[0])
    gyro, accel = imu.covariances(est)

    def reading(field, k, i, h):  # the reading with one input component moved by h
        moved = SimpleNamespace(**vars(est))
        x = getattr(est, field).copy()
        x[i, k] += h
        setattr(moved, field, x)
        return imu.measure(moved)

    want_a, want_g = np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
    for field in ("v", "omega", "a", "alpha"):  # numeric Jacobians, central differences
        for k in range(3):
            h = 1e-6
            for i in range(n):
                up, down = reading(field, k, i, h), reading(field, k, i, -h)
                da, dg = (up.accel[i] - down.accel[i]) / (2 * h), (up.gyro[i] - down.gyro[i]) / (2 * h)
                var = getattr(est, "sigma_" + field)[i, k] ** 2
                want_a[i] += var * np.outer(da, da)
                want_g[i] += var * np.outer(dg, dg)
    np.testing.assert_allclose(accel, want_a, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(gyro, want_g, rtol=1e-6, atol=1e-12)
    assert np.allclose(accel, accel.transpose(0, 2, 1)) and (np.linalg.eigvalsh(accel) > 0).all()
