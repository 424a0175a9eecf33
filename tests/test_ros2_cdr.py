"""Hand-written CDR against an independent encoder (rosbags): both ways, for every message posedot uses."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from posedot.errors import InvalidPose
from posedot_service import ros2

pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types

finite = st.floats(-1e6, 1e6, allow_nan=False)
stamps = st.integers(0, 2**31 * 10**9 - 1)
frames = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/0123456789", max_size=20)


def _hdr(t_ns, frame):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)


def _vec(v):
    return T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])


@settings(max_examples=50, deadline=None)
@given(t_ns=stamps, frame=frames, p=st.lists(finite, min_size=3, max_size=3), q=st.lists(finite, min_size=4, max_size=4))
def test_pose_stamped_both_ways(t_ns, frame, p, q):
    msg = T[ros2.POSE_STAMPED](
        header=_hdr(t_ns, frame),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
        ),
    )
    theirs = bytes(TS.serialize_cdr(msg, ros2.POSE_STAMPED))
    assert ros2.decode_pose_stamped(theirs) == (t_ns, frame, p, q)
    ours = ros2.encode_pose_stamped(t_ns, frame, p, q)
    assert ours == theirs
    back = TS.deserialize_cdr(ours, ros2.POSE_STAMPED)
    assert back.header.frame_id == frame and back.pose.orientation.w == q[0]


@settings(max_examples=30, deadline=None)
@given(t_ns=stamps, frame=frames, a=st.lists(finite, min_size=6, max_size=6))
def test_twist_and_accel_stamped(t_ns, frame, a):
    for name, encode, field, kind in (
        (ros2.TWIST_STAMPED, ros2.encode_twist_stamped, "twist", "geometry_msgs/msg/Twist"),
        (ros2.ACCEL_STAMPED, ros2.encode_accel_stamped, "accel", "geometry_msgs/msg/Accel"),
    ):
        ours = encode(t_ns, frame, a[:3], a[3:])
        msg = TS.deserialize_cdr(ours, name)
        inner = getattr(msg, field)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(t_ns, 10**9)
        assert [inner.linear.x, inner.linear.y, inner.linear.z, inner.angular.x, inner.angular.y, inner.angular.z] == a
        ref = T[name](header=_hdr(t_ns, frame), **{field: T[kind](linear=_vec(a[:3]), angular=_vec(a[3:]))})
        assert ours == bytes(TS.serialize_cdr(ref, name))


def test_imu():
    ours = ros2.encode_imu(1_700_000_000_123_456_789, "imu_link", [0.5, 0.5, 0.5, 0.5], [1, 2, 3], [4, 5, 9.81], [0.1, 0.2, 0.3], None)
    msg = TS.deserialize_cdr(ours, ros2.IMU)
    assert msg.header.frame_id == "imu_link" and msg.header.stamp.nanosec == 123_456_789
    assert [msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z] == [1, 2, 3]
    assert msg.linear_acceleration.z == 9.81 and msg.orientation.w == 0.5
    np.testing.assert_array_equal(msg.angular_velocity_covariance, [0.1, 0, 0, 0, 0.2, 0, 0, 0, 0.3])
    assert msg.orientation_covariance[0] == -1.0 and not msg.linear_acceleration_covariance.any()


def test_malformed_cdr_names_the_problem():
    good = ros2.encode_pose_stamped(5, "world", [0, 0, 0], [1, 0, 0, 0])
    for bad, text in ((good[:10], "too short"), (good[:-3], "truncated"), (b"\x07\x07" + good[2:], "not plain CDR")):
        with pytest.raises(InvalidPose, match=text) as exc:
            ros2.decode_pose_stamped(bad)
        assert exc.value.reason == "cdr"
    assert ros2.dds_type_name("geometry_msgs/msg/PoseStamped") == "geometry_msgs::msg::dds_::PoseStamped_"
