"""ROS 2 messages in CDR, by hand (struct), for the zenoh bridge: no ROS installation needed.

CDR as ROS 2 sends it: a 4-byte encapsulation header (00 01 00 00: plain CDR,
little-endian), then the fields, each aligned to its own size counted from
the end of that header. Quaternions in ROS messages are x, y, z, w; posedot's
are w, x, y, z.
"""

from __future__ import annotations

import math
import struct

from posedot.errors import InvalidPose

CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ACCEL_STAMPED = "geometry_msgs/msg/AccelStamped"
IMU = "sensor_msgs/msg/Imu"


#: RIHS01 type hashes (the same from Humble's to Lyrical's definitions; tests check them against rosbags)
TYPE_HASH = {
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    TWIST_STAMPED: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    ACCEL_STAMPED: "RIHS01_ef1df9eabae0a708cc049a061ebcddc4e2a5f745730100ba680e086a9698b165",
    IMU: "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b",
}


def topic_key(domain: int, topic: str, msgtype: str) -> str:
    """rmw_zenoh's data key: <domain>/<topic without leading slash>/<dds type>/<type hash>."""
    return f"{domain}/{topic.strip('/')}/{dds_type_name(msgtype)}/{TYPE_HASH[msgtype]}"


def mangle(name: str) -> str:
    """rmw_zenoh's liveliness chunks: '/' becomes '%'."""
    return name.replace("/", "%")


def publisher_token(domain: int, zid: str, node_id: int, entity_id: int, node: str, topic: str, msgtype: str, depth: int = 10) -> str:
    """Liveliness token announcing a publisher to the ROS graph (reliable, volatile, keep last depth)."""
    qos = f"1:2:1,{depth}:,:,:,,"
    return (
        f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/MP/%/%/{mangle(node)}/{mangle(topic)}/"
        f"{dds_type_name(msgtype)}/{TYPE_HASH[msgtype]}/{qos}"
    )


def node_token(domain: int, zid: str, node_id: int, node: str) -> str:
    return f"@ros2_lv/{domain}/{zid}/{node_id}/{node_id}/NN/%/%/{mangle(node)}"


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


def _header(t_ns: int, frame_id: str) -> bytes:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    name = frame_id.encode() + b"\x00"
    body = struct.pack("<iII", sec, nsec, len(name)) + name
    return body + b"\x00" * _pad(len(body), 8)  # the doubles that follow align to 8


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
    return CDR_LE + _header(t_ns, frame_id) + struct.pack("<6d", *linear, *angular)


def encode_accel_stamped(t_ns: int, frame_id: str, linear, angular) -> bytes:
    return CDR_LE + _header(t_ns, frame_id) + struct.pack("<6d", *linear, *angular)


def encode_imu(t_ns: int, frame_id: str, q_wxyz, gyro, accel, gyro_var=None, accel_var=None) -> bytes:
    """sensor_msgs/Imu; covariances diagonal from the variances given, or unknown (all zero)."""

    def cov(var):
        if var is None:
            return [0.0] * 9
        return [float(var[0]), 0.0, 0.0, 0.0, float(var[1]), 0.0, 0.0, 0.0, float(var[2])]

    clean = [0.0 if not math.isfinite(v) else v for v in (*gyro, *accel)]
    return (
        CDR_LE
        + _header(t_ns, frame_id)
        + struct.pack("<4d", q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0])
        + struct.pack("<9d", *([-1.0] + [0.0] * 8))  # orientation covariance[0] = -1: orientation not estimated
        + struct.pack("<3d", *clean[:3])
        + struct.pack("<9d", *cov(gyro_var))
        + struct.pack("<3d", *clean[3:])
        + struct.pack("<9d", *cov(accel_var))
    )
