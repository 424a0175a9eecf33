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
    gyro_cov, accel_cov = np.diag([0.1, 0.2, 0.3]), np.arange(9.0).reshape(3, 3)
    ours = ros2.encode_imu(1_700_000_000_123_456_789, "imu_link", [0.5, 0.5, 0.5, 0.5], [1, 2, 3], [4, 5, 9.81], gyro_cov, accel_cov)
    msg = TS.deserialize_cdr(ours, ros2.IMU)
    assert msg.header.frame_id == "imu_link" and msg.header.stamp.nanosec == 123_456_789
    assert [msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z] == [1, 2, 3]
    assert msg.linear_acceleration.z == 9.81 and msg.orientation.w == 0.5
    np.testing.assert_array_equal(msg.angular_velocity_covariance, [0.1, 0, 0, 0, 0.2, 0, 0, 0, 0.3])
    np.testing.assert_array_equal(msg.linear_acceleration_covariance, np.arange(9.0))  # row-major
    assert not msg.orientation_covariance.any()  # unknown, not "ignore the orientation" (-1)
    nan = ros2.encode_imu(0, "i", [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], np.full((3, 3), np.nan), None, np.eye(3) * 1e-4)
    msg = TS.deserialize_cdr(nan, ros2.IMU)
    assert not msg.angular_velocity_covariance.any() and msg.orientation_covariance[0] == 1e-4  # a σ not known: unknown


@settings(max_examples=30, deadline=None)
@given(t_ns=stamps, frame=frames, child=frames, p=st.lists(finite, min_size=3, max_size=3), q=st.lists(finite, min_size=4, max_size=4),
       tw=st.lists(finite, min_size=6, max_size=6), cov=st.lists(finite, min_size=36, max_size=36))
def test_odometry(t_ns, frame, child, p, q, tw, cov):
    ours = ros2.encode_odometry(t_ns, frame, child, p, q, tw[:3], tw[3:], np.reshape(cov, (6, 6)), None)
    ref = T[ros2.ODOMETRY](
        header=_hdr(t_ns, frame), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])), covariance=np.array(cov)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=_vec(tw[:3]), angular=_vec(tw[3:])),
                                                         covariance=np.zeros(36)))
    assert ours == bytes(TS.serialize_cdr(ref, ros2.ODOMETRY))
    back = TS.deserialize_cdr(ours, ros2.ODOMETRY)
    assert back.child_frame_id == child and back.pose.pose.orientation.w == q[0] and back.twist.twist.angular.z == tw[5]


def test_gid_is_xxh3_128_of_the_token_low_half_first():
    token = "@ros2_lv/0/1f2e3d4c5b6a79880123456789abcdef/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/RIHS01_x/::,10:,:,:,,"
    import xxhash

    h = xxhash.xxh3_128_intdigest(token.encode())
    g = ros2.gid(token)
    assert int.from_bytes(g[:8], "little") == h & (2**64 - 1) and int.from_bytes(g[8:], "little") == h >> 64
    assert ros2.qos_chunk(10) == "::,10:,:,:,," and ros2.qos_chunk(1, best_effort=True) == "2::,1:,:,:,," and ros2.qos_chunk(42) == "::,:,:,:,,"
    humble = ros2.entity_token("MS", 0, "z", 0, 4, "posedot", "/vicon/a/pose", ros2.POSE_STAMPED, humble=True)
    assert humble == "@ros2_lv/0/z/0/4/MS/%/%/posedot/%vicon%a%pose/geometry_msgs::msg::dds_::PoseStamped_/TypeHashNotSupported/::,10:,:,:,,"
    assert ros2.topic_key(0, "/posedot/a/twist", ros2.TWIST_STAMPED, humble=True).endswith("/TypeHashNotSupported")


def test_malformed_cdr_names_the_problem():
    good = ros2.encode_pose_stamped(5, "world", [0, 0, 0], [1, 0, 0, 0])
    for bad, text in ((good[:10], "too short"), (good[:-3], "truncated"), (b"\x07\x07" + good[2:], "not plain CDR")):
        with pytest.raises(InvalidPose, match=text) as exc:
            ros2.decode_pose_stamped(bad)
        assert exc.value.reason == "cdr"
    assert ros2.dds_type_name("geometry_msgs/msg/PoseStamped") == "geometry_msgs::msg::dds_::PoseStamped_"
