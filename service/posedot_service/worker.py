"""The service's estimation worker: input taken in bounded cycles, decoded, estimated, published and kept.

A mixin of Service (service.py), which owns the parts it uses: the input queue,
decoder, bodies, engines, outputs, group, store and counters, all under the
service's lock while a cycle runs.
"""

from __future__ import annotations

import logging
import time

import numpy as np

import posedot
from posedot.samples import rejection

from .queries import rows_to_estimates
from .ros2_output import Ros2Output
from .store import EST_WIDTH, POSE_WIDTH

log = logging.getLogger("posedot.service")
_NAP_MIN, _NAP_BUSY, _NAP_SPARSE, _NAP_IDLE = 50e-6, 200e-6, 2e-3, 10e-3  # naps when the worker finds no input (s)
_CYCLE_BYTES = 256 * 1024  # payload bytes per worker cycle: ~4000 poses, or ~40 frames of 100 bodies
#: where the worker's time goes (@status worker_us_per_pose): taking samples from zenoh, decoding them, the
#: estimators, publishing (numbering, ownership, packing, puts), keeping (history, raw poses), the rest of a cycle
WORKER_STAGES = ("take", "decode", "estimate", "publish", "keep", "cycle")


class Worker:
    """The worker thread's loop and each cycle's steps."""

    def _work(self) -> None:
        """Takes the input from zenoh's channels and estimates it, in bounded cycles, until stopped and drained.

        With nothing to do it naps: from 50 µs, doubling, up to a tenth of the time
        between cycles (0.2 to 2 ms), and up to 10 ms after a second without input.
        zenoh's channels have no wait for any of several.
        """
        q = self.input
        stamp_id = self.session.new_timestamp().get_id()
        nap, last_input, period = _NAP_MIN, time.monotonic(), 1.0
        beat = self.watchdog.beat
        while True:
            beat("worker")
            stopping = not self._running.is_set()  # read before taking: stop() undeclares the subscribers first
            t0 = time.perf_counter()
            taken = self._take_counted(stamp_id)[0]
            self.stages["take"] += time.perf_counter() - t0
            if not self.warm.is_set():  # kernels still compiling: the input waits in the (bounded) queue
                if stopping:  # estimating it would need the kernels: stop() logs what waits as not estimated
                    while any(self._take_counted(stamp_id)):
                        pass
                    return
                self.warm.wait(_NAP_IDLE)
                continue
            items = q.get_batch(_CYCLE_BYTES)  # bounded cycles: a backlog is worked off in steps
            if items:
                with self.lock:  # status() reads the latency deques under it too
                    done = self._safe_cycle(items)
                    arrivals = [item[4] for item in items]
                    self.latency.extend(done - a for a in arrivals)
                    self.arrival.extend(arrivals)
                now = time.monotonic()
                period += 0.1 * (min(now - last_input, 1.0) - period)  # between cycles, smoothed
                nap, last_input = _NAP_MIN, now
                continue
            if taken:
                continue
            if self.group.pending():  # membership and handovers move on without input too
                with self.lock:
                    self.group.poll(self._republish)
            if stopping:
                return  # the subscribers are gone, and everything they held is estimated
            time.sleep(nap)
            # naps of at most a tenth of the input's period (0.2 to 2 ms): a sparse stream costs few wake-ups
            idle = time.monotonic() - last_input
            nap = min(2 * nap, _NAP_IDLE if idle > 1.0 else min(max(0.1 * period, _NAP_BUSY), _NAP_SPARSE))

    def _take_counted(self, stamp_id) -> tuple[int, int, int]:
        """What zenoh's channels hold into the queue, the samples dropped or oversized counted."""
        taken, dropped, oversized = self.input.take(stamp_id)
        if dropped:
            self.counters["dropped_queue"] += dropped
        if oversized:
            self.counters["oversized"] += oversized
        return taken, dropped, oversized

    def work_off_queue(self) -> None:
        """Estimates what waits in the queue, in bounded cycles (at stop, once the worker has left)."""
        while len(self.input):
            items = self.input.get_batch(_CYCLE_BYTES)
            with self.lock:
                self._safe_cycle(items)

    def _safe_cycle(self, items: list) -> float:
        """A cycle whose failure costs its samples (counted), never the worker: decoding faults cost only
        their own sample (decoder), so this catches what estimation or publishing could raise."""
        try:
            return self._cycle(items)
        except Exception as exc:  # noqa: BLE001
            self.counters["failed_cycles"] += 1
            self.counters["lost_in_failed_cycles"] += len(items)
            self._log.warning("worker", "failed_cycle", f"a cycle of {len(items)} samples failed, {type(exc).__name__}: {exc}")
            log.debug("cycle failed", exc_info=True)
            return time.time()

    def _cycle(self, items: list) -> float:
        """Decode a batch of input samples and estimate all of them, whatever their bodies.

        Returns when the cycle's last put returned (its end, if it put nothing): where its samples' latency ends.
        """
        self._put_done = None
        clock = time.perf_counter
        t0 = clock()
        self.outputs.poll_matching(time.monotonic())  # before publishing, even after idling; a pass reads 32 keys a cycle
        self.group.poll(self._republish)
        t1 = clock()
        chunks = self.decoder.decode(items)
        self.stages["decode"] += clock() - t1
        self.stages["cycle"] += t1 - t0
        for ns in (False, True):
            if chunks[ns]:
                parts = chunks[ns] if len(chunks[ns]) > 1 else None
                if parts is None:
                    slots, t, P, Q, valid = chunks[ns][0]
                else:
                    slots, t, P, Q, valid = (np.concatenate([c[k] for c in parts]) for k in range(5))
                self._estimate(slots, t, P, Q, valid)
        done = self._put_done or time.time()
        t2 = clock()
        self.bodies.after_cycle(time.monotonic(), done)
        if done >= self._next_idle_check:
            self._next_idle_check = done + 1.0
            self._evict_idle(done)
        self.stages["cycle"] += clock() - t2
        return done

    def _evict_idle(self, now: float) -> None:
        """Bodies without a sample for [history] idle_timeout: their pending estimates out, then forgotten with their history."""
        for track in self.bodies.idle(now, self.settings.history.idle_timeout):
            slot = np.array([track.slot], np.int64)
            for mode in self.settings.estimator.modes:
                if track.ns is not None:
                    engine = self.engines.get(mode, track.ns, len(self.bodies))
                    kd = np.int64 if track.ns else np.float64
                    out, est, _ = engine.push(slot, np.zeros(1, kd), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool))
                    self._publish(mode, out, est)  # a gap: its pending centred estimates
                    engine.reset_slot(track.slot)
            self.store.clear_slot(track.slot)
            self.group.forget(track.slot)
            self.outputs.remove_body(track)
            Ros2Output.undeclare(track)
            self.bodies.evict(track)
            self.counters["evicted_bodies"] += 1
            log.info("body %s evicted: no sample for %g s", track.name, self.settings.history.idle_timeout)

    def _estimate(self, slots, t, P, Q, valid) -> None:
        clock, stages = time.perf_counter, self.stages
        stages["poses"] += len(t)
        for k, mode in enumerate(self.settings.estimator.modes):
            t0 = clock()
            out_slots, est, codes = self.engines.get(mode, t.dtype.kind == "i", len(self.bodies)).push(slots, t, P, Q, valid)
            stages["estimate"] += clock() - t0
            self._publish(mode, out_slots, est)
            if k == 0:
                first_codes = codes  # every mode sees the same samples and rejects the same
        t0 = clock()
        self._account(slots, t, P, Q, valid, first_codes)  # once, after every put: the puts wait for nothing it does
        stages["keep"] += clock() - t0

    def _publish(self, mode: str, slots: np.ndarray, est: posedot.Estimates) -> None:
        """Puts each estimate where someone listens, and keeps it for the history."""
        if len(est) == 0:
            return
        clock = time.perf_counter
        t0 = clock()
        bodies = self.bodies
        bodies.estimated += np.bincount(slots, minlength=len(bodies.estimated))  # np.add.at costs ~9 µs a call
        seq = bodies.sequence(mode, slots)
        allowed = self.group.allowed(mode, slots, est.t, seq)
        if self.outputs.publish(mode, slots, est, seq, allowed):
            self._put_done = time.time()
        if self.ros is not None and self.settings.ros2.publish and mode == self.settings.estimator.modes[0]:
            ros = est if allowed is None else est.take(np.flatnonzero(allowed))
            self.ros.publish([bodies.by_slot[b] for b in (slots if allowed is None else slots[allowed]).tolist()], ros)
            self._put_done = time.time()
        t1 = clock()
        self.store.add_estimates(mode, slots, est, seq)
        self.stages["publish"] += t1 - t0
        self.stages["keep"] += clock() - t1

    def _account(self, slots, t, P, Q, valid, codes) -> None:
        """Rejections per body and reason; the accepted poses (and dropouts) into the raw history."""
        if valid.all() and not codes.any():  # the usual cycle: every pose accepted
            rows = np.empty((len(t), POSE_WIDTH))
            rows[:, :3] = P
            rows[:, 3:7] = Q / np.sqrt((Q * Q).sum(axis=1))[:, None]
            rows[:, 7] = 1.0
            self.store.add_poses(slots, t, rows)
            return
        norm = np.linalg.norm(Q, axis=1)
        by_slot = self.bodies.by_slot
        for i in np.flatnonzero(codes):
            track = by_slot[slots[i]]
            reason, msg = rejection(codes[i], t[i], P[i], Q[i])
            track.rejected[reason] += 1
            self._log.warning(self.settings.input.key.replace("{body}", track.name), reason, f"t={t[i]}: {msg}")
        keep = codes == 0
        rows = np.full((int(keep.sum()), POSE_WIDTH), np.nan)
        good = valid[keep]
        rows[good, :3] = P[keep][good]
        rows[good, 3:7] = (Q[keep] / np.where(norm[keep] > 0, norm[keep], 1.0)[:, None])[good]
        rows[good, 7] = 1.0
        self.store.add_poses(slots[keep], t[keep], rows)

    def _republish(self, slot: int, mode: str, t, seq: int) -> bool:
        """A body taken over at state t (numbered seq by its old owner): its history renumbered to agree, and its
        states from t on put. False while this instance has not yet made state t."""
        track, store = self.bodies.by_slot[slot], self.store
        poses, estimates, names = store.take_pending()  # the worker holds the service's lock already
        with store.lock:
            store.fold(poses, estimates, names)
            got = store.renumber_from(mode, track, t, seq)
        if got is None:
            return False
        self.bodies.shift_sequence(mode, slot, got[2])
        keys, rows = got[0], got[1]
        if len(keys):
            est = rows_to_estimates(keys, rows, self.settings.estimator, mode)
            self.outputs.publish(mode, np.full(len(keys), slot, np.int64), est, rows[:, EST_WIDTH - 1].astype(np.int64))
        return True
