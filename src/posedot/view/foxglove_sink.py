"""Live estimates into Foxglove: its SDK's WebSocket server, an MCAP file, or both, on the same channels."""

from __future__ import annotations

import threading

from posedot.client import State

from .topics import IMU_SCHEMA, TF_TOPIC, VECTOR_SCHEMA, WORLD, log_time_ns, stamp, topic, transform, vector_messages

try:
    import foxglove
    from foxglove.channels import FrameTransformChannel
    from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3
except ImportError:  # an optional extra
    foxglove = None


def require_foxglove() -> None:
    if foxglove is None:
        raise RuntimeError("posedot view needs the Foxglove SDK: pip install 'posedot[view]' (or 'posedot[foxglove]')")


class FoxgloveSink:
    """Channels made per body as its first state comes; a server on host:port (port 0: any free one) and/or an MCAP file.

    log(state) is safe from any thread; close() stops the server and finishes the file.
    """

    def __init__(self, host: str | None = "127.0.0.1", port: int | None = 8765, mcap: str | None = None, overwrite: bool = False):
        require_foxglove()
        if port is None and mcap is None:
            raise ValueError("a Foxglove sink needs a server port or an MCAP file (or both)")
        self.context = foxglove.Context()
        self.server_host, self.mcap_path = host, mcap
        self.server = foxglove.start_server(name="posedot", host=host, port=port, context=self.context) if port is not None else None
        self.mcap = foxglove.open_mcap(str(mcap), allow_overwrite=overwrite, context=self.context) if mcap is not None else None
        self._channels: dict[str, object] = {}
        self._tf = FrameTransformChannel(TF_TOPIC, context=self.context)
        self._lock = threading.Lock()
        self.logged = 0
        self.first_mode = None  # its states on /posedot/<body>/...; another mode's under /posedot/<body>/<mode>/...

    @property
    def port(self) -> int | None:
        return self.server.port if self.server is not None else None

    def _channel(self, name: str, schema: dict):
        ch = self._channels.get(name)
        if ch is None:
            ch = self._channels[name] = foxglove.Channel(name, schema=schema, message_encoding="json", context=self.context)
        return ch

    def log(self, state: State) -> None:
        ns = log_time_ns(state)
        with self._lock:
            self.first_mode = self.first_mode or state.mode
            other = None if state.mode == self.first_mode else state.mode
            for quantity, msg in vector_messages(state, ns).items():
                self._channel(topic(state.body, quantity, other), IMU_SCHEMA if quantity == "imu" else VECTOR_SCHEMA).log(msg, log_time=ns)
            pose = transform(state)
            if pose is not None and other is None:  # one transform per pose, whatever the modes
                (x, y, z), (qx, qy, qz, qw) = pose
                self._tf.log(FrameTransform(timestamp=Timestamp(**stamp(ns)), parent_frame_id=WORLD,
                                            child_frame_id=state.body, translation=Vector3(x=x, y=y, z=z),
                                            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)), log_time=ns)
            self.logged += 1

    def describe(self) -> str:
        where = [f"Foxglove: open ws://{self.server_host}:{self.port} (Open connection > Foxglove WebSocket)"] if self.server else []
        if self.mcap is not None:
            where.append(f"recording to {self.mcap_path}")
        return "; ".join(where)

    def topics(self) -> list[str]:
        with self._lock:
            return sorted([*self._channels, TF_TOPIC])

    def close(self) -> None:
        with self._lock:
            if self.mcap is not None:
                self.mcap.close()
                self.mcap = None
            if self.server is not None:
                self.server.stop()
                self.server = None
