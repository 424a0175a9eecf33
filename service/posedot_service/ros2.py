"""ROS 2 messages in CDR, by hand (struct), for the zenoh bridge: no ROS installation needed.

CDR as ROS 2 sends it: a 4-byte encapsulation header (00 01 00 00: plain CDR,
little-endian), then the fields, each aligned to its own size counted from
the end of that header. Quaternions in ROS messages are x, y, z, w; posedot's
are w, x, y, z.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import xxhash

from posedot.errors import InvalidPose

CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ACCEL_STAMPED = "geometry_msgs/msg/AccelStamped"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"


#: RIHS01 type hashes (the same from Humble's to Lyrical's definitions; tests check them against rosbags)
TYPE_HASH = {
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    TWIST_STAMPED: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    ACCEL_STAMPED: "RIHS01_ef1df9eabae0a708cc049a061ebcddc4e2a5f745730100ba680e086a9698b165",
    IMU: "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b",
    # inputs (ros2_inputs); the last two computed from their packages' definitions (ros2_inputs.DEFINITIONS)
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    ODOMETRY: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "motion_capture_tracking_interfaces/msg/NamedPoseArray": "RIHS01_d4c89ff7e0670d5f83b0322513e1c8dc2c3b279a68495daa026c352f0027e5f2",
    "mocap4r2_msgs/msg/RigidBodies": "RIHS01_1f2d74f2a1706c59639a2349b7be91e9e4d751fad6fc3048c59d8f1f0576ea70",
}


def topic_key(domain: int, topic: str, msgtype: str, humble: bool = False) -> str:
    """rmw_zenoh's data key: <domain>/<topic without leading slash>/<dds type>/<type hash>."""
    return f"{domain}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash(msgtype, humble)}"


def mangle(name: str) -> str:
    """rmw_zenoh's liveliness chunks: '/' becomes '%'."""
    return name.replace("/", "%")


HUMBLE_TYPE_HASH = "TypeHashNotSupported"  # what rmw_zenoh on Humble puts in keys and tokens


def type_hash(msgtype: str, humble: bool = False) -> str:
    return HUMBLE_TYPE_HASH if humble else TYPE_HASH[msgtype]


def qos_chunk(depth: int = 10, best_effort: bool = False) -> str:
    """rmw_zenoh's QoS key chunk (qos_to_keyexpr): each field empty where it is rmw_zenoh's default (reliable,
    volatile, keep last 42, infinite durations; volatile since Jazzy 0.2.3 and Humble 0.1.2)."""
    return f"{'2' if best_effort else ''}::,{'' if depth == 42 else depth}:,:,:,,"


def entity_token(kind: str, domain: int, zid: str, node_id: int, entity_id: int, node: str, topic: str, msgtype: str,
                 depth: int = 10, humble: bool = False) -> str:
    """Liveliness token announcing a publisher ("MP") or subscription ("MS") to the ROS graph (reliable, volatile,
    keep last depth), in the root namespace and the default enclave."""
    return (
        f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/{kind}/%/%/{mangle(node)}/{mangle(topic)}/"
        f"{dds_type_name(msgtype)}/{type_hash(msgtype, humble)}/{qos_chunk(depth)}"
    )


def publisher_token(domain: int, zid: str, node_id: int, entity_id: int, node: str, topic: str, msgtype: str,
                    depth: int = 10, humble: bool = False) -> str:
    return entity_token("MP", domain, zid, node_id, entity_id, node, topic, msgtype, depth, humble)


def node_token(domain: int, zid: str, node_id: int, node: str) -> str:
    return f"@ros2_lv/{domain}/{zid}/{node_id}/{node_id}/NN/%/%/{mangle(node)}"


def gid(token: str) -> bytes:
    """An entity's GID as rmw_zenoh makes it (liveliness_utils.cpp, Entity::Entity): XXH3-128 of its liveliness
    key, the low 64 bits then the high 64, each little-endian."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment in zenoh's serialization: int64, int64, then the 16-byte GID as a sequence."""
    if len(gid) != 16:
        raise ValueError("a GID has 16 bytes")
    return struct.pack("<qq", sequence_number, source_timestamp_ns) + b"\x10" + gid


def dds_type_name(msgtype: str) -> str:
    """geometry_msgs/msg/PoseStamped -> geometry_msgs::msg::dds_::PoseStamped_ (rmw_zenoh key chunk)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def _pad(n: int, align: int) -> int:
    return (-n) % align


def _header(t_ns: int, frame_id: str, align: int = 8) -> bytes:
    """std_msgs/Header, padded for what follows it (doubles: 8; a string: 4)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    name = frame_id.encode() + b"\x00"
    body = struct.pack("<iII", sec, nsec, len(name)) + name
    return body + b"\x00" * _pad(len(body), align)


def decode_pose_stamped(payload: bytes):
    """CDR PoseStamped -> (stamp in int ns, frame_id, [x, y, z], [w, x, y, z]); InvalidPose when malformed."""
    if len(payload) < 4 + 12:
        raise InvalidPose("cdr", f"PoseStamped: {len(payload)} bytes is too short for CDR")
    enc = payload[:4]
    if enc[:2] not in (CDR_LE[:2], CDR_BE[:2]):
        raise InvalidPose("cdr", f"PoseStamped: encapsulation {enc.hex()} is not plain CDR")
    e = "<" if enc[:2] == CDR_LE[:2] else ">"
    body = payload[4:]
    try:
        sec, nsec, n = struct.unpack_from(e + "iII", body, 0)
        if n == 0 or 12 + n > len(body):
            raise InvalidPose("cdr", f"PoseStamped: frame_id length {n} does not fit the {len(body)}-byte message")
        frame_id = body[12 : 12 + n - 1].decode("utf-8", errors="replace")
        off = 12 + n
        off += _pad(off, 8)
        px, py, pz, qx, qy, qz, qw = struct.unpack_from(e + "7d", body, off)
    except struct.error as exc:
        raise InvalidPose("cdr", f"PoseStamped: truncated CDR ({exc})") from None
    if nsec >= 1_000_000_000:
        raise InvalidPose("cdr", f"PoseStamped: header.stamp.nanosec {nsec} is not below 1e9")
    return sec * 1_000_000_000 + nsec, frame_id, [px, py, pz], [qw, qx, qy, qz]


def encode_pose_stamped(t_ns: int, frame_id: str, p, q_wxyz) -> bytes:
    return CDR_LE + _header(t_ns, frame_id) + struct.pack("<7d", *p, q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0])


def encode_twist_stamped(t_ns: int, frame_id: str, linear, angular) -> bytes:
    """TwistStamped; AccelStamped has the same layout (a header, then two Vector3)."""
    return CDR_LE + _header(t_ns, frame_id) + struct.pack("<6d", *linear, *angular)


encode_accel_stamped = encode_twist_stamped


def encode_odometry(t_ns: int, frame_id: str, child_frame_id: str, p, q_wxyz, linear, angular, pose_cov=None, twist_cov=None) -> bytes:
    """nav_msgs/Odometry: the pose in frame_id, the twist in child_frame_id; each covariance 6x6 (row-major:
    x, y, z, then rotation about x, y, z), or unknown (all zero) where None."""
    child = child_frame_id.encode() + b"\x00"
    head = _header(t_ns, frame_id, align=4)  # child_frame_id's length follows
    body = struct.pack("<I", len(child)) + child
    body += b"\x00" * _pad(len(head) + len(body), 8)
    return (CDR_LE + head + body + struct.pack("<7d", *p, q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]) + struct.pack("<36d", *_cov(pose_cov, 6))
            + struct.pack("<6d", *_finite(linear), *_finite(angular)) + struct.pack("<36d", *_cov(twist_cov, 6)))


def _finite(values) -> list:
    return [float(v) if math.isfinite(v) else 0.0 for v in values]


def _cov(c, n: int) -> list:
    """A covariance matrix flattened (row-major), a σ not known (NaN, as at n = 3) sent as unknown: 0."""
    if c is None:
        return [0.0] * (n * n)
    return _finite(np.asarray(c, dtype=float).reshape(n * n))


def encode_imu(t_ns: int, frame_id: str, q_wxyz, gyro, accel, gyro_cov=None, accel_cov=None, orientation_cov=None) -> bytes:
    """sensor_msgs/Imu; each covariance a 3x3 matrix (row-major), or unknown (all zero) where None."""
    return (
        CDR_LE
        + _header(t_ns, frame_id)
        + struct.pack("<4d", q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0])
        + struct.pack("<9d", *_cov(orientation_cov, 3))
        + struct.pack("<3d", *_finite(gyro))
        + struct.pack("<9d", *_cov(gyro_cov, 3))
        + struct.pack("<3d", *_finite(accel))
        + struct.pack("<9d", *_cov(accel_cov, 3))
    )
