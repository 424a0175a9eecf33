"""The history read back at start: raw poses as stored, and the states re-estimated from them.

On disk a state is only its time and seq (16 bytes, not the 328 of its row): the states are a
function of the poses and the estimator's settings, so at start each body's poses are run again
through the service's own engine, segment by segment, where a segment starts at a "start" marker
(the first pose a running service took for the body: its engine was fresh there) and ends with a
flush (what a SIGTERM'd service emitted). Of the states so made, those whose time was stored come
back, with their stored seq: what a SIGKILL cut off before it was published does not. A segment
whose marker retention trimmed away loses its first window's states (their window is not all
there any more). Chunks of whole state rows (files written before this layout) come back as they
are. Restored states equal the published ones to rounding: the engine runs the same code on the
same poses, in larger pushes (tests: 1e-9 of each field's largest).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from posedot.smoother_settings import settle_time

from .engine import Engines
from .store import EST_WIDTH, POSE_WIDTH, estimate_table

START = "start"  # the kind of the markers' chunks


def restore(disk, bodies, store, lock, counters, settings) -> None:
    """Each stored body's history back into memory, and its seq continued; before the worker takes any input."""
    modes = settings.modes
    if disk.db is None:
        return
    _same_estimator(disk, settings, counters)
    found: dict = defaultdict(dict)  # body -> kind -> (ns, keys, rows)
    for kind, body, ns, keys, rows in disk.load():
        found[body][kind] = (ns, keys, rows)
    for body, kinds in found.items():
        if "pose" not in kinds or kinds["pose"][2].shape[1] != POSE_WIDTH:
            counters["history_not_restored"] += sum(len(k[1]) for k in kinds.values())
            continue
        ns, pose_keys, pose_rows = kinds["pose"]
        with lock:
            track = bodies.track(body, count=False)
            if track is None or (track.ns is not None and track.ns != ns):
                counters["history_not_restored"] += sum(len(k[1]) for k in kinds.values())
                continue
            bodies.set_time_type(track, ns)
        starts = kinds.get(START, (ns, pose_keys[:0], None))[1]
        parts, next_seq = [("pose", pose_keys, pose_rows)], {}
        for mode in modes:
            if mode not in kinds or kinds[mode][0] != ns:
                continue
            _, keys, rows = kinds[mode]
            if rows.shape[1] == 1:  # times and seq: re-estimated
                next_seq[mode] = int(rows[:, 0].max()) + 1  # after every seq published, restored or not
                keys, rows = reestimated(settings, mode, ns, pose_keys, pose_rows, starts, keys, rows[:, 0])
            elif rows.shape[1] == EST_WIDTH:
                next_seq[mode] = int(rows[:, EST_WIDTH - 1].max()) + 1
            else:
                counters["history_not_restored"] += len(keys)
                continue
            parts.append((mode, keys, rows))
        with lock:
            with store.lock:
                for kind, keys, rows in parts:
                    if len(keys):
                        store.restore(kind, track.slot, keys, rows)
            for mode, seq in next_seq.items():
                bodies.continue_sequence(mode, track.slot, seq)
        counters["history_restored_rows"] += sum(len(k) for _, k, _ in parts)
    counters["history_skipped_chunks"] += disk.skipped


def _same_estimator(disk, settings, counters) -> None:
    """States stored under other estimator settings are dropped (the poses stay): re-estimated with these, they
    would not be the states that were published."""
    now = settings.fingerprint()
    before = disk.meta("estimator")
    if before is not None and before != now:
        dropped = disk.forget_kinds(keep=("pose", START))
        counters["history_states_not_restored"] += dropped
        note = f"the estimator settings changed ({before} before, {now} now): {dropped} stored states dropped, the poses kept"
        disk.problem = f"{disk.problem}; {note}" if disk.problem else note
    disk.set_meta("estimator", now)


def reestimated(settings, mode: str, ns: bool, pose_keys, pose_rows, starts, state_keys, state_seq):
    """(keys, state rows) of the stored states of one body and mode, re-estimated from its poses."""
    bounds = sorted({0, *np.flatnonzero(np.isin(pose_keys, starts)).tolist(), len(pose_keys)})
    kept_keys, kept_rows = [], []
    order = np.argsort(state_keys, kind="stable")
    state_keys, state_seq = state_keys[order], state_seq[order]
    for a, b in zip(bounds[:-1], bounds[1:]):
        if a == b:
            continue
        engine = Engines(settings).get(mode, ns, 1)  # a fresh engine per segment, as the service's was at each start
        present = pose_rows[a:b, 7] == 1.0
        P = np.where(present[:, None], pose_rows[a:b, :3], 0.0)
        Q = np.where(present[:, None], pose_rows[a:b, 3:7], [1.0, 0.0, 0.0, 0.0])
        _, est, _ = engine.push(np.zeros(b - a, np.int64), pose_keys[a:b], P, Q, present)
        _, tail, _ = engine.flush()
        for e in (est, tail):
            if not len(e):
                continue
            t = e.t
            if a == 0 and not np.isin(pose_keys[0], starts):  # its start was trimmed: its first window is not all there
                full = _first_full(pose_keys, e, ns, settings)
                e, t = e.take(np.flatnonzero(t >= full)), t[t >= full]
            at = np.minimum(np.searchsorted(state_keys, t), len(state_keys) - 1)
            stored = (state_keys[at] == t) if len(state_keys) else np.zeros(len(t), bool)
            if stored.any():
                kept = e.take(np.flatnonzero(stored))
                kept_keys.append(t[stored])
                kept_rows.append(estimate_table(kept, state_seq[at[stored]]))
    if not kept_keys:
        return state_keys[:0], np.zeros((0, EST_WIDTH))
    keys, rows = np.concatenate(kept_keys), np.concatenate(kept_rows)
    order = np.argsort(keys, kind="stable")
    return keys[order], rows[order]


def _first_full(pose_keys, est, ns: bool, settings):
    """The first time whose estimate the poses kept determine as the service made it: a window's length after the
    first pose, or for the smoother its settle time (its start fades, but never ends)."""
    if est.window_samples:
        return pose_keys[min(len(pose_keys) - 1, est.window_samples - 1)]
    seconds = settle_time(settings.smoothing, est.window, settings.max_lag) if est.method == "smoother" else est.window
    span = seconds * (1e9 if ns else 1.0)
    return pose_keys[0] + (int(span) if ns else span)
