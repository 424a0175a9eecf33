"""The pose messages labs' ROS 2 bridges send, read from CDR by hand: tf, motion_capture_tracking, mocap4ros2, odometry.

Each decoder returns [(body name, stamp in int ns, [x, y, z], [w, x, y, z])]; a message that is not
valid CDR of its type raises InvalidPose("cdr", ...) naming the type and what is wrong. Alignment is
counted from the end of the 4-byte encapsulation header, as in ros2.py.
"""

from __future__ import annotations

import struct

from posedot.errors import InvalidPose

from .ros2 import CDR_BE, CDR_LE, ODOMETRY

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
NAMED_POSE_ARRAY = "motion_capture_tracking_interfaces/msg/NamedPoseArray"
RIGID_BODIES = "mocap4r2_msgs/msg/RigidBodies"

#: the message definitions of the types not in ROS's standard set, for their RIHS01 hashes (tests check them)
DEFINITIONS = {
    "motion_capture_tracking_interfaces/msg/NamedPose": "string name\ngeometry_msgs/Pose pose\n",
    NAMED_POSE_ARRAY: "std_msgs/Header header\nmotion_capture_tracking_interfaces/NamedPose[] poses\n",
    "mocap4r2_msgs/msg/Marker": "int8 USE_NAME=0\nint8 USE_INDEX=1\nint8 USE_BOTH=2\nint8 id_type\nint32 marker_index\n"
                                "string marker_name\ngeometry_msgs/Point translation\n",
    "mocap4r2_msgs/msg/RigidBody": "string rigid_body_name\nmocap4r2_msgs/Marker[] markers\ngeometry_msgs/Pose pose\n",
    RIGID_BODIES: "std_msgs/Header header\nuint32 frame_number\nmocap4r2_msgs/RigidBody[] rigidbodies\n",
}

_MAX_ITEMS = 1 << 16  # a sequence longer than this in one message is garbage, not a lab's bodies


class _Reader:
    """Plain CDR, either byte order, with the alignment rule of ROS 2 (from the end of the header)."""

    def __init__(self, payload: bytes, msgtype: str):
        self.msgtype = msgtype
        if len(payload) < 4 or payload[:2] not in (CDR_LE[:2], CDR_BE[:2]):
            raise InvalidPose("cdr", f"{msgtype}: encapsulation {payload[:4].hex()} is not plain CDR")
        self.e = "<" if payload[:2] == CDR_LE[:2] else ">"
        self.body = memoryview(payload)[4:]
        self.off = 0

    def _take(self, fmt: str, align: int):
        self.off += (-self.off) % align
        try:
            values = struct.unpack_from(self.e + fmt, self.body, self.off)
        except struct.error:
            raise InvalidPose("cdr", f"{self.msgtype}: truncated at byte {4 + self.off}") from None
        self.off += struct.calcsize(self.e + fmt)
        return values

    def u32(self) -> int:
        return self._take("I", 4)[0]

    def count(self, what: str) -> int:
        n = self.u32()
        if n > _MAX_ITEMS:
            raise InvalidPose("cdr", f"{self.msgtype}: {what} holds {n} items, more than {_MAX_ITEMS}")
        return n

    def string(self, what: str) -> str:
        n = self.u32()
        if n == 0 or self.off + n > len(self.body):
            raise InvalidPose("cdr", f"{self.msgtype}: {what} length {n} does not fit the message")
        raw = bytes(self.body[self.off : self.off + n - 1])
        self.off += n
        return raw.decode("utf-8", errors="replace")

    def stamp(self) -> int:
        sec, nsec = self._take("iI", 4)
        if nsec >= 1_000_000_000:
            raise InvalidPose("cdr", f"{self.msgtype}: stamp.nanosec {nsec} is not below 1e9")
        return sec * 1_000_000_000 + nsec

    def header(self) -> tuple[int, str]:
        return self.stamp(), self.string("header.frame_id")

    def pose(self) -> tuple[list, list]:
        """geometry_msgs/Pose (and Transform: Vector3 then Quaternion, the same bytes) as p, q wxyz."""
        px, py, pz, qx, qy, qz, qw = self._take("7d", 8)
        return [px, py, pz], [qw, qx, qy, qz]

    def skip(self, fmt: str, align: int) -> None:
        self._take(fmt, align)


def decode_tf_message(payload: bytes, parent: str | None = None) -> list:
    """tf2_msgs/TFMessage: one entry per transform, named by its child frame (only those of parent, if given)."""
    r = _Reader(payload, TF_MESSAGE)
    out = []
    for _ in range(r.count("transforms")):
        t, frame = r.header()
        child = r.string("child_frame_id")
        p, q = r.pose()
        if parent is None or frame.strip("/") == parent.strip("/"):
            out.append((child, t, p, q))
    return out


def decode_named_pose_array(payload: bytes) -> list:
    """motion_capture_tracking_interfaces/NamedPoseArray: every body at the header's stamp."""
    r = _Reader(payload, NAMED_POSE_ARRAY)
    t, _ = r.header()
    out = []
    for _ in range(r.count("poses")):
        name = r.string("name")
        p, q = r.pose()
        out.append((name, t, p, q))
    return out


def decode_rigid_bodies(payload: bytes) -> list:
    """mocap4r2_msgs/RigidBodies: every rigid body at the header's stamp (markers read past)."""
    r = _Reader(payload, RIGID_BODIES)
    t, _ = r.header()
    r.u32()  # frame_number
    out = []
    for _ in range(r.count("rigidbodies")):
        name = r.string("rigid_body_name")
        for _ in range(r.count("markers")):
            r.skip("b", 1)  # id_type
            r.skip("i", 4)  # marker_index
            r.string("marker_name")
            r.skip("3d", 8)  # translation
        p, q = r.pose()
        out.append((name, t, p, q))
    return out


def decode_odometry(payload: bytes) -> tuple[int, str, list, list]:
    """nav_msgs/Odometry: (stamp, child_frame_id, p, q wxyz) of its pose; the twist is not read."""
    r = _Reader(payload, ODOMETRY)
    t, _ = r.header()
    child = r.string("child_frame_id")
    p, q = r.pose()
    r.skip("36d", 8)  # pose covariance
    r.skip("42d", 8)  # the twist and its covariance: read past, but a truncated message is refused
    return t, child, p, q
