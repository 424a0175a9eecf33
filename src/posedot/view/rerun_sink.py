"""Live estimates into Rerun: the pose and its velocity arrows in 3D, time series beside them; a viewer and/or an .rrd file.

Entities (body b): world/b (the pose, a Transform3D), world/b/v and world/b/omega (arrows in the
body's frame, valid states only); plots/b/<quantity> and plots/b/sigma_<quantity> (Scalars: x, y, z)
for v, omega, a, alpha, and plots/b/imu_accel, imu_gyro where the service measures a virtual IMU.
The timeline "t" is the state's time in seconds of the stream's own time base. With two modes, the
other mode's states go under <b>/<mode> (world/b/causal/v, plots/b/causal/omega, ...), the pose once.
"""

from __future__ import annotations

import threading

import numpy as np

from posedot.client import State

PLOTTED = ("v", "omega", "a", "alpha")


class RerunSink:
    """spawn: start a Rerun viewer (and stream to it); rrd: save to this file. At least one of them."""

    def __init__(self, spawn: bool = False, rrd: str | None = None, application_id: str = "posedot"):
        try:
            import rerun as rr
        except ImportError:
            raise RuntimeError("posedot view --rerun/--rrd needs the Rerun SDK: pip install 'posedot[view]'") from None
        if not spawn and rrd is None:
            raise ValueError("a Rerun sink needs a viewer to spawn or an .rrd file (or both)")
        self.rr, self.rrd, self.spawned = rr, rrd, spawn
        self.rec = rr.RecordingStream(application_id)
        if spawn:
            self.rec.spawn(connect=rrd is None)
        if rrd is not None:
            self.rec.set_sinks(*([rr.GrpcSink()] if spawn else []), rr.FileSink(str(rrd)))
        self._lock = threading.Lock()
        self.logged = 0
        self.first_mode = None

    def describe(self) -> str:
        return "; ".join([*(["Rerun: a viewer spawned"] if self.spawned else []), *([f"Rerun: saving to {self.rrd}"] if self.rrd else [])])

    def log(self, state: State) -> None:
        rr, rec = self.rr, self.rec
        with self._lock:
            self.first_mode = self.first_mode or state.mode
            other = state.mode != self.first_mode
            b = f"{state.body}/{state.mode}" if other else state.body  # a second mode's states beside the first's
            rec.set_time("t", duration=state.seconds)
            if not other and np.isfinite(state.p).all() and np.isfinite(state.q).all():
                w, x, y, z = state.q
                rec.log(f"world/{b}", rr.Transform3D(translation=state.p, quaternion=rr.Quaternion(xyzw=[x, y, z, w])))
            if state.valid:
                rec.log(f"world/{b}/v", rr.Arrows3D(vectors=[state.v], origins=[[0.0, 0.0, 0.0]]))
                rec.log(f"world/{b}/omega", rr.Arrows3D(vectors=[state.omega], origins=[[0.0, 0.0, 0.0]]))
            for name in PLOTTED:
                rec.log(f"plots/{b}/{name}", rr.Scalars(getattr(state, name)))
                rec.log(f"plots/{b}/sigma_{name}", rr.Scalars(getattr(state, f"sigma_{name}")))
            if state.imu is not None:
                rec.log(f"plots/{b}/imu_accel", rr.Scalars(state.imu.accel))
                rec.log(f"plots/{b}/imu_gyro", rr.Scalars(state.imu.gyro))
            self.logged += 1

    def close(self) -> None:
        with self._lock:
            self.rec.flush()
            self.rec.disconnect()
