"""ROS 1 and ROS 2 bags through rosbags: PoseStamped, TransformStamped or tf topics.

rosbags is an optional dependency: pip install 'posedot[bags]'.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .table import CsvError, PoseTable, Spec, finish

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage")


def is_bag(path) -> bool:
    p = Path(path)
    return p.suffix == ".bag" or (p.is_dir() and (p / "metadata.yaml").exists()) or p.suffix in (".mcap", ".db3")


def read_bag(path, topic: str | None, frame: str | None = None) -> PoseTable:
    """The poses of one topic of a bag (header stamps as int ns); tf needs frame (the child frame id)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise CsvError(path, "reading bags needs rosbags: pip install 'posedot[bags]'") from None
    p = Path(path)
    if p.suffix in (".mcap", ".db3"):
        p = p.parent  # a rosbag2 recording is its directory
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own error types per format
        raise CsvError(path, f"not a readable ROS 1 or ROS 2 bag ({type(exc).__name__}: {exc})") from None
    try:
        usable = {c.topic: c.msgtype for c in reader.connections if c.msgtype in POSE_TYPES}
        if topic is None or topic not in usable:
            listing = ", ".join(f"{t} ({m.split('/')[-1]})" for t, m in sorted(usable.items())) or "none"
            what = "say which with --topic" if topic is None else f"topic {topic!r} is not one of them"
            raise CsvError(path, f"pose topics in this bag: {listing}; {what}")
        conns = [c for c in reader.connections if c.topic == topic]
        stamps: list[int] = []
        poses: list[list[float]] = []
        frames: set[str] = set()
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # noqa: BLE001
                raise CsvError(path, f"{topic}: record {k} cannot be decoded as {conn.msgtype} ({exc})") from None
            for header, pos, rot, child in _poses_of(msg, conn.msgtype):
                if child is not None:
                    frames.add(child)
                    if child != frame:
                        continue
                stamps.append(header.stamp.sec * 1_000_000_000 + header.stamp.nanosec)
                poses.append([pos.x, pos.y, pos.z, rot.w, rot.x, rot.y, rot.z])
    finally:
        reader.close()
    if usable[topic] == "tf2_msgs/msg/TFMessage" and not stamps:
        raise CsvError(path, f"{topic}: no transforms to child frame {frame!r}; child frames: {', '.join(sorted(frames)) or 'none'} (say --frame)")
    order = np.argsort(np.array(stamps, dtype=np.int64), kind="stable") if stamps else np.zeros(0, int)
    stamps = [stamps[i] for i in order]
    poses = [poses[i] for i in order]
    n = len(stamps)
    spec = Spec("t_ns", 0, [], ["px", "py", "pz", "qw", "qx", "qy", "qz"], [], [], 0)
    lines = list(range(n))  # "line" k is the k-th message, in stamp order
    return finish(path, spec, [str(s) for s in stamps], stamps, poses, [True] * n, [[] for _ in range(n)], {}, lines, "skip")


def _poses_of(msg, msgtype: str):
    if msgtype == "geometry_msgs/msg/PoseStamped":
        yield msg.header, msg.pose.position, msg.pose.orientation, None
    elif msgtype == "geometry_msgs/msg/TransformStamped":
        yield msg.header, msg.transform.translation, msg.transform.rotation, None
    else:
        for tr in msg.transforms:
            yield tr.header, tr.transform.translation, tr.transform.rotation, tr.child_frame_id
