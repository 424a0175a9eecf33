"""The ROS 2 pose messages labs send, decoded by hand, against rosbags' serializer on random messages."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from posedot.errors import InvalidPose
from posedot_service import ros2, ros2_inputs

pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
for _name, _text in ros2_inputs.DEFINITIONS.items():
    TS.register(get_types_from_msg(_text, _name))
T = TS.types

finite = st.floats(-1e6, 1e6, allow_nan=False)
stamps = st.integers(0, 2**31 * 10**9 - 1)
names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/0123456789", min_size=1, max_size=12)
vec3 = st.lists(finite, min_size=3, max_size=3)
quat4 = st.lists(finite, min_size=4, max_size=4)


def _hdr(t_ns, frame="world"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)


def _pose(p, q):
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]))


def _cdr(msg, msgtype):
    return bytes(TS.serialize_cdr(msg, msgtype))


bodies = st.lists(st.tuples(names, vec3, quat4), min_size=0, max_size=5)


@settings(max_examples=40, deadline=None)
@given(items=st.lists(st.tuples(stamps, st.sampled_from(["world", "map"]), names, vec3, quat4), max_size=5))
def test_tf_message(items):
    msg = T[ros2_inputs.TF_MESSAGE](transforms=[
        T["geometry_msgs/msg/TransformStamped"](
            header=_hdr(t, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                                                       rotation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])))
        for t, parent, child, p, q in items])
    payload = _cdr(msg, ros2_inputs.TF_MESSAGE)
    assert ros2_inputs.decode_tf_message(payload) == [(child, t, p, q) for t, _, child, p, q in items]
    assert ros2_inputs.decode_tf_message(payload, parent="world") == [(c, t, p, q) for t, par, c, p, q in items if par == "world"]


@settings(max_examples=40, deadline=None)
@given(t=stamps, items=bodies)
def test_named_pose_array(t, items):
    msg = T[ros2_inputs.NAMED_POSE_ARRAY](header=_hdr(t), poses=[
        T["motion_capture_tracking_interfaces/msg/NamedPose"](name=n, pose=_pose(p, q)) for n, p, q in items])
    assert ros2_inputs.decode_named_pose_array(_cdr(msg, ros2_inputs.NAMED_POSE_ARRAY)) == [(n, t, p, q) for n, p, q in items]


@settings(max_examples=40, deadline=None)
@given(t=stamps, frame_number=st.integers(0, 2**32 - 1), items=bodies,
       markers=st.lists(st.tuples(st.integers(-128, 127), st.integers(-2**31, 2**31 - 1), names, vec3), max_size=3))
def test_rigid_bodies(t, frame_number, items, markers):
    mk = [T["mocap4r2_msgs/msg/Marker"](id_type=i, marker_index=k, marker_name=n, translation=T["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]))
          for i, k, n, v in markers]
    msg = T[ros2_inputs.RIGID_BODIES](header=_hdr(t), frame_number=frame_number, rigidbodies=[
        T["mocap4r2_msgs/msg/RigidBody"](rigid_body_name=n, markers=mk, pose=_pose(p, q)) for n, p, q in items])
    assert ros2_inputs.decode_rigid_bodies(_cdr(msg, ros2_inputs.RIGID_BODIES)) == [(n, t, p, q) for n, p, q in items]


@settings(max_examples=40, deadline=None)
@given(t=stamps, child=names, p=vec3, q=quat4, cov=st.lists(finite, min_size=36, max_size=36))
def test_odometry(t, child, p, q, cov):
    import numpy as np

    msg = T[ros2_inputs.ODOMETRY](
        header=_hdr(t, "odom"), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(p, q), covariance=np.array(cov)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
                                               angular=T["geometry_msgs/msg/Vector3"](x=4.0, y=5.0, z=6.0)),
            covariance=np.array(cov)))
    payload = _cdr(msg, ros2_inputs.ODOMETRY)
    assert ros2_inputs.decode_odometry(payload) == (t, child, p, q)
    with pytest.raises(InvalidPose, match="truncated"):
        ros2_inputs.decode_odometry(payload[:-8])


def test_type_hashes_agree_with_rosbags():
    for name in (ros2_inputs.TF_MESSAGE, ros2_inputs.NAMED_POSE_ARRAY, ros2_inputs.RIGID_BODIES, ros2_inputs.ODOMETRY):
        assert ros2.TYPE_HASH[name] == TS.hash_rihs01(name), name


@pytest.mark.parametrize("decode", [ros2_inputs.decode_tf_message, ros2_inputs.decode_named_pose_array,
                                    ros2_inputs.decode_rigid_bodies, ros2_inputs.decode_odometry])
def test_garbage_is_refused_with_a_reason_never_an_exception_of_another_kind(decode):
    import random

    rng = random.Random(7)
    good = {ros2_inputs.decode_tf_message: _cdr(T[ros2_inputs.TF_MESSAGE](transforms=[]), ros2_inputs.TF_MESSAGE)}.get(decode, b"")
    for _ in range(300):
        n = rng.randrange(0, 80)
        payload = rng.choice([b"\x00\x01\x00\x00", b"\x00\x00\x00\x00", b"\x07\x07\x00\x00"]) + bytes(rng.randrange(256) for _ in range(n))
        try:
            decode(payload)
        except InvalidPose as exc:
            assert exc.reason == "cdr" and str(exc)
    if good:
        assert decode(good) == []
    with pytest.raises(InvalidPose, match="more than"):
        ros2_inputs.decode_named_pose_array(b"\x00\x01\x00\x00" + bytes(8) + b"\x01\x00\x00\x00\x00\x00\x00\x00" + b"\xff\xff\xff\x7f")

