"""Instances of one prefix share the bodies: each body's states are published, and its queries answered, by one owner.

Every instance takes every pose and estimates every body, so that it holds the window
state and history of any body it may have to take over. The owner of a body is the
member with the highest rendezvous hash of (member, body); the members are the
instances holding a token `<prefix>/@group/<id>/<instance>`, where the id stands for
what they must share (the input and the estimator's settings), declared `join_after`
seconds after the instance is warm (its windows have filled by then).

- A member that leaves or dies (its token goes): its bodies' new owners publish from
  their next cycle. Nothing is published twice; what the old owner had not put by
  then is missing (about the time zenoh takes to drop the token: a closed link at once,
  a silent one after its lease).
- A member that joins takes its bodies over at a state: the old owner stops before the
  first state it has not yet made (at time t, numbered seq) and tells the new owner
  `{body, mode, t, seq}` on `<prefix>/@group/<id>/handover/<new owner>`. The new owner
  renumbers its history of the body to agree, publishes its states from t on, and goes
  on: no state twice, none missing. Without word within `handover_timeout`, it takes
  the body over anyway.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections import deque

import msgpack
import numpy as np
import zenoh

log = logging.getLogger("posedot.service")


def group_id(settings) -> str:
    """What instances must share to share bodies: the same input, and the same estimates of it."""
    i, e = settings.input, settings.estimator
    parts = [i.key, i.frame_key, sorted(i.bodies), e.window, e.window_samples, sorted(e.modes)]
    if e.method != "window":  # the window method's ids stay as they were, so a rolling upgrade keeps its group
        parts += [e.method, e.lag, e.smoothing, e.max_gap, e.min_samples]
        if e.max_lag is not None:  # (ids of smoother groups that do not set it stay as they were)
            parts.append(e.max_lag)
    same = json.dumps(parts, default=str)
    return hashlib.blake2b(same.encode(), digest_size=6).hexdigest()


def rendezvous_owner(members, body: str) -> str | None:
    """The member with the highest hash of (member, body): the same answer on every instance."""
    best, owner = -1, None
    for m in members:
        h = int.from_bytes(hashlib.blake2b(f"{m}\0{body}".encode(), digest_size=8).digest(), "big")
        if h > best or (h == best and m > owner):
            best, owner = h, m
    return owner


class Group:
    """This instance's view of its group; the worker calls poll() each cycle and allowed() before each publish."""

    def __init__(self, settings, session: zenoh.Session, bodies, counters):
        g = settings.group
        self.enabled = g.share
        self.me = settings.instance
        self.prefix = settings.output.prefix
        self.key = f"{self.prefix}/@group/{group_id(settings)}"  # <key>/<member> tokens, <key>/handover/<member>
        self.handover_timeout = g.handover_timeout
        self.session, self.bodies, self.counters = session, bodies, counters
        self.modes = list(settings.estimator.modes)
        self.members: set[str] = set()
        self.joined = False
        self._events: deque = deque()  # ("put" | "delete", member) and ("handover", message), from zenoh's threads
        self._owner: list = []  # per slot: its owner's name (None: not yet computed)
        self._owned = {m: np.zeros(0, bool) for m in self.modes}  # per mode and slot: this instance puts its states
        self._outgoing: dict = {}  # (slot, mode) -> new owner: stop at the next state, then tell it
        self._waiting: dict = {}  # (slot, mode) -> (deadline (monotonic), old owner): owned, waiting for its word
        self._new: list = []  # slots of bodies tracked since the last poll
        self._incoming: dict = {}  # (slot, mode) -> (t, seq) told, applied once this instance has made state t
        self.from_t: dict = {}  # (slot, mode) -> the first t this instance may put
        self.stats = {"handovers_out": 0, "handovers_in": 0, "takeovers": 0, "timeouts": 0}
        self._declared: list = []
        self._token = None

    # -- zenoh --------------------------------------------------------------------------
    def declare(self) -> None:
        if not self.enabled:
            return
        z = self.session
        self._declared.append(z.liveliness().declare_subscriber(f"{self.key}/*", self._on_token, history=True))
        self._declared.append(z.declare_subscriber(f"{self.key}/handover/{self.me}", self._on_handover))

    def discover(self, timeout: float = 2.0) -> None:
        """The members now, asked before the worker takes input: the subscriber's history of tokens comes when it
        comes, and until it has, an instance would think itself alone and publish every body."""
        if not self.enabled:
            return
        for reply in self.session.liveliness().get(f"{self.key}/*", timeout=timeout):
            if reply.ok is not None:
                self._events.append(("put", str(reply.ok.key_expr).rsplit("/", 1)[-1]))

    def join(self) -> None:
        if self.enabled and self._token is None:
            self._token = self.session.liveliness().declare_token(f"{self.key}/{self.me}")

    def leave(self) -> None:
        token, self._token = self._token, None
        if token is not None:
            token.undeclare()
        for d in self._declared:
            d.undeclare()
        self._declared.clear()

    def _on_token(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self._events.append(("delete" if sample.kind == zenoh.SampleKind.DELETE else "put", name))

    def _on_handover(self, sample) -> None:
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes())
            if isinstance(msg, dict) and {"body", "mode", "t", "seq"} <= msg.keys():
                self._events.append(("handover", msg))
                return
        except Exception:  # noqa: BLE001 - a stray message on the handover key changes nothing
            pass
        self.counters["malformed_handover"] += 1

    # -- the worker's side (under the service's lock) --------------------------------------
    def owner(self, slot: int) -> str | None:
        return self._owner[slot] if slot < len(self._owner) else None

    def answers(self, body: str) -> bool:
        """Queries of this body are this instance's to answer."""
        if not self.enabled:
            return True
        track = self.bodies.tracks.get(body)
        return track is not None and self.owner(track.slot) == self.me

    def pending(self) -> bool:
        """Something for poll() to do, input or not."""
        return bool(self._events or self._waiting or self._incoming or self._new)

    def poll(self, republish) -> None:
        """Membership changes and handover messages, applied; republish(slot, mode, t) puts a body's states from t on."""
        if not self.enabled:
            return
        self._assign_new()
        while self._events:
            kind, what = self._events.popleft()
            if kind == "handover":
                self._told(what)
                continue
            if kind == "delete" and what == self.me:  # leaving (stop): the bodies stay for the last flush
                continue
            before = set(self.members)
            (self.members.add if kind == "put" else self.members.discard)(what)
            if what == self.me and kind == "put":
                self.joined = True
            if self.members != before:
                self._reassign(joined=what if kind == "put" else None, left=what if kind == "delete" else None)
        now = time.monotonic()
        for key, (deadline, _) in list(self._waiting.items()):
            if now > deadline:
                del self._waiting[key]
                self.stats["timeouts"] += 1
                self._own(*key, True)
        for key, (t, seq) in list(self._incoming.items()):
            if republish(key[0], key[1], t, seq):
                del self._incoming[key]
                self.stats["handovers_in"] += 1
                self.from_t[key] = t
                self._own(*key, True)

    def _candidates(self) -> set:
        """Whom the hash chooses among: the members, or this instance while it is alone."""
        return self.members if self.members - {self.me} or self.joined else {self.me}

    def new_body(self, slot: int) -> None:
        """A body got this slot (a new one, or one an evicted body left): its owner is computed at the next poll."""
        self.forget(slot)
        self._new.append(slot)

    def forget(self, slot: int) -> None:
        """The slot's body was evicted: nothing pending for it."""
        if slot < len(self._owner):
            self._owner[slot] = None
        for mode in self.modes:
            self._own(slot, mode, False)
            for table in (self._outgoing, self._waiting, self._incoming, self.from_t):
                table.pop((slot, mode), None)

    def _assign_new(self) -> None:
        """New bodies: owned as the hash says, with no handover (nobody has published them yet)."""
        while self._new:
            slot = self._new.pop()
            if len(self._owner) <= slot:
                self._owner.extend([None] * (slot + 1 - len(self._owner)))
            self._assign(slot)

    def _assign(self, slot: int) -> None:
        track = self.bodies.by_slot[slot]
        owner = rendezvous_owner(self._candidates(), track.name) if track is not None else None
        self._owner[slot] = owner
        for mode in self.modes:
            self._own(slot, mode, owner == self.me)

    def _reassign(self, joined: str | None, left: str | None) -> None:
        for slot, track in enumerate(self.bodies.by_slot):
            if track is None or slot >= len(self._owner) or self._owner[slot] is None:
                continue
            old, new = self._owner[slot], rendezvous_owner(self._candidates(), track.name)
            self._owner[slot] = new
            if old == new:
                continue
            for mode in self.modes:
                key = (slot, mode)
                if old == self.me:  # given away: to a joiner, at its next state; else (a member came back) at once
                    if new == joined and new != self.me:
                        self._outgoing[key] = new
                    else:
                        self._own(slot, mode, False)
                elif new == self.me:
                    self._outgoing.pop(key, None)  # a joiner that left before its handover: the body stays here
                    if old is not None and old != left and old in self.members:
                        self._waiting[key] = (time.monotonic() + self.handover_timeout, old)  # the old owner says when
                    else:
                        self.stats["takeovers"] += 1
                        self._own(slot, mode, True)
                else:
                    self._own(slot, mode, False)
                    self._waiting.pop(key, None)
        if left is not None:  # bodies waiting for word from one that is gone: theirs now
            for key, (_, old) in list(self._waiting.items()):
                if old == left:
                    del self._waiting[key]
                    self.stats["takeovers"] += 1
                    self._own(*key, True)

    def _own(self, slot: int, mode: str, yes: bool) -> None:
        owned = self._owned[mode]
        if slot >= len(owned):
            owned = self._owned[mode] = np.concatenate([owned, np.zeros(max(64, slot + 1 - len(owned)), bool)])
        owned[slot] = yes

    def _told(self, msg: dict) -> None:
        track = self.bodies.tracks.get(msg["body"]) if isinstance(msg["body"], str) else None
        key = (track.slot, msg["mode"]) if track is not None else None
        if key is None or key not in self._waiting:
            self.counters["unexpected_handover"] += 1
            return
        del self._waiting[key]
        self._incoming[key] = (msg["t"], int(msg["seq"]))

    def allowed(self, mode: str, slots: np.ndarray, t: np.ndarray, seq: np.ndarray) -> np.ndarray | None:
        """Which of these states this instance puts (None: all of them); sends the handovers they complete."""
        if not self.enabled:
            return None
        self._assign_new()  # a body tracked in this cycle: its first states go out in it
        owned = self._owned[mode]
        if len(owned) < len(self.bodies):
            owned = self._owned[mode] = np.concatenate([owned, np.zeros(len(self.bodies) - len(owned), bool)])
        mask = owned[slots]
        for key in [k for k in self._outgoing if k[1] == mode]:
            hit = np.flatnonzero(slots == key[0])
            if len(hit):  # the body's first state not put: its new owner takes over from it
                self._send(key, t[hit[0]], seq[hit[0]])
                mask[hit] = False
        for key, first in list(self.from_t.items()):
            if key[1] == mode:
                hit = slots == key[0]
                later = t[hit] >= first
                mask[hit] &= later
                if later.any():  # states only go forward from here: the bound is no longer needed
                    del self.from_t[key]
        return None if mask.all() else mask

    def _send(self, key, t, seq) -> None:
        new = self._outgoing.pop(key)
        slot, mode = key
        self._own(slot, mode, False)
        msg = {"body": self.bodies.by_slot[slot].name, "mode": mode, "t": t.item(), "seq": int(seq), "from": self.me}
        self.session.put(f"{self.key}/handover/{new}", msgpack.packb(msg), congestion_control=zenoh.CongestionControl.BLOCK)
        self.stats["handovers_out"] += 1

    def status(self) -> dict:
        return {"share": self.enabled, "key": self.key, "members": sorted(self.members), "joined": self.joined, **self.stats,
                "waiting": len(self._waiting) + len(self._incoming)}
