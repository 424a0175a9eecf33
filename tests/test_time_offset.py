"""Time offsets between a real IMU and the mocap: estimating them, stamping a virtual IMU on the IMU's clock
(posedot.VirtualImu, posedot estimate, the service), and the accelerometer comparison with its fitted lever arm."""

import csv
import math

import msgpack
import numpy as np
import pytest
import zenoh

import posedot
from posedot import quaternion as quat
from posedot.align import estimate_offset
from posedot.cli import main
from posedot.compare import compare_accel
from posedot.synthetic import truth
from posedot_service import Service, load_settings, wire
from posedot_service.config import SettingsError

from zenoh_helpers import Collector, config, endpoint, free_port, settle, wait_for

RATE = 285.714  # Hz: BROAD's
G = posedot.imu.STANDARD_GRAVITY


def _truth_estimates(t, speed=1.0):
    """Estimates holding the analytic truth itself: eq. 47's inputs without any fitting error."""
    tr = truth(t, speed)
    est = posedot.Estimates.empty(len(t), 0.02, "centered", t=t)
    for k in ("p", "q", "v", "omega", "a", "alpha", "v_world", "a_world"):
        getattr(est, k)[:] = tr[k]
    est.valid[:] = True
    return est


@pytest.mark.parametrize("offset", [-4.321e-3, 1.7e-3])
def test_estimate_offset_recovers_a_known_gyroscope_lag(offset):
    """A gyroscope reading the exact body rate at t + offset (so offset is what its stamps need), with 0.01 rad/s
    of white noise, against posedot's ω from the poses: the offset comes back within 0.1 ms."""
    t = np.arange(int(20 * RATE)) / RATE
    tr = truth(t, speed=3.0)  # |ω| from ~0 to ~15 rad/s, varying within tenths of a second
    est = posedot.estimate(t, tr["p"], tr["q"], window=0.02)
    rng = np.random.default_rng(7)
    gyro = truth(t + offset, speed=3.0)["omega"] + rng.normal(0, 0.01, (len(t), 3))
    got = estimate_offset(t[est.valid], est.omega[est.valid], t, gyro)
    assert abs(got - offset) < 1e-4, got


@pytest.mark.parametrize("ns", [False, True])
def test_virtual_imu_stamps_on_its_own_clock_and_keeps_its_values(ns):
    t = 1.7e9 + np.arange(200) / RATE  # a Unix epoch: t - S must be taken in t's own type
    est = _truth_estimates(t)
    if ns:
        est.t = np.round(t * 1e9).astype(np.int64)
    base = posedot.VirtualImu(lever_arm=(0.02, -0.01, 0.03))
    shifted = posedot.VirtualImu(lever_arm=(0.02, -0.01, 0.03), time_offset=-0.0043)
    a, b = base.measure(est), shifted.measure(est)
    assert a.t.dtype == b.t.dtype == est.t.dtype and a.time_offset == 0.0 and b.time_offset == -0.0043
    np.testing.assert_array_equal(a.t, est.t)
    want = est.t + 4_300_000 if ns else est.t - (-0.0043)
    np.testing.assert_array_equal(b.t, want)  # exact: int64 ns, or the one float subtraction
    np.testing.assert_array_equal(b.accel, a.accel)  # the motion at the pose's time: only the stamps move
    np.testing.assert_array_equal(b.gyro, a.gyro)
    for cov_a, cov_b in zip(base.covariances(est), shifted.covariances(est)):
        np.testing.assert_array_equal(cov_a, cov_b)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "soon", None])
def test_a_time_offset_that_is_not_a_finite_number_is_refused(bad):
    with pytest.raises(ValueError, match="time_offset must be a finite number of seconds"):
        posedot.VirtualImu(time_offset=bad)


def _write(path, header, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _poses(n=120, t0=1000.0):
    t = t0 + np.arange(n) / 100.0
    tr = truth(t - t0)
    return t, tr["p"], tr["q"]


def test_estimate_writes_the_imu_clock_stamps_only_when_asked(tmp_path):
    t, p, q = _poses()
    rows = [[repr(float(t[k])), *map(repr, p[k].tolist()), *map(repr, q[k].tolist())] for k in range(len(t))]
    rows[40] = [rows[40][0], "x", *rows[40][2:]]  # malformed: skipped, so the rows after it are mapped back by index
    src = tmp_path / "poses.csv"
    _write(src, ["t", "px", "py", "pz", "qw", "qx", "qy", "qz"], rows)
    plain, stamped = tmp_path / "plain.csv", tmp_path / "stamped.csv"
    common = [str(src), "--imu-lever-arm", "0.1,0,0", "--on-error", "skip"]
    assert main(["estimate", *common, "-o", str(plain)]) == 0
    assert main(["estimate", *common, "--imu-time-offset", "-0.0043", "-o", str(stamped)]) == 0
    h0, r0 = _read(plain)
    h1, r1 = _read(stamped)
    assert "imu_t" not in h0 and h1 == [*h0, "imu_t"]  # existing outputs unchanged; the stamps a last column
    assert [r[:-1] for r in r1] == r0  # everything else as without the flag
    stamps = [float(r[-1]) for r in r1]
    assert math.isnan(stamps[40])  # a skipped row has no time
    assert [s for k, s in enumerate(stamps) if k != 40] == [float(t[k]) + 0.0043 for k in range(len(t)) if k != 40]  # every digit


def test_estimate_ns_times_give_imu_t_ns_exactly(tmp_path):
    t, p, q = _poses()
    t_ns = np.round(t * 1e9).astype(np.int64) + 1_700_000_000 * 10**9
    src = tmp_path / "poses.csv"
    _write(src, ["t_ns", "px", "py", "pz", "qw", "qx", "qy", "qz"],
           [[str(int(t_ns[k])), *map(repr, p[k].tolist()), *map(repr, q[k].tolist())] for k in range(len(t))])
    out = tmp_path / "out.csv"
    assert main(["estimate", str(src), "--imu-orientation", "1,0,0,0", "--imu-time-offset", "0.0017", "-o", str(out)]) == 0
    header, rows = _read(out)
    assert header[-1] == "imu_t_ns"
    assert [int(r[-1]) for r in rows] == (t_ns - 1_700_000).tolist()


def test_imu_time_offset_without_a_virtual_imu_is_refused(tmp_path, capsys):
    t, p, q = _poses(20)
    src = tmp_path / "poses.csv"
    _write(src, ["t", "px", "py", "pz", "qw", "qx", "qy", "qz"],
           [[repr(float(t[k])), *map(repr, p[k].tolist()), *map(repr, q[k].tolist())] for k in range(len(t))])
    out = tmp_path / "out.csv"
    assert main(["estimate", str(src), "--imu-time-offset", "-0.004", "-o", str(out)]) == 2
    assert "--imu-time-offset needs a virtual IMU: give --imu-lever-arm or --imu-orientation" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(SystemExit) as exc:
        main(["estimate", str(src), "--imu-lever-arm", "0,0,0", "--imu-time-offset", "nan", "-o", str(out)])
    assert exc.value.code == 2 and "expected a number of seconds, got 'nan'" in capsys.readouterr().err


def test_bag_imu_messages_are_stamped_on_the_imu_clock(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    t, p, q = _poses()
    src = tmp_path / "poses.csv"
    _write(src, ["t", "px", "py", "pz", "qw", "qx", "qy", "qz"],
           [[repr(float(t[k])), *map(repr, p[k].tolist()), *map(repr, q[k].tolist())] for k in range(len(t))])
    assert main(["estimate", str(src), "--imu-lever-arm", "0.1,0,0", "--imu-time-offset", "-0.0043", "-o", str(tmp_path / "b.mcap")]) == 0
    stamps: dict = {}
    with AnyReader([tmp_path / "b"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as bag:
        for conn, stamp, raw in bag.messages():
            msg = bag.deserialize(raw, conn.msgtype)
            assert stamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec  # the bag's time is the header's
            stamps.setdefault(conn.topic.rsplit("/", 1)[1], []).append(stamp)
    twist = np.array(stamps["twist"])
    assert len(twist) > 100 and stamps["imu"] == (twist + 4_300_000).tolist()


def _imu_specific_force(t, lever, speed):
    """An accelerometer at lever (body frame) computed independently of eq. 47: its world position p + R r
    differentiated twice by central differences (h = 1e-4 s), plus g, into the body frame."""
    def pos(tt):
        tr = truth(tt, speed)
        return tr["p"] + quat.rotate(tr["q"], np.broadcast_to(lever, (len(tt), 3)))

    h = 1e-4
    acc_world = (pos(t + h) - 2 * pos(t) + pos(t - h)) / h**2
    return quat.rotate_inverse(truth(t, speed)["q"], acc_world + np.array([0.0, 0.0, G]))


def test_compare_accel_fits_the_accelerometer_lever_arm_and_bias():
    t = np.arange(int(10 * RATE)) / RATE
    lever, bias = np.array([0.031, -0.012, 0.047]), np.array([0.05, -0.08, 0.11])
    est = _truth_estimates(t, speed=2.0)
    accel = _imu_specific_force(t, lever, 2.0) + bias
    c = compare_accel(est, accel, mask=np.ones(len(t), bool))
    assert c.samples == len(t) and c.window == 0.02
    # the truth's only error is the finite difference's rounding, eps·|p|/h² ~ 1e-7 m/s² (measured: RMS 9e-8,
    # r off by 5e-9 m, b by 8e-8 m/s²): r to 0.1 µm, b to 1e-6 m/s²
    np.testing.assert_allclose(c.lever_arm, lever, rtol=0, atol=1e-7)
    np.testing.assert_allclose(c.bias, bias, rtol=0, atol=1e-6)
    assert c.rms < 1e-6 and (c.rms_axis < 1e-6).all()
    # a wrong lever arm in the data is not what the fit reports: it finds the true one again
    off = compare_accel(est, accel + np.cross(est.alpha, [0.01, 0, 0]) + np.cross(est.omega, np.cross(est.omega, [0.01, 0, 0])),
                        mask=np.ones(len(t), bool))
    np.testing.assert_allclose(off.lever_arm, lever + [0.01, 0, 0], rtol=0, atol=1e-7)


def test_compare_accel_says_when_the_motion_cannot_tell_the_lever_arm():
    t = np.arange(500) / RATE
    est = _truth_estimates(t)
    est.q[:] = [1.0, 0, 0, 0]  # pure translation: ω = α = 0, any r fits
    est.omega[:], est.alpha[:] = 0.0, 0.0
    accel = est.a + np.array([0.0, 0.0, G]) + [0.1, 0.0, 0.0]
    c = compare_accel(est, accel, mask=np.ones(len(t), bool))
    assert np.isnan(c.lever_arm).all() and c.rms < 1e-12
    np.testing.assert_allclose(c.bias, [0.1, 0, 0], atol=1e-12)
    none = compare_accel(est, np.full_like(accel, np.nan), mask=np.ones(len(t), bool))
    assert none.samples == 0 and math.isnan(none.rms)


def test_compare_prints_the_accelerometer_beside_the_gyroscope(capsys):
    from pathlib import Path

    data = Path(__file__).parent / "data" / "broad_07_excerpt.csv"
    assert main(["compare", str(data), "--window", "0.03"]) == 0
    out = capsys.readouterr().out
    gyro = float(out.split("gyroscope times shifted by ")[1].split(" ms")[0])
    acc = float(out.split("accelerometer times shifted by ")[1].split(" ms")[0])
    assert -6 < gyro < -3 and -6 < acc < 0  # each estimated on its own
    assert "specific force (eq. 47) vs accelerometer (ax,ay,az)" in out and "lever arm x, y, z (mm)" in out
    assert main(["compare", str(data), "--window", "0.03", "--t-offset", "0.001"]) == 0
    out = capsys.readouterr().out
    assert "gyroscope times shifted by +1.00 ms (as given" in out and "accelerometer times shifted by +1.00 ms (as given" in out


def test_service_setting_time_offset(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text("[imu.b1]\nlever_arm = [0.1, 0, 0]\ntime_offset = -0.004\n")
    s = load_settings(cfg, env={})
    assert s.imu["b1"].time_offset == -0.004
    cfg.write_text("[imu.b1]\ntime_offset = nan\n")
    with pytest.raises(SettingsError, match="setting imu.b1.time_offset: Input should be a finite number"):
        load_settings(cfg, env={})
    with pytest.raises(SettingsError, match="POSEDOT_IMU__b1__TIME_OFFSET='inf'"):
        load_settings(env={"POSEDOT_IMU__b1__TIME_OFFSET": "inf"})


@pytest.mark.parametrize("ns", [False, True])
def test_state_imu_block_carries_its_stamp_only_with_an_offset(ns):
    t, p, q = _poses(60)
    keys = np.round(t * 1e9).astype(np.int64) if ns else t
    est = posedot.estimate(keys, p, q, window=0.1)
    tkey = "t_ns" if ns else "t"
    for offset in (0.0, -0.004):
        reading = posedot.VirtualImu((0.1, 0, 0), time_offset=offset).measure(est)
        plain = wire.state_dicts("b1", est, reading)
        packed = [msgpack.unpackb(m) for m in wire.pack_states_many(est, [wire.body_entry("b1")] * len(est), reading)]
        assert repr(packed) == repr(plain)  # the compiled layout and the reference dicts agree, NaN rows included
        for m in packed:
            wire.StateMessage.model_validate(m)
        if offset == 0.0:
            assert all(set(m["imu"]) == {"accel", "gyro"} for m in plain)  # as before: consumers see no change
        else:
            assert [m["imu"][tkey] for m in plain] == reading.t.tolist() and type(plain[0]["imu"][tkey]) is type(plain[0][tkey])


def test_service_stamps_the_imu_on_its_clock(tmp_path):
    """A real service: the state's imu block gains t, and the ROS 2 Imu's stamp is the pose's less time_offset."""
    from rosbags.typesys import Stores, get_typestore

    from posedot_service import ros2

    env = {"POSEDOT_INSTANCE": "offset", "POSEDOT_OUTPUT__CONGESTION_CONTROL": "block", "POSEDOT_ROS2__PUBLISH": "true",
           "POSEDOT_ROS2__ENABLED": "true", "POSEDOT_ESTIMATOR__MODES": '["causal"]',
           "POSEDOT_IMU__b1__LEVER_ARM": "[0.1, 0, 0]", "POSEDOT_IMU__b1__TIME_OFFSET": "-0.004"}
    port = free_port()
    srv_session = zenoh.open(config(listen=endpoint(port), service=True))
    service = Service(load_settings(env=env), srv_session, stamped_by_zenoh=True)
    service.start()
    client = zenoh.open(config(connect=endpoint(port)))
    try:
        wait_for(lambda: service.health == "ok", timeout=300, what="the kernels compiled (cold in a fresh clone)")
        settle(client)
        states = Collector(client, "posedot/b1/state")
        imu_key = ros2.topic_key(0, "/posedot/b1/imu", ros2.IMU)
        got = []
        sub = client.declare_subscriber(imu_key, lambda s: got.append(s.payload.to_bytes()))
        settle(client)
        t, p, q = _poses(60)
        client.put("mocap/b1/pose", msgpack.packb({"t": t.tolist(), "p": p.tolist(), "q": q.tolist()}), encoding=zenoh.Encoding("application/msgpack"))
        ref = posedot.estimate(t, p, q, window=0.1, mode="causal")
        valid = int(ref.valid.sum())
        wait_for(lambda: len(states.messages()) == 60 and len(got) == valid, what="states and Imu messages")
        assert service.bodies.tracks["b1"].imu.time_offset == -0.004
        msgs = states.messages()
        assert [m["imu"]["t"] for m in msgs] == (t + 0.004).tolist()
        ts = get_typestore(Stores.ROS2_JAZZY)
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in (ts.deserialize_cdr(x, ros2.IMU) for x in got)]
        assert stamps == [int(round(x * 1e9)) + 4_000_000 for x in t[ref.valid]]
        sub.undeclare()
    finally:
        service.stop()
        client.close()
        srv_session.close()


def test_plot_aligns_the_accelerometer_by_its_own_offset(tmp_path):
    from pathlib import Path

    from posedot.plot import draw

    data = Path(__file__).parent / "data" / "broad_15_excerpt.csv"
    result = tmp_path / "r.csv"
    assert main(["estimate", str(data), "-o", str(result), "--window", "0.03", "--imu-lever-arm", "0,0,0.0125"]) == 0
    _, auto = draw(result, data)
    gyro, acc = auto["gyroscope vs ω"], auto["accelerometer vs virtual IMU specific force"]
    assert gyro["offset_estimated"] and acc["offset_estimated"] and acc["offset_from"] == "|f| against |accel|"
    assert -6e-3 < gyro["offset"] < -3e-3 and -6e-3 < acc["offset"] < 0 and acc["offset"] != gyro["offset"]
    _, given = draw(result, data, t_offset=0.001)
    assert given["gyroscope vs ω"]["offset"] == given["accelerometer vs virtual IMU specific force"]["offset"] == 0.001
    assert acc["rms"].mean() < given["accelerometer vs virtual IMU specific force"]["rms"].mean()  # 1 ms the wrong way is worse


def test_query_csv_has_the_imu_stamps_when_the_states_carry_them():
    import io

    from posedot_service.tools import write_messages

    t, p, q = _poses(30)
    est = posedot.estimate(t, p, q, window=0.1)
    for offset, last in ((0.0, "imu_gyro_z"), (-0.004, "imu_t")):
        out = io.StringIO()
        write_messages(wire.state_dicts("b1", est, posedot.VirtualImu(time_offset=offset).measure(est)), "csv", out)
        header, *rows = list(csv.reader(io.StringIO(out.getvalue())))
        assert header[-1] == last
        if offset:
            assert [float(r[-1]) for r in rows] == (t + 0.004).tolist()
