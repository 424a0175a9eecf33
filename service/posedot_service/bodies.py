"""What the service holds per body: its track, the frame layouts that map to it, its name bytes."""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from numba import njit

import posedot

from .fastwire import split_names
from .wire import body_entry, name_bytes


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
    ros_subscriptions: list = field(default_factory=list)  # liveliness tokens of its ROS 2 pose topics' subscriptions


@dataclass
class FrameLayout:
    """What the body list of a frame maps to. Frames repeat their bodies, so this is cached."""

    slots: np.ndarray  # slots of the bodies estimated here, in frame order
    keep: np.ndarray | None  # their indices in the frame (None: all of them)
    counted: np.ndarray  # slots of every tracked body in the frame (received)
    ignored: int  # bodies outside the allow-list
    refused: int  # new bodies past max_bodies
    invalid: int  # names that cannot be a key chunk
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


_NOT_IN_NAMES = frozenset("*$?#/")


def name_problem(name, max_length: int) -> str | None:
    """Why a body name cannot be one key chunk of posedot's keys (None: it can)."""
    if not isinstance(name, str) or not name:
        return "is empty" if name == "" else f"is not a string ({type(name).__name__})"
    if len(name) > max_length:
        return f"is {len(name)} characters long, over the limit of {max_length}"
    bad = _NOT_IN_NAMES.intersection(name)
    if bad:
        return f"holds {' '.join(sorted(bad))}, which key expressions reserve"
    if not name.isprintable():
        return "holds a control character"
    return None


@njit(cache=True)
def number_per_slot(slots, counter, out):
    """out[i]: how many of slots[i]'s estimates came before (counter, updated in place)."""
    for i in range(len(slots)):
        out[i] = counter[slots[i]]
        counter[slots[i]] += 1


@njit(cache=True)
def count_seq_gaps(slots, seq, last, gaps, restarts):
    """Input sequence numbers in arrival order: each jump past last + 1 adds its missing count to gaps[slot]; a number
    at or below the last is a restart (a bridge started over). seq -1: none sent."""
    for i in range(len(slots)):
        s, q = slots[i], seq[i]
        if q < 0:
            continue
        if last[s] >= 0:
            if q > last[s] + 1:
                gaps[s] += q - last[s] - 1
            elif q <= last[s]:
                restarts[s] += 1
        last[s] = q


class Bodies:
    """Every body's track and per-slot statistics, in arrays: a frame updates all its bodies at once.

    A body gets a slot on its first sample, unless refused (outside the allow-list, or past
    max_bodies: counted per sample, logged per reason only, so random keys grow no state).
    `on_new(track)` declares what the body's outputs need.
    """

    def __init__(self, settings, counters, log, on_new):
        # tracks are only ever added (a slot is its index), and read by other threads under the service's lock
        self.settings = settings
        self.counters = counters
        self._log = log
        self._on_new = on_new
        cap = settings.history.max_bodies
        self.tracks: dict[str, Track] = {}
        self.by_slot: list[Track | None] = []  # None: a free slot (its body was evicted)
        self._free: list[int] = []
        self.last_seen = np.zeros(cap)  # wall time of each body's last sample
        self.key_slot: dict = {}  # input key -> slot, for bodies tracked (refused keys are not kept)
        self.received = np.zeros(cap, np.int64)
        self.estimated = np.zeros(cap, np.int64)
        self.published = np.zeros(cap, np.int64)  # estimates put, on the body's key or in a frame message
        self.input_seq = np.full(cap, -1, np.int64)  # the last sequence number its bridge sent (-1: none yet)
        self.input_gaps = np.zeros(cap, np.int64)  # poses missing by those numbers: lost on the way in
        self.input_restarts = np.zeros(cap, np.int64)  # numbers that went back: the bridge started over
        self._next_seq = {mode: np.zeros(cap, np.int64) for mode in settings.estimator.modes}  # per mode: each body's next state's seq
        self.queued_at = np.zeros(cap)  # arrival (wall time) of the body's last sample in this cycle
        self.latency_ms = np.full(cap, np.nan)  # of that sample, arrival to put
        self._rate_t0 = np.zeros(cap)
        self._rate_count = np.zeros(cap, np.int64)
        self.rate_hz = np.zeros(cap)
        self.slot_ns = np.full(cap, -1, np.int8)  # the body's time type: 1 int ns, 0 float s, -1 not yet known
        self.framed = np.zeros(cap, bool)  # it came in frames: its estimates go out in frame messages too
        self.has_imu = np.zeros(cap, bool)
        self.any_imu = False
        self.bytes = SlotBytes(cap)
        self.allow = set(settings.input.bodies)
        self._frame_layouts: dict = {}

    def __len__(self) -> int:
        """Slots in use or freed: the engines' width."""
        return len(self.by_slot)

    def live(self) -> list[Track]:
        return [t for t in self.by_slot if t is not None]

    def sequence(self, mode: str, slots: np.ndarray) -> np.ndarray:
        """Each estimate's seq: per body and mode, 0, 1, 2, ... in the order made (slots in time order per body)."""
        seq = np.empty(len(slots), np.int64)
        number_per_slot(np.asarray(slots, np.int64), self._next_seq[mode], seq)
        return seq

    def note_input_seq(self, slots, seq) -> None:
        """Sequence numbers sent with poses (-1: none), in arrival order: missing ones counted per body."""
        seq = np.asarray(seq, np.int64)
        if len(seq) and seq.max() >= 0:
            count_seq_gaps(np.asarray(slots, np.int64), seq, self.input_seq, self.input_gaps, self.input_restarts)

    def continue_sequence(self, mode: str, slot: int, next_seq: int) -> None:
        """The body's next seq in mode, after a history read back from disk."""
        self._next_seq[mode][slot] = max(self._next_seq[mode][slot], next_seq)

    def shift_sequence(self, mode: str, slot: int, shift: int) -> None:
        """The body's numbering in mode moved by shift: a handover continues its old owner's."""
        self._next_seq[mode][slot] += shift

    def idle(self, now: float, timeout: float) -> list[Track]:
        n = len(self.by_slot)
        return [self.by_slot[s] for s in np.flatnonzero(self.last_seen[:n] < now - timeout).tolist() if self.by_slot[s] is not None]

    def evict(self, track: Track) -> None:
        """Forget a body: its name, statistics and frame layouts; its slot serves the next new body."""
        slot = track.slot
        del self.tracks[track.name]
        self.by_slot[slot] = None
        self._free.append(slot)
        for key in [k for k, s in self.key_slot.items() if s == slot]:
            del self.key_slot[key]
        self._frame_layouts.clear()
        for a in (self.received, self.estimated, self.published, self.queued_at, self._rate_count, self.rate_hz, self.last_seen,
                  self.input_gaps, self.input_restarts, *self._next_seq.values()):
            a[slot] = 0
        self.input_seq[slot] = -1
        self.latency_ms[slot] = np.nan
        self.slot_ns[slot] = -1
        self.framed[slot] = self.has_imu[slot] = False
        self.any_imu = any(t.imu is not None for t in self.tracks.values())

    def track(self, body: str, count: bool = True) -> Track | None:
        """The body's track, made on its first sample; None (counted, unless not count) if it is refused."""
        track = self.tracks.get(body)
        if track is not None:
            return track
        problem = name_problem(body, self.settings.input.max_name_length)
        if problem is not None:
            self.counters["invalid_body_name"] += count
            self._log.warning("bodies", "invalid_body_name", f"body name {body!r} refused: it {problem}")
            return None
        if self.allow and body not in self.allow:
            self.counters["ignored_body_samples"] += count
            return None
        s = self.settings
        if len(self.tracks) >= s.history.max_bodies:
            self.counters["rejected_body_samples"] += count
            self._log.warning("bodies", "max_bodies", f"new body {body!r} rejected: max_bodies={s.history.max_bodies} reached")
            return None
        imu_cfg = s.imu.get(body, s.imu.get("*"))
        imu = posedot.VirtualImu(imu_cfg.lever_arm, imu_cfg.orientation, imu_cfg.gravity, imu_cfg.time_offset) if imu_cfg else None
        slot = self._free.pop(0) if self._free else len(self.by_slot)
        track = Track(body, slot, imu, None, body_entry(body))
        self._rate_t0[slot] = time.monotonic()
        self.last_seen[slot] = time.time()
        self.has_imu[slot] = imu is not None
        self.any_imu |= imu is not None
        self.bytes.add(slot, name_bytes(body), track.tail)
        self._on_new(track)
        self.tracks[body] = track
        if slot < len(self.by_slot):
            self.by_slot[slot] = track
        else:
            self.by_slot.append(track)
        return track

    def set_time_type(self, track: Track, ns: bool) -> None:
        """Fixes the body's time type, by its first pose (the slot array lets a cycle check all bodies at once)."""
        track.ns = ns
        self.slot_ns[track.slot] = ns

    def same_time_type(self, track: Track, ns: bool, t) -> bool:
        if track.ns is None:
            self.set_time_type(track, ns)
        elif track.ns != ns:
            track.rejected["time_type"] += 1
            unit = "integer nanoseconds (t_ns)" if track.ns else "float seconds (t)"
            self._log.warning(track.name, "time_type", f"timestamp {t!r} is not in {unit}, like the body's first pose")
            return False
        return True

    def frame_layout(self, names_key: bytes, ns: bool) -> FrameLayout | None:
        """What a frame's body list maps to (cached per list and time type); None: for the generic decoder."""
        layout = self._frame_layouts.get((names_key, ns))
        if layout is not None:
            return layout
        names = split_names(names_key)
        if names is None or len(set(names)) != len(names):
            return None  # the generic decoder reports it, or resolves duplicates as msgpack does
        if len(self._frame_layouts) >= 256:  # varying body lists: do not grow
            self._frame_layouts.clear()
        slots, keep, counted, mismatched = [], [], [], []
        ignored = refused = invalid = 0
        for i, name in enumerate(names):
            track = self.track(name, count=False)  # the caller counts every frame's, this one's too
            if track is None:
                if name_problem(name, self.settings.input.max_name_length) is not None:
                    invalid += 1
                elif self.allow and name not in self.allow:
                    ignored += 1
                else:
                    refused += 1
                continue
            self.framed[track.slot] = True
            counted.append(track.slot)
            if track.ns is None:
                self.set_time_type(track, ns)
            if track.ns != ns:
                mismatched.append(track)
            else:
                slots.append(track.slot)
                keep.append(i)
        layout = FrameLayout(
            np.array(slots, np.int64), None if len(keep) == len(names) else np.array(keep, np.int64),
            np.array(counted, np.int64), ignored, refused, invalid, mismatched,
        )
        self._frame_layouts[(names_key, ns)] = layout
        return layout

    def after_cycle(self, now: float, wall: float) -> None:
        """Each body's latency (its last sample of the cycle, to the cycle's last put) and rate (every second)."""
        n = len(self.by_slot)
        queued = self.queued_at[:n]
        done = queued > 0
        self.latency_ms[:n][done] = (wall - queued[done]) * 1e3
        self.last_seen[:n][done] = queued[done]
        queued[:] = 0.0
        due = now - self._rate_t0[:n] >= 1.0
        if due.any():
            idx = np.flatnonzero(due)
            self.rate_hz[idx] = (self.received[idx] - self._rate_count[idx]) / (now - self._rate_t0[idx])
            self._rate_t0[idx] = now
            self._rate_count[idx] = self.received[idx]
