"""ROS 1 and ROS 2 bags (written here with rosbags, the independent encoder) into posedot estimate."""

import numpy as np
import pytest

import posedot
from posedot.recordings import CsvError, read_poses
from posedot.synthetic import jittered_times, truth

from test_cli import read, run

rosbags = pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]
Point = TS.types["geometry_msgs/msg/Point"]
Vec = TS.types["geometry_msgs/msg/Vector3"]
Quat = TS.types["geometry_msgs/msg/Quaternion"]
Pose = TS.types["geometry_msgs/msg/Pose"]
PoseStamped = TS.types["geometry_msgs/msg/PoseStamped"]
Transform = TS.types["geometry_msgs/msg/Transform"]
TransformStamped = TS.types["geometry_msgs/msg/TransformStamped"]
TFMessage = TS.types["tf2_msgs/msg/TFMessage"]


def _motion(n=300):
    t = jittered_times(n, 200.0, seed=51)
    tr = truth(t)
    t_ns = 1_700_000_000 * 10**9 + np.round(t * 1e9).astype(np.int64)
    return t_ns, tr["p"], tr["q"]


def _header(ns, frame="world"):
    return Header(stamp=Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9)), frame_id=frame)


def _pose_msg(ns, p, q):
    return PoseStamped(header=_header(ns), pose=Pose(position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quat(x=q[1], y=q[2], z=q[3], w=q[0])))


def _tf_msg(ns, p, q, child):
    tr = Transform(translation=Vec(x=p[0], y=p[1], z=p[2]), rotation=Quat(x=q[1], y=q[2], z=q[3], w=q[0]))
    return TransformStamped(header=_header(ns), child_frame_id=child, transform=tr)


def write_ros2(path, t_ns, p, q):
    from rosbags.rosbag2 import Writer

    with Writer(path, version=8) as w:
        pc = w.add_connection("/vicon/drone/pose", PoseStamped.__msgtype__, typestore=TS)
        tc = w.add_connection("/tf", TFMessage.__msgtype__, typestore=TS)
        for i in range(len(t_ns)):
            w.write(pc, int(t_ns[i]), TS.serialize_cdr(_pose_msg(t_ns[i], p[i], q[i]), PoseStamped.__msgtype__))
            tf = TFMessage(transforms=[_tf_msg(t_ns[i], p[i], q[i], "drone"), _tf_msg(t_ns[i], p[i] + 1, q[i], "other")])
            w.write(tc, int(t_ns[i]), TS.serialize_cdr(tf, TFMessage.__msgtype__))


def write_ros1(path, t_ns, p, q):
    from rosbags.rosbag1 import Writer

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    msgtype = "geometry_msgs/msg/TransformStamped"
    with Writer(path) as w:
        c = w.add_connection("/vicon/drone", msgtype, typestore=ts1)
        T1 = ts1.types
        for i in range(len(t_ns)):
            ns = int(t_ns[i])
            msg = T1[msgtype](
                header=T1["std_msgs/msg/Header"](seq=i, stamp=T1["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="world"),
                child_frame_id="drone",
                transform=T1["geometry_msgs/msg/Transform"](
                    translation=T1["geometry_msgs/msg/Vector3"](x=p[i][0], y=p[i][1], z=p[i][2]),
                    rotation=T1["geometry_msgs/msg/Quaternion"](x=q[i][1], y=q[i][2], z=q[i][3], w=q[i][0]),
                ),
            )
            w.write(c, ns, ts1.serialize_ros1(msg, msgtype))


def _check(out, t_ns, p, q):
    header, rows = read(out)
    assert header[0] == "t_ns" and [int(r[0]) for r in rows] == t_ns.tolist()
    ref = posedot.estimate(t_ns, p, q)
    got = np.array([[float(r[header.index(f"omega_{c}")]) for c in "xyz"] for r in rows])
    np.testing.assert_allclose(got[ref.valid], ref.omega[ref.valid], rtol=0, atol=1e-9 * np.abs(ref.omega).max())


def test_ros2_bag_pose_and_tf_topics(tmp_path):
    t_ns, p, q = _motion()
    bag = tmp_path / "rec"
    write_ros2(bag, t_ns, p, q)
    run("estimate", bag, "--topic", "/vicon/drone/pose", "-o", tmp_path / "a.csv")
    _check(tmp_path / "a.csv", t_ns, p, q)
    run("estimate", bag, "--topic", "/tf", "--frame", "drone", "-o", tmp_path / "b.csv")
    _check(tmp_path / "b.csv", t_ns, p, q)
    with pytest.raises(CsvError, match=r"pose topics in this bag: /tf \(TFMessage\), /vicon/drone/pose \(PoseStamped\); say which"):
        read_poses(bag)
    with pytest.raises(CsvError, match="child frames: drone, other"):
        read_poses(bag, topic="/tf", frame="base")


def test_ros1_bag_transform_stamped(tmp_path):
    t_ns, p, q = _motion()
    bag = tmp_path / "rec.bag"
    write_ros1(bag, t_ns, p, q)
    run("estimate", bag, "--topic", "/vicon/drone", "-o", tmp_path / "a.csv")
    _check(tmp_path / "a.csv", t_ns, p, q)
    proc = run("estimate", bag, "--topic", "/nope", "-o", tmp_path / "a.csv", check=False)
    assert proc.returncode == 2 and "topic '/nope' is not one of them" in proc.stderr
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    proc = run("estimate", broken, "--topic", "/x", "-o", tmp_path / "a.csv", check=False)
    assert proc.returncode == 2 and "not a readable ROS 1 or ROS 2 bag" in proc.stderr


@pytest.mark.parametrize("suffix", [".mcap", ".db3"])
def test_estimates_written_as_a_ros2_bag_and_read_back(tmp_path, suffix):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    t_ns, p, q = _motion()
    write_ros2(tmp_path / "in", t_ns, p, q)
    out = tmp_path / f"est{suffix}"
    proc = run("estimate", tmp_path / "in", "--topic", "/vicon/drone/pose", "--frame", "drone", "--mode", "causal",
               "--imu-lever-arm", "0.1,0,0", "-o", out)
    assert "in the bag" in proc.stderr
    ref = posedot.estimate(t_ns, p, q, mode="causal")
    valid = np.flatnonzero(ref.valid)
    imu = posedot.VirtualImu(lever_arm=(0.1, 0, 0))
    reading, (gyro_cov, accel_cov) = imu.measure(ref), imu.covariances(ref)
    got: dict = {}
    with AnyReader([tmp_path / "est"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as bag:
        assert {c.topic for c in bag.connections} == {f"/posedot/drone/{k}" for k in ("twist", "accel", "odom", "imu")}
        for conn, stamp, raw in bag.messages():
            msg = bag.deserialize(raw, conn.msgtype)
            assert stamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec  # the bag's time is the capture time
            got.setdefault(conn.topic.rsplit("/", 1)[1], []).append((stamp, msg))
    vec = lambda v: [v.x, v.y, v.z]  # noqa: E731
    for topic, msgs in got.items():
        assert [s for s, _ in msgs] == t_ns[valid].tolist(), topic
    close = lambda got, want: np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, np.abs(want).max()))  # noqa: E731
    close([vec(m.twist.linear) for _, m in got["twist"]], ref.v[valid])
    close([vec(m.accel.linear) for _, m in got["accel"]], (ref.a + np.cross(ref.omega, ref.v))[valid])  # Rᵀ·a_world
    close([vec(m.pose.pose.position) for _, m in got["odom"]], p[valid])
    close([vec(m.twist.twist.angular) for _, m in got["odom"]], ref.omega[valid])
    assert all(m.header.frame_id == "world" and m.child_frame_id == "drone" for _, m in got["odom"])
    close([vec(m.linear_acceleration) for _, m in got["imu"]], reading.accel[valid])
    known = np.isfinite(accel_cov[valid]).all(axis=(1, 2))
    for field, want in (("linear_acceleration_covariance", accel_cov), ("angular_velocity_covariance", gyro_cov)):
        mine = np.array([np.reshape(getattr(m, field), (3, 3)) for _, m in got["imu"]])
        # σ comes from the residuals, tiny on noise-free poses: the same fit read back differs in the 7th digit
        np.testing.assert_allclose(mine[known], want[valid][known], rtol=1e-5, atol=1e-5 * np.abs(want[valid][known]).max())
        assert not mine[~known].any()
    again = run("estimate", tmp_path / "in", "--topic", "/vicon/drone/pose", "-o", out, check=False)
    assert again.returncode != 0 and "exists" in again.stderr  # a bag is not overwritten
