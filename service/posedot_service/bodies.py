"""What the service holds per body: its track, the frame layouts that map to it, its name bytes."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

import posedot


@dataclass
class Track:
    """Everything the service holds for one body."""

    name: str
    slot: int  # its row in the engines' state
    imu: posedot.VirtualImu | None
    publisher: object
    tail: bytes  # the msgpack "body" entry that ends each of its state messages
    ns: bool | None = None  # time type, fixed by its first pose
    rejected: dict = field(default_factory=lambda: defaultdict(int))
    ros: dict = field(default_factory=dict)  # ROS 2 message type -> [publisher, token, gid, sequence]


@dataclass
class FrameLayout:
    """What the body list of a frame maps to. Frames repeat their bodies, so this is cached."""

    slots: np.ndarray  # slots of the bodies estimated here, in frame order
    keep: np.ndarray | None  # their indices in the frame (None: all of them)
    counted: np.ndarray  # slots of every tracked body in the frame (received)
    ignored: int  # bodies outside the allow-list
    refused: int  # new bodies past max_bodies
    mismatched: list  # tracks whose time type is not the frame's


class SlotBytes:
    """Each body slot's name (msgpack str) and state tail ("body": name), in one array for fastwire."""

    def __init__(self, slots: int):
        self.table = np.empty(0, np.uint8)
        self.name_at = np.zeros((slots, 2), np.int64)  # (start, length) in table
        self.tail_at = np.zeros((slots, 2), np.int64)

    def add(self, slot: int, name: bytes, tail: bytes) -> None:
        start = len(self.table)
        self.table = np.concatenate([self.table, np.frombuffer(name + tail, np.uint8)])
        self.name_at[slot] = (start, len(name))
        self.tail_at[slot] = (start + len(name), len(tail))
