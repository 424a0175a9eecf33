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
