"""The state publishers: each body's key and the frame key, and whether anyone subscribes to them."""

from __future__ import annotations

import time

import numpy as np
import zenoh

import posedot

from . import advanced, wire
from .bodies import Bodies, Track

_MSGPACK = zenoh.Encoding(wire.MSGPACK)
# A new publisher's matching status can read False until zenoh has exchanged interests
# with the network (about one round trip to the router): it is
# taken as matched until it first reads True, or for this long.
MATCH_GRACE = 0.5
MATCH_POLL = 0.1  # seconds between reads of the matching status (about a new subscriber's delay)
MATCH_BATCH = 32  # matching statuses read per worker cycle


def _no_put(*_args, **_kw) -> None:
    """The put of a free slot (its body was evicted): nothing is published for it."""


class StateOutputs:
    """Puts each estimate on its body's key (if subscribed) and in its frame's message (if any).

    No subscriber, no put: estimates of frames then cost only the frame message.
    """

    def __init__(self, settings, session: zenoh.Session, bodies: Bodies, stamp: bool):
        self.settings = settings
        self.session = session
        self.bodies = bodies
        self._stamp = stamp  # each put gets a timestamp here (the session does not stamp)
        cap = settings.history.max_bodies
        self.prefix = settings.output.prefix
        self._puts: list = []  # each slot's publisher.put, bound once: called per estimate
        self.matched = np.zeros(cap, bool)  # someone subscribes to the body's own state key
        self._grace: dict = {}  # slot (None: the frame publisher) -> until when it counts as matched
        self.next_match_poll = 0.0
        self._match_cursor = 0  # the next track whose matching status to read
        self.frame_pub = None
        self._frame_matched = False

    def congestion(self):
        return zenoh.CongestionControl.BLOCK if self.settings.output.congestion_control == "block" else zenoh.CongestionControl.DROP

    def declare_frames(self) -> None:
        frame_key = self.settings.output.frame_key.replace("{prefix}", self.prefix)
        if frame_key:
            self.frame_pub = self.session.declare_publisher(frame_key, encoding=_MSGPACK, congestion_control=self.congestion())
            self._frame_matched = True
            self._grace[None] = time.monotonic() + MATCH_GRACE

    def add_body(self, track: Track) -> None:
        key, o = f"{self.prefix}/{track.name}/state", self.settings.output
        pub = advanced.publisher(self.session, key, o.advanced, o.advanced_cache, o.advanced_heartbeat, encoding=_MSGPACK,
                                 congestion_control=self.congestion())
        if not o.advanced:
            self._grace[track.slot] = time.monotonic() + MATCH_GRACE
        track.publisher = pub
        self.matched[track.slot] = True
        if track.slot < len(self._puts):  # a slot freed by an evicted body
            self._puts[track.slot] = pub.put
        else:
            self._puts.append(pub.put)

    def remove_body(self, track: Track) -> None:
        track.publisher.undeclare()
        self.matched[track.slot] = False
        self._grace.pop(track.slot, None)
        self._puts[track.slot] = _no_put

    def undeclare(self) -> None:
        if self.frame_pub is not None:
            self.frame_pub.undeclare()
        for track in self.bodies.live():
            track.publisher.undeclare()

    def poll_matching(self, now: float) -> None:
        """Reads whether anyone subscribes to the next few state keys (zenoh's matching status, ~1 µs a key).

        On the worker, a few keys a cycle: on another thread each read can give up
        the GIL, and taking it back makes the busy worker wait. Polled, not listened
        to: a matching listener costs ~0.2 ms to declare, a stall when many bodies appear at once.
        """
        if now < self.next_match_poll:
            return
        tracks = self.bodies.by_slot
        start = self._match_cursor
        end = min(len(tracks), start + MATCH_BATCH)
        for track in tracks[start:end]:
            if track is None or self.settings.output.advanced:  # a free slot; an advanced publisher always puts
                continue
            matching = track.publisher.matching_status.matching
            if not self._in_grace(track.slot, matching, now):
                self.matched[track.slot] = matching
        if end < len(tracks):
            self._match_cursor = end
            return
        self._match_cursor = 0
        self.next_match_poll = now + MATCH_POLL
        if self.frame_pub is not None:
            matching = self.frame_pub.matching_status.matching
            if not self._in_grace(None, matching, now):
                self._frame_matched = matching

    def _in_grace(self, slot, matching: bool, now: float) -> bool:
        """Whether a publisher still counts as matched whatever its status (which turned True ends it)."""
        until = self._grace.get(slot)
        if until is None:
            return False
        if matching or now >= until:
            del self._grace[slot]
            return False
        return True

    def publish(self, mode: str, slots: np.ndarray, est: posedot.Estimates, seq: np.ndarray, allowed=None) -> bool:
        """The puts of one engine push (seq: each estimate's, see Bodies.sequence; allowed: which this instance puts,
        None for all); counts what went out per body. Whether anything was put."""
        bodies = self.bodies
        own = self.matched[slots]
        framed = bodies.framed[slots] & self._frame_matched
        if allowed is not None:
            own &= allowed
            framed &= allowed
        sent = own | framed
        if not sent.any():
            return False
        parts, part = self._messages(est, slots, seq, np.flatnonzero(sent))
        stamp = self.session.new_timestamp if self._stamp else None
        mine = np.flatnonzero(own)
        if len(mine):
            self._put_own(parts, part, slots, mine, stamp)
        if framed.any():
            self._publish_frames(mode, est, np.flatnonzero(framed), parts, part, stamp)
        bodies.published += np.bincount(slots[sent], minlength=len(bodies.published))
        return True

    def _put_own(self, parts, part, slots, mine, stamp) -> None:
        flats = [flat.tobytes() for flat, _ in parts]  # bytes slices: plain copies, no numpy per message
        which, slot_of = part[mine].tolist(), slots[mine].tolist()
        if len(parts) == 1:
            bounds = parts[0][1][mine, 1:3]
        else:
            bounds = np.array([parts[w][1][i, 1:3] for w, i in zip(which, mine.tolist())])
        puts = self._puts
        if stamp is None and len(flats) == 1:  # the usual cycle
            flat = flats[0]
            for b, (a, z) in zip(slot_of, bounds.tolist()):
                puts[b](flat[a:z])
        else:  # messages in several layouts (virtual IMUs), or stamped here
            for w, b, (a, z) in zip(which, slot_of, bounds.tolist()):
                if stamp is None:
                    puts[b](flats[w][a:z])
                else:
                    puts[b](flats[w][a:z], timestamp=stamp())

    def _messages(self, est, slots, seq, rows: np.ndarray):
        """rows' frame entries and messages: ([(flat, at)] per layout, see fastpack.pack_messages; part).

        Rows are packed in time order, so that a frame's entries are adjacent;
        part[row] says which (flat, at) holds the row.
        """
        bodies = self.bodies
        b = bodies.bytes
        part = np.zeros(len(est), np.int64)
        if not bodies.any_imu:  # one layout for all
            if len(rows) == len(est) and len(est) > 1 and (est.t[1:] >= est.t[:-1]).all():
                return [wire.pack_state_messages(est, rows, slots, b.table, b.name_at, b.tail_at, seq=seq)], part
        with_imu = bodies.has_imu[slots[rows]]
        by_time = lambda idx: idx[np.argsort(est.t[idx], kind="stable")]  # noqa: E731
        out = []
        plain = rows[~with_imu]
        if len(plain):
            out.append(wire.pack_state_messages(est, by_time(plain), slots, b.table, b.name_at, b.tail_at, seq=seq))
        for slot in np.unique(slots[rows[with_imu]]).tolist():
            idx = rows[with_imu][slots[rows[with_imu]] == slot]
            sub = est.take(idx)
            flat, at = wire.pack_state_messages(sub, np.arange(len(idx)), slots[idx], b.table, b.name_at, b.tail_at,
                                                bodies.by_slot[slot].imu.measure(sub), seq[idx])
            full = np.full((len(est), 3), -1, np.int64)
            full[idx] = at
            part[idx] = len(out)
            out.append((flat, full))
        return out, part

    def _publish_frames(self, mode: str, est, rows: np.ndarray, parts: list, part: np.ndarray, stamp) -> None:
        """One frame state message per time among rows: the bodies a frame brought, estimated together."""
        def entry(r):  # row r's name and message, in whichever packed part holds it
            flat, at = parts[part[r]]
            return flat[at[r, 0] : at[r, 2]].tobytes()

        t = est.t[rows]
        order = np.argsort(t, kind="stable")
        rows, t = rows[order], t[order]
        cuts = np.flatnonzero(t[1:] != t[:-1]) + 1
        for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(rows)]):
            head = wire.frame_head(t[a].item(), mode, b - a)
            group = rows[a:b]
            flat, at = parts[part[group[0]]]
            if (part[group] == part[group[0]]).all() and (at[group[1:], 0] == at[group[:-1], 2]).all():
                msg = head + flat[at[group[0], 0] : at[group[-1], 2]].tobytes()  # adjacent: one slice
            else:  # bodies with a virtual IMU have their own layout
                msg = head + b"".join(entry(r) for r in group.tolist())
            if stamp is None:
                self.frame_pub.put(msg)
            else:
                self.frame_pub.put(msg, timestamp=stamp())
