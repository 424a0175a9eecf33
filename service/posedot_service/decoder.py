"""A cycle's input samples decoded into chunks of arrays per time type, in arrival order.

Single-pose msgpack messages are read in one compiled pass (fastwire.parse_poses) and,
when all are of known bodies in their time type, go into the chunks at once; canonical
frames go through fastwire.parse_frame and a cached layout of their body list; anything
else is decoded one by one with the generic codecs, which name what is wrong.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from posedot.errors import InvalidPose
from posedot.recordings.units import NS_PER, POSITION_UNITS
from posedot.validation import TIME_LIMIT, pose_problems, problem_message, to_wxyz

from . import fastwire, ros2, ros2_inputs, wire
from .bodies import Bodies
from .ingest import Columns

log = logging.getLogger("posedot.service")
POSE, FRAME, ROS2_POSE, ROS2_ODOM, ROS2_TF, ROS2_NAMED, ROS2_RIGID = range(7)  # input kinds
_MANY = (FRAME, ROS2_TF, ROS2_NAMED, ROS2_RIGID)  # kinds whose one sample holds many bodies, named inside it
_NO_P = [0.0, 0.0, 0.0]  # placeholders of a dropout's pose
_NO_Q = [1.0, 0.0, 0.0, 0.0]


class Decoder:
    def __init__(self, settings, bodies: Bodies, counters, log):
        self.settings = settings
        self.bodies = bodies
        self.counters = counters
        self._log = log
        self._xyzw = settings.input.quat_order == "xyzw"
        self._p_scale = POSITION_UNITS[settings.input.position_unit]  # to metres
        self._t_scale = NS_PER[settings.input.time_unit] * 1e-9  # float t to seconds
        self._scaled = self._p_scale != 1.0 or self._t_scale != 1.0
        template = settings.input.key
        self._body_chunk = template.split("/").index("{body}")
        self.pose_expr = template.replace("{body}", "*")
        # rmw_zenoh: <domain>/<topic>/<type>/<type hash>, any hash (Humble sends TypeHashNotSupported)
        r = settings.ros2
        self._ros_topics = {ROS2_POSE: (r.pose_topic, ros2.POSE_STAMPED), ROS2_ODOM: (r.odometry_pose_topic, ros2_inputs.ODOMETRY),
                            ROS2_TF: (r.tf_topic, ros2_inputs.TF_MESSAGE), ROS2_NAMED: (r.named_pose_array_topic, ros2_inputs.NAMED_POSE_ARRAY),
                            ROS2_RIGID: (r.rigid_bodies_topic, ros2_inputs.RIGID_BODIES)}
        self._ros_body_chunk = {kind: 1 + topic.strip("/").split("/").index("{body}")
                                for kind, (topic, _) in self._ros_topics.items() if topic and "{body}" in topic}
        self.ros_expr = self._ros_expr(ROS2_POSE)

    def _ros_expr(self, kind: int) -> str:
        topic, msgtype = self._ros_topics[kind]
        return f"{self.settings.ros2.domain}/{topic.strip('/').replace('{body}', '*')}/{ros2.dds_type_name(msgtype)}/*"

    def inputs(self) -> list:
        """(kind, key expression, encoding or None: the sample's own) of each subscription."""
        s = self.settings
        out = [(POSE, self.pose_expr, None)]
        if s.input.frame_key:
            out.append((FRAME, s.input.frame_key, None))
        if s.ros2.enabled:
            out += [(kind, self._ros_expr(kind), "application/cdr") for kind, (topic, _) in self._ros_topics.items() if topic]
        return out

    def decode(self, items: list) -> dict:
        """{False: [...], True: [...]}: per time type, (slots, t, P, Q, valid) arrays in arrival order."""
        chunks: dict = {False: [], True: []}
        jsons = {e for e in {item[3] for item in items} if wire.is_json(e)}  # a cycle has one or two encodings
        plain = [k for k, item in enumerate(items) if item[0] == POSE and item[3] not in jsons]
        parsed = None
        if plain:  # single-pose msgpack messages, read in one compiled pass
            parsed = fastwire.parse_poses([items[k][2] for k in plain])
            if self._xyzw:
                p_Q = to_wxyz(parsed[5], "xyzw")
                p_Q[~parsed[6]] = (1.0, 0.0, 0.0, 0.0)
                parsed = (*parsed[:5], p_Q, *parsed[6:])
            if self._scaled:
                ok, p_ns, p_tf, p_ti, p_P, p_Q, p_valid, p_seq = parsed
                parsed = (ok, p_ns, p_tf * self._t_scale, p_ti, p_P * self._p_scale, p_Q, p_valid, p_seq)
        if not (parsed is not None and len(plain) == len(items) and self._known_poses(items, parsed, chunks)):
            self._decode_each(items, plain, parsed, chunks)
        return chunks

    def _known_poses(self, items, parsed, chunks: dict) -> bool:
        """A cycle of single-pose messages of bodies already seen, in their time type, into chunks at once.

        False (nothing done): something needs the one-by-one path (a new or refused
        body, a message fastwire declined, a time type that differs from the body's).
        """
        ok, p_ns, p_tf, p_ti, p_P, p_Q, p_valid, p_seq = parsed
        if not ok.all():
            return False
        bodies = self.bodies
        key_slot = bodies.key_slot
        try:
            slots = np.fromiter((key_slot[item[1]] for item in items), np.int64, len(items))
        except KeyError:
            return False
        if (bodies.slot_ns[slots] != p_ns).any():
            return False
        n = len(bodies)
        bodies.received[:n] += np.bincount(slots, minlength=n)
        bodies.note_input_seq(slots, p_seq)
        np.maximum.at(bodies.queued_at, slots, [item[4] for item in items])  # a body's latest sample sets it (repeated slots)
        for ns in (False, True):
            rows = p_ns == ns
            if rows.all():
                chunks[ns].append((slots, p_ti if ns else p_tf, p_P, p_Q, p_valid))
            elif rows.any():
                chunks[ns].append((slots[rows], (p_ti if ns else p_tf)[rows], p_P[rows], p_Q[rows], p_valid[rows]))
        return True

    def _decode_each(self, items: list, plain: list, parsed, chunks: dict) -> None:
        """The cycle's samples into chunks one by one (plain[k]: the k-th parsed row's item), in arrival order."""
        cols = {False: Columns(), True: Columns()}  # rows decoded one by one, not yet in chunks
        row_of = dict(zip(plain, range(len(plain))))
        ok = parsed[0] if parsed is not None else None
        for k, item in enumerate(items):
            kind, key, payload, encoding, queued_at = item
            try:
                if kind == FRAME and not wire.is_json(encoding):
                    fast = fastwire.parse_frame(payload)
                    if fast is not None and self._fast_frame(fast, queued_at, chunks, cols):
                        continue
                elif kind == POSE and (j := row_of.get(k)) is not None and ok[j]:
                    self._parsed_pose(key, parsed, j, queued_at, cols)
                    continue
                self._generic(kind, key, payload, encoding, queued_at, cols)
            except Exception as exc:  # noqa: BLE001 - one sample's fault costs that sample, never the worker
                self._internal_error(kind, key, exc)
        for ns in (False, True):
            cols[ns].move_to(chunks[ns], ns)

    def _internal_error(self, kind, key: str, exc: Exception) -> None:
        track = self.bodies.tracks.get(self._body_of(kind, key)) if kind not in _MANY else None
        if track is not None:  # counted once: on its body if it has one, else in the service's counters
            self.bodies.received[track.slot] += 1
            track.rejected["internal_error"] += 1
        else:
            self.counters["internal_error"] += 1
        self._log.warning(key, "internal_error", f"sample refused, {type(exc).__name__} while decoding it: {exc}")
        log.debug("decoding %s failed", key, exc_info=True)

    def _body_of(self, kind, key: str) -> str:
        return key.split("/")[self._body_chunk if kind == POSE else self._ros_body_chunk[kind]]

    def _new_body_refused(self, name, t, p, q, valid) -> bool:
        """A body is made only by a sample that would be accepted: garbage must not take a slot."""
        if name in self.bodies.tracks or not valid:
            return False
        problem = first_pose_problem(t, p, q)
        if problem is None:
            return False
        self.counters["new_body_refused"] += 1
        self._log.warning(str(name), "new_body_refused", f"no body made for {name!r}: its first pose {problem}")
        return True

    def _parsed_pose(self, key, parsed, j, queued_at, cols) -> None:
        _, p_ns, p_tf, p_ti, p_P, p_Q, p_valid, p_seq = parsed
        bodies = self.bodies
        name = self._body_of(POSE, key)
        ns = bool(p_ns[j])
        t = int(p_ti[j]) if ns else float(p_tf[j])
        if self._new_body_refused(name, t, p_P[j], p_Q[j], bool(p_valid[j])):
            return
        track = bodies.track(name)
        if track is None:
            return
        bodies.key_slot[key] = track.slot
        bodies.received[track.slot] += 1
        bodies.note_input_seq([track.slot], p_seq[j : j + 1])
        bodies.queued_at[track.slot] = queued_at
        if bodies.same_time_type(track, ns, t):
            valid = bool(p_valid[j])
            cols[ns].add(track.slot, t, p_P[j] if valid else _NO_P, p_Q[j] if valid else _NO_Q, valid)

    def _generic(self, kind, key, payload, encoding, queued_at, cols) -> None:
        bodies = self.bodies
        body = self._body_of(kind, key) if kind not in _MANY else None
        try:
            entries = self._entries(kind, body, payload, encoding)
        except InvalidPose as exc:
            self._log.warning(key, exc.reason, str(exc))
            track = bodies.tracks.get(body) if body is not None else None  # a malformed sample makes no body
            if track is not None:  # counted once: on its body if it has one, else in the service's counters
                bodies.received[track.slot] += 1
                track.rejected[exc.reason] += 1
            else:
                self.counters["malformed"] += 1
            return
        for name, t, p, qv, valid, seq in entries:
            if self._new_body_refused(name, t, p, qv, valid):
                continue
            track = bodies.track(name)
            if track is None:
                continue
            bodies.received[track.slot] += 1
            bodies.note_input_seq([track.slot], [seq])
            bodies.queued_at[track.slot] = queued_at
            if kind in _MANY:
                bodies.framed[track.slot] = True
            ns = isinstance(t, int)
            if not bodies.same_time_type(track, ns, t):
                continue
            cols[ns].add(track.slot, t, p if valid else _NO_P, qv if valid else _NO_Q, valid)

    def _entries(self, kind, body, payload, encoding) -> list:
        """(body, t, p, q wxyz, valid, seq) of a sample, by the generic codecs; InvalidPose names what is wrong."""
        if kind >= ROS2_POSE:  # ROS 2 in CDR: stamps from the headers (int ns), quaternions made wxyz, SI units
            return self._ros_entries(kind, body, payload)
        obj = wire.loads(payload, encoding)
        if kind == POSE:
            poses = wire.decode_poses(obj)
            entries = [(body, t, p, qv, valid, s) for (t, p, qv, valid), s in zip(poses, wire.input_seq(obj, len(poses)))]
        else:
            t, found = wire.decode_frame(obj)
            entries = [(name, t, p, qv, valid, s) for (name, p, qv, valid), s in zip(found, wire.input_seq(obj, len(found)))]
        if self._xyzw:  # the engines take wxyz
            entries = [(n, t, p, qv if qv is None else to_wxyz(qv, "xyzw"), v, s) for n, t, p, qv, v, s in entries]
        if self._scaled:  # into metres and seconds
            entries = [(n, t if isinstance(t, int) else t * self._t_scale, p if p is None else np.asarray(p, np.float64) * self._p_scale, qv, v, s)
                       for n, t, p, qv, v, s in entries]
        return entries

    def _ros_entries(self, kind, body, payload) -> list:
        if kind == ROS2_POSE:
            t, _, p, qv = ros2.decode_pose_stamped(payload)
            return [(body, t, p, qv, True, -1)]
        if kind == ROS2_ODOM:
            t, _, p, qv = ros2_inputs.decode_odometry(payload)
            return [(body, t, p, qv, True, -1)]
        if kind == ROS2_TF:
            found = ros2_inputs.decode_tf_message(payload, self.settings.ros2.tf_parent)
        elif kind == ROS2_NAMED:
            found = ros2_inputs.decode_named_pose_array(payload)
        else:
            found = ros2_inputs.decode_rigid_bodies(payload)
        return [(name, t, p, qv, True, -1) for name, t, p, qv in found]

    def _fast_frame(self, fast, queued_at: float, chunks: dict, cols: dict) -> bool:
        """A frame read by fastwire into chunks; False (nothing done) to decode it the generic way."""
        t, names_key, P, Q, valid, seq = fast
        ns = isinstance(t, int)
        bodies = self.bodies
        layout = bodies.frame_layout(names_key, ns)
        if layout is None:
            return False
        c = self.counters
        if layout.ignored:
            c["ignored_body_samples"] += layout.ignored
        if layout.invalid:
            c["invalid_body_name"] += layout.invalid
        if layout.refused:
            c["rejected_body_samples"] += layout.refused
            self._log.warning("bodies", "max_bodies", f"frame bodies rejected: max_bodies={self.settings.history.max_bodies} reached")
        for track in layout.mismatched:
            bodies.same_time_type(track, ns, t)
        bodies.received[layout.counted] += 1
        bodies.note_input_seq(layout.counted, np.full(len(layout.counted), seq, np.int64))
        bodies.queued_at[layout.counted] = queued_at
        if len(layout.slots):
            if layout.keep is not None:
                P, Q, valid = P[layout.keep], Q[layout.keep], valid[layout.keep]
            if self._xyzw:
                Q = to_wxyz(Q, "xyzw")
                Q[~valid] = (1.0, 0.0, 0.0, 0.0)
            if self._scaled:
                P = P * self._p_scale
                t = t if ns else t * self._t_scale
            for other in (False, True):  # arrival order is kept across decoders
                cols[other].move_to(chunks[other], other)
            chunks[ns].append((layout.slots, np.full(len(layout.slots), t, dtype=np.int64 if ns else np.float64), P, Q, valid))
        return True


def first_pose_problem(t, p, q) -> str | None:
    """What the estimator would refuse in a pose (None: nothing), checked before a new body is made for it."""
    if isinstance(t, float) and not math.isfinite(t):
        return f"has the time {t}"
    if not -TIME_LIMIT <= t <= TIME_LIMIT:
        return f"has the time {t}, outside ±2^62"
    if p is None or q is None:
        return "has no pose"
    P, Q = np.asarray(p, np.float64).reshape(1, 3), np.asarray(q, np.float64).reshape(1, 4)
    reason, norm = pose_problems(P, Q, np.ones(1, bool))  # the estimator's own checks and words
    return None if not reason[0] else problem_message(str(reason[0]), P[0], Q[0], norm[0])
