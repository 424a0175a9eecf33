"""posedot's hand-written CDR (ros2.py, ros2_inputs.py) against ROS 2 Jazzy itself: rclpy 7.1.6's serializer
(rmw_fastrtps_cpp 8.4.3, Fast-CDR, the typesupport rmw_zenoh_cpp serializes with too) and the type hashes of the
installed typesupports. Runs in .venv-ros2 (make ros2-real); skipped in any environment without rclpy.

Byte comparison: posedot's messages equal rclpy's byte for byte except in padding. rclpy (Fast-CDR 2.2.5) leaves
its padding bytes uninitialised: about half of them are non-zero and vary from call to call (one PoseStamped with
frame_id "ab" had 0xd4 in the byte after "ab\\0"); posedot writes zeros. In these messages padding comes only after
a string: up to 3 bytes before the next 4-byte length (Odometry's and TransformStamped's child_frame_id follow a
frame_id), and up to 7 before the first double (after the header's frame_id in PoseStamped, TwistStamped,
AccelStamped and Imu; after child_frame_id in Odometry and in each transform of a TFMessage). Every other byte is
equal, and posedot's decoders ignore what the padding holds (test_decoders_ignore_padding_content).
"""

import ctypes
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

rclpy = pytest.importorskip("rclpy")

from ament_index_python.packages import get_package_share_directory  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import (  # noqa: E402
    Accel,
    AccelStamped,
    Point,
    Pose,
    PoseStamped,
    PoseWithCovariance,
    Quaternion,
    Transform,
    TransformStamped,
    Twist,
    TwistStamped,
    TwistWithCovariance,
    Vector3,
)
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402  (built by make ros2-real: tests/ros2_real/tf2_msgs)

from posedot.errors import InvalidPose  # noqa: E402
from posedot_service import ros2, ros2_inputs  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")  # lark, under rosidl_parser

CLASSES = {
    ros2.POSE_STAMPED: PoseStamped,
    ros2.TWIST_STAMPED: TwistStamped,
    ros2.ACCEL_STAMPED: AccelStamped,
    ros2.IMU: Imu,
    ros2_inputs.TF_MESSAGE: TFMessage,
    ros2_inputs.ODOMETRY: Odometry,
}

# --- strategies: any stamp a builtin_interfaces/Time holds, any finite double, any frame id a string field holds

stamps = st.builds(lambda sec, nsec: sec * 10**9 + nsec, st.integers(-(2**31), 2**31 - 1), st.integers(0, 999_999_999))
finite = st.floats(allow_nan=False, allow_infinity=False)
frames = st.text(st.characters(exclude_characters="\x00", exclude_categories=("Cs",)), max_size=24)


def vec(n):
    return st.lists(finite, min_size=n, max_size=n)


covariances = st.one_of(st.none(), vec(9))


def bits(values) -> bytes:
    """Doubles compared by their bits: -0.0 is not 0.0, and a field read from the wrong offset never matches."""
    values = list(values)
    return struct.pack(f"<{len(values)}d", *values)


# --- real messages from posedot's arguments


def header(t_ns, frame):
    sec, nsec = divmod(t_ns, 10**9)
    return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)


def stamp_ns(h) -> int:
    return h.stamp.sec * 10**9 + h.stamp.nanosec


def vector3(v):
    return Vector3(x=v[0], y=v[1], z=v[2])


def quaternion(q_wxyz):
    return Quaternion(x=q_wxyz[1], y=q_wxyz[2], z=q_wxyz[3], w=q_wxyz[0])


def xyz(v):
    return [v.x, v.y, v.z]


def wxyz(q):
    return [q.w, q.x, q.y, q.z]


def pose(p, q):
    return Pose(position=Point(x=p[0], y=p[1], z=p[2]), orientation=quaternion(q))


# --- the padding of plain little-endian CDR: alignment counted from the end of the 4-byte encapsulation header

HEADER = (("4", 2), ("str", None))  # stamp.sec, stamp.nanosec; frame_id
LAYOUT = {
    ros2.POSE_STAMPED: HEADER + (("8", 7),),
    ros2.TWIST_STAMPED: HEADER + (("8", 6),),
    ros2.ACCEL_STAMPED: HEADER + (("8", 6),),
    ros2.IMU: HEADER + (("8", 4 + 9 + 3 + 9 + 3 + 9),),
    ros2_inputs.ODOMETRY: HEADER + (("str", None), ("8", 7 + 36 + 6 + 36)),
    ros2_inputs.TF_MESSAGE: (("seq", HEADER + (("str", None), ("8", 7))),),
}


def padding(payload: bytes, layout) -> list[int]:
    """The offsets of the padding bytes of a message of this layout; the layout must account for every byte."""
    pads = []

    def align(off, size):
        n = (-(off - 4)) % size
        pads.extend(range(off, off + n))
        return off + n

    def walk(items, off):
        for kind, arg in items:
            if kind in ("str", "seq"):
                off = align(off, 4)
                (n,) = struct.unpack_from("<I", payload, off)
                off += 4
                if kind == "str":
                    off += n
                else:
                    for _ in range(n):
                        off = walk(arg, off)
            else:
                off = align(off, int(kind)) + int(kind) * arg
        return off

    assert payload[:4] == ros2.CDR_LE
    assert walk(layout, 4) == len(payload), "the layout does not account for every byte"
    return pads


def assert_equal_but_padding(ours: bytes, theirs: bytes, msgtype: str) -> None:
    pads = padding(theirs, LAYOUT[msgtype])
    assert len(ours) == len(theirs) and padding(ours, LAYOUT[msgtype]) == pads
    differ = {i for i in range(len(ours)) if ours[i] != theirs[i]}
    assert differ <= set(pads), f"{msgtype}: bytes {sorted(differ - set(pads))} differ from rclpy's outside padding"
    assert not any(ours[i] for i in pads), f"{msgtype}: posedot's padding is not zero"


def poison(payload: bytes, msgtype: str, fill: bytes) -> bytes:
    """The message with its padding bytes overwritten (fill repeated)."""
    out = bytearray(payload)
    for k, i in enumerate(padding(payload, LAYOUT[msgtype])):
        out[i] = fill[k % len(fill)]
    return bytes(out)


# --- what posedot writes: rclpy reads it, and rclpy writes the same bytes but for padding


@settings(max_examples=300, deadline=None)
@given(t=stamps, frame=frames, p=vec(3), q=vec(4))
def test_pose_stamped_both_ways(t, frame, p, q):
    ours = ros2.encode_pose_stamped(t, frame, p, q)
    msg = deserialize_message(ours, PoseStamped)
    assert stamp_ns(msg.header) == t and msg.header.frame_id == frame
    assert bits(xyz(msg.pose.position) + wxyz(msg.pose.orientation)) == bits(p + q)

    theirs = serialize_message(PoseStamped(header=header(t, frame), pose=pose(p, q)))
    assert_equal_but_padding(ours, theirs, ros2.POSE_STAMPED)
    t2, frame2, p2, q2 = ros2.decode_pose_stamped(theirs)
    assert (t2, frame2) == (t, frame) and bits(p2 + q2) == bits(p + q)


@pytest.mark.parametrize("msgtype", [ros2.TWIST_STAMPED, ros2.ACCEL_STAMPED])
@settings(max_examples=200, deadline=None)
@given(t=stamps, frame=frames, lin=vec(3), ang=vec(3))
def test_twist_and_accel_stamped(msgtype, t, frame, lin, ang):
    encode, cls, field, inner = {
        ros2.TWIST_STAMPED: (ros2.encode_twist_stamped, TwistStamped, "twist", Twist),
        ros2.ACCEL_STAMPED: (ros2.encode_accel_stamped, AccelStamped, "accel", Accel),
    }[msgtype]
    ours = encode(t, frame, lin, ang)
    msg = deserialize_message(ours, cls)
    assert stamp_ns(msg.header) == t and msg.header.frame_id == frame
    body = getattr(msg, field)
    assert bits(xyz(body.linear) + xyz(body.angular)) == bits(lin + ang)
    theirs = serialize_message(cls(header=header(t, frame), **{field: inner(linear=vector3(lin), angular=vector3(ang))}))
    assert_equal_but_padding(ours, theirs, msgtype)


@settings(max_examples=200, deadline=None)
@given(t=stamps, frame=frames, q=vec(4), gyro=vec(3), accel=vec(3), gyro_cov=covariances, accel_cov=covariances, orientation_cov=covariances)
def test_imu(t, frame, q, gyro, accel, gyro_cov, accel_cov, orientation_cov):
    as_matrix = lambda c: None if c is None else np.reshape(c, (3, 3))  # row-major, as posedot passes them
    ours = ros2.encode_imu(t, frame, q, gyro, accel, as_matrix(gyro_cov), as_matrix(accel_cov), as_matrix(orientation_cov))
    unknown = [0.0] * 9  # what posedot sends for a covariance it does not know
    cov = lambda c: unknown if c is None else c

    msg = deserialize_message(ours, Imu)
    assert stamp_ns(msg.header) == t and msg.header.frame_id == frame
    assert bits(wxyz(msg.orientation) + xyz(msg.angular_velocity) + xyz(msg.linear_acceleration)) == bits(q + gyro + accel)
    assert bits(msg.orientation_covariance) == bits(cov(orientation_cov))
    assert bits(msg.angular_velocity_covariance) == bits(cov(gyro_cov))
    assert bits(msg.linear_acceleration_covariance) == bits(cov(accel_cov))

    ref = Imu(
        header=header(t, frame),
        orientation=quaternion(q),
        orientation_covariance=np.array(cov(orientation_cov)),
        angular_velocity=vector3(gyro),
        angular_velocity_covariance=np.array(cov(gyro_cov)),
        linear_acceleration=vector3(accel),
        linear_acceleration_covariance=np.array(cov(accel_cov)),
    )
    assert_equal_but_padding(ours, serialize_message(ref), ros2.IMU)


@settings(max_examples=200, deadline=None)
@given(t=stamps, frame=frames, child=frames, p=vec(3), q=vec(4), twist=vec(6), pose_cov=st.none() | vec(36), twist_cov=st.none() | vec(36))
def test_odometry_written(t, frame, child, p, q, twist, pose_cov, twist_cov):
    as_matrix = lambda c: None if c is None else np.reshape(c, (6, 6))  # noqa: E731 - row-major, as posedot passes them
    ours = ros2.encode_odometry(t, frame, child, p, q, twist[:3], twist[3:], as_matrix(pose_cov), as_matrix(twist_cov))
    cov = lambda c: [0.0] * 36 if c is None else c  # noqa: E731 - unknown: all zero
    msg = deserialize_message(ours, Odometry)
    assert stamp_ns(msg.header) == t and (msg.header.frame_id, msg.child_frame_id) == (frame, child)
    assert bits(xyz(msg.pose.pose.position) + wxyz(msg.pose.pose.orientation)) == bits(p + q)
    assert bits(xyz(msg.twist.twist.linear) + xyz(msg.twist.twist.angular)) == bits(twist)
    assert bits(msg.pose.covariance) == bits(cov(pose_cov)) and bits(msg.twist.covariance) == bits(cov(twist_cov))
    assert_equal_but_padding(ours, serialize_message(odometry(t, frame, child, p, q, cov(pose_cov), twist, cov(twist_cov))), ros2.ODOMETRY)


# --- what posedot reads: rclpy's serialization, decoded by posedot

transforms = st.lists(st.tuples(stamps, frames, frames, vec(3), vec(4)), max_size=5)


def tf_message(items):
    return TFMessage(
        transforms=[
            TransformStamped(header=header(t, frame), child_frame_id=child, transform=Transform(translation=vector3(p), rotation=quaternion(q)))
            for t, frame, child, p, q in items
        ]
    )


def same_poses(got, want) -> bool:
    return [(n, t) for n, t, _, _ in got] == [(n, t) for n, t, _, _ in want] and bits(
        x for _, _, p, q in got for x in p + q
    ) == bits(x for _, _, p, q in want for x in p + q)


@settings(max_examples=300, deadline=None)
@given(items=transforms, pick=st.integers(0, 4))
def test_tf_message(items, pick):
    theirs = serialize_message(tf_message(items))
    padding(theirs, LAYOUT[ros2_inputs.TF_MESSAGE])  # the layout this file assumes is rclpy's
    want = [(child, t, p, q) for t, _, child, p, q in items]
    assert same_poses(ros2_inputs.decode_tf_message(theirs), want)
    if items:  # only one parent's transforms (posedot compares frame names without leading or trailing '/')
        parent = items[pick % len(items)][1]
        want = [(child, t, p, q) for t, frame, child, p, q in items if frame.strip("/") == parent.strip("/")]
        assert same_poses(ros2_inputs.decode_tf_message(theirs, parent=parent), want)


def odometry(t, frame, child, p, q, pose_cov, twist, twist_cov):
    return Odometry(
        header=header(t, frame),
        child_frame_id=child,
        pose=PoseWithCovariance(pose=pose(p, q), covariance=np.array(pose_cov)),
        twist=TwistWithCovariance(twist=Twist(linear=vector3(twist[:3]), angular=vector3(twist[3:])), covariance=np.array(twist_cov)),
    )


odometries = st.builds(odometry, stamps, frames, frames, vec(3), vec(4), vec(36), vec(6), vec(36))


@settings(max_examples=300, deadline=None)
@given(msg=odometries)
def test_odometry(msg):
    theirs = serialize_message(msg)
    padding(theirs, LAYOUT[ros2_inputs.ODOMETRY])
    t, child, p, q = ros2_inputs.decode_odometry(theirs)
    assert (t, child) == (stamp_ns(msg.header), msg.child_frame_id)
    assert bits(p + q) == bits(xyz(msg.pose.pose.position) + wxyz(msg.pose.pose.orientation))
    with pytest.raises(InvalidPose):  # the twist is read past, not ignored: one byte short is refused
        ros2_inputs.decode_odometry(theirs[:-1])


# --- rclpy's padding is not zero (see the top): posedot's decoders must not read it


@settings(max_examples=200, deadline=None)
@given(
    t=stamps, frame=frames, p=vec(3), q=vec(4), items=transforms, odom=odometries, fill=st.binary(min_size=1, max_size=16).filter(any)
)
def test_decoders_ignore_padding_content(t, frame, p, q, items, odom, fill):
    for msgtype, cls, msg, decode in (
        (ros2.POSE_STAMPED, PoseStamped, PoseStamped(header=header(t, frame), pose=pose(p, q)), ros2.decode_pose_stamped),
        (ros2_inputs.TF_MESSAGE, TFMessage, tf_message(items), ros2_inputs.decode_tf_message),
        (ros2_inputs.ODOMETRY, Odometry, odom, ros2_inputs.decode_odometry),
    ):
        clean = serialize_message(msg)
        for base in (clean, poison(clean, msgtype, b"\x00")):  # rclpy's own garbage, and none
            dirty = poison(base, msgtype, fill)
            assert deserialize_message(dirty, cls) == msg  # to ROS too these bytes are padding
            assert repr(decode(dirty)) == repr(decode(base)) == repr(decode(clean))


# --- type hashes: the compiled typesupports' and the generators' type description files against posedot's table


class _TypeSupport(ctypes.Structure):  # rosidl_runtime_c/message_type_support_struct.h (Jazzy)
    _fields_ = [
        ("typesupport_identifier", ctypes.c_char_p),
        ("data", ctypes.c_void_p),
        ("func", ctypes.c_void_p),
        ("get_type_hash_func", ctypes.c_void_p),
        ("get_type_description_func", ctypes.c_void_p),
        ("get_type_description_sources_func", ctypes.c_void_p),
    ]


class _TypeHash(ctypes.Structure):  # rosidl_runtime_c/type_hash.h
    _fields_ = [("version", ctypes.c_uint8), ("value", ctypes.c_uint8 * 32)]


def typesupport_hash(cls) -> str:
    """The RIHS hash compiled into the message's C typesupport (what rcl hands rmw, and rmw_zenoh puts in its keys)."""
    if cls.__class__._TYPE_SUPPORT is None:
        cls.__class__.__import_type_support__()
    capsule = cls.__class__._TYPE_SUPPORT
    api = ctypes.pythonapi
    api.PyCapsule_GetName.restype, api.PyCapsule_GetName.argtypes = ctypes.c_char_p, [ctypes.py_object]
    api.PyCapsule_GetPointer.restype, api.PyCapsule_GetPointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    ptr = api.PyCapsule_GetPointer(capsule, api.PyCapsule_GetName(capsule))
    ts = _TypeSupport.from_address(ptr)
    assert ts.typesupport_identifier == b"rosidl_typesupport_c" and ts.get_type_hash_func
    get_hash = ctypes.CFUNCTYPE(ctypes.POINTER(_TypeHash), ctypes.c_void_p)(ts.get_type_hash_func)
    h = get_hash(ptr).contents
    return f"RIHS{h.version:02d}_{bytes(h.value).hex()}"


def description_hash(msgtype: str) -> str:
    """The hash rosidl_generator_type_description wrote into share/<pkg>/msg/<Name>.json, found through ament's index."""
    pkg, _, name = msgtype.split("/")
    doc = json.loads((Path(get_package_share_directory(pkg)) / "msg" / f"{name}.json").read_text())
    top = doc["type_hashes"][0]
    assert top["type_name"] == msgtype
    return top["hash_string"]


@pytest.mark.parametrize("msgtype", sorted(CLASSES))
def test_type_hash(msgtype):
    compiled = typesupport_hash(CLASSES[msgtype])
    assert compiled.startswith("RIHS01_") and compiled == description_hash(msgtype)
    assert ros2.TYPE_HASH[msgtype] == compiled


def test_jazzy():
    """These checks are of Jazzy's libraries (rclpy 7.x; 9.x is Kilted), serializing with Fast DDS's rmw."""
    from importlib.metadata import version

    assert version("ros-rclpy").split(".")[0] == "7"
    assert rclpy.get_rmw_implementation_identifier() == "rmw_fastrtps_cpp"
