"""Service settings: a TOML file validated by pydantic, with POSEDOT_... environment overrides.

POSEDOT_<SECTION>__<KEY>=value overrides [section] key, read by pydantic-settings:
lists and tables as JSON (POSEDOT_ESTIMATOR__MODES='["causal"]'), everything else as
the text it is (POSEDOT_INSTANCE=42 is the name "42").
"""

from __future__ import annotations

import json
import os
import re
import socket
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field, NonNegativeFloat, PositiveFloat, PositiveInt, ValidationError, field_validator, model_validator
from pydantic_settings import EnvSettingsSource
from pydantic_settings import SettingsError as SourceError

from .settings_estimator import EstimatorSettings, ImuSettings, _Section  # noqa: F401  (part of this module's API)


class ZenohSettings(_Section):
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = ["tcp/127.0.0.1:7447"]
    connect: list[str] = []
    # multicast scouting finds peers on the LAN; off by default, endpoints are explicit
    multicast_scouting: bool = False


class InputSettings(_Section):
    key: str = "mocap/{body}/pose"
    frame_key: str | None = "mocap/frame"
    quat_order: Literal["wxyz", "xyzw"] = "wxyz"  # of the "q" arrays; ROS 2 poses name their fields
    # units of "p" and of "t" (t_ns is ns by its name; ROS 2 poses are SI by their definition)
    position_unit: Literal["m", "cm", "mm"] = "m"
    time_unit: Literal["s", "ms", "us", "ns"] = "s"
    bodies: list[str] = []  # allow-list; empty: every body
    max_name_length: int = Field(default=128, ge=1, le=1024)  # longer body names are refused
    max_payload: PositiveInt = 1 << 20  # bytes; a larger sample is refused before decoding
    # zenoh.ext AdvancedSubscribers: poses that a cut link lost are asked back from the caches of
    # bridges that publish on AdvancedPublishers (posedot simulate/replay --advanced)
    advanced: bool = False

    @field_validator("key")
    @classmethod
    def _one_body_chunk(cls, v: str) -> str:
        chunks = v.split("/")
        if chunks.count("{body}") != 1 or v.count("{body}") != 1:
            raise ValueError("must hold {body} exactly once, as a whole key chunk (e.g. 'mocap/{body}/pose')")
        if any(c in ("*", "**") or "$" in c for c in chunks):
            raise ValueError("must not hold wildcards besides {body}")
        return v


class Ros2Settings(_Section):
    """Poses from ROS 2 topics carried by rmw_zenoh (geometry_msgs/msg/PoseStamped, CDR)."""

    enabled: bool = False
    domain: int = Field(default=0, ge=0, le=232)
    pose_topic: str = "/vicon/{body}/pose"  # {body} is one chunk of the topic name
    # more inputs, each off unless set: nav_msgs/Odometry per body (its pose), tf2_msgs/TFMessage (a body per
    # child frame, of tf_parent only if set), and one frame of many bodies per message from
    # motion_capture_tracking (NamedPoseArray) or mocap4ros2 (RigidBodies)
    odometry_pose_topic: str | None = None  # e.g. "/{body}/odom"
    tf_topic: str | None = None  # e.g. "/tf"
    tf_parent: str | None = None  # e.g. "world": transforms of other parents are not poses of bodies
    named_pose_array_topic: str | None = None  # e.g. "/poses"
    rigid_bodies_topic: str | None = None  # e.g. "/rigid_bodies"
    # estimates back as ROS 2 topics (TwistStamped, AccelStamped, and Imu where a virtual IMU is set)
    publish: bool = False
    twist_topic: str = "/posedot/{body}/twist"
    accel_topic: str = "/posedot/{body}/accel"
    imu_topic: str = "/posedot/{body}/imu"
    odometry_topic: str = "/posedot/{body}/odom"  # nav_msgs/Odometry: what drone stacks take as external vision
    world_frame: str = "world"  # header.frame_id of Odometry: the mocap's frame
    node_name: str = "posedot"
    frame_id: str = "{body}"  # header.frame_id of the body-frame messages
    # "humble": keys and graph tokens carry TypeHashNotSupported, as rmw_zenoh on Humble (0.1.2 on) sends
    distro: Literal["jazzy", "humble"] = "jazzy"
    # the mocap's noise (1σ per axis: m, rad), for the pose covariances of Odometry and Imu; unset: all zero (unknown)
    position_stddev: NonNegativeFloat | None = None
    orientation_stddev: NonNegativeFloat | None = None

    @field_validator("pose_topic", "twist_topic", "accel_topic", "imu_topic", "odometry_topic", "odometry_pose_topic")
    @classmethod
    def _one_body_chunk(cls, v: str | None) -> str | None:
        if v is None:
            return v
        chunks = v.strip("/").split("/")
        if not v.startswith("/") or chunks.count("{body}") != 1 or v.count("{body}") != 1:
            raise ValueError("must be an absolute topic holding {body} once as a whole name chunk (e.g. '/vicon/{body}/pose')")
        return v

    @field_validator("tf_topic", "named_pose_array_topic", "rigid_bodies_topic")
    @classmethod
    def _plain_topic(cls, v: str | None) -> str | None:
        if v is not None and (not v.startswith("/") or v == "/" or any(c in v for c in "{}*$#?") or "//" in v):
            raise ValueError("must be an absolute topic name without {body} or wildcards (e.g. '/tf')")
        return v


class OutputSettings(_Section):
    prefix: str = "posedot"
    # a full transmit queue (a slow subscriber's link): "drop" drops that link's live states, which
    # the history still holds, so no subscriber can stall estimation; "block" waits, and a slow
    # link then slows the whole service and its input queue fills (counted)
    congestion_control: Literal["block", "drop"] = "drop"
    # estimates of poses that came in frames, one message per frame time; "" disables
    frame_key: str = "{prefix}/frame"
    # each body's states on a zenoh.ext AdvancedPublisher: a cache of its last advanced_cache states and
    # heartbeats, so that an AdvancedSubscriber with recovery gets back what a cut link lost; every
    # state is then put, subscribed or not (the cache must hold it)
    advanced: bool = False
    advanced_cache: PositiveInt = 1000
    advanced_heartbeat: PositiveFloat = 0.5  # s: how soon a subscriber notices it missed the last states

    @field_validator("frame_key")
    @classmethod
    def _frame_key(cls, v: str) -> str:
        if v and (v.startswith("/") or v.endswith("/") or any(c in ("*", "**") or "$" in c for c in v.split("/"))):
            raise ValueError("must be a key expression without wildcards or leading/trailing '/' (\"\" disables)")
        return v

    @field_validator("prefix")
    @classmethod
    def _plain_key(cls, v: str) -> str:
        if not v or v.startswith("/") or v.endswith("/") or any(c in ("*", "**") or "$" in c for c in v.split("/")):
            raise ValueError("must be a key expression without wildcards or leading/trailing '/'")
        return v


def _default_history_dir() -> str:
    import platformdirs

    return str(Path(platformdirs.user_data_dir("posedot", appauthor=False)) / "history")


class HistorySettings(_Section):
    duration: PositiveFloat = 600.0  # seconds of poses and estimates kept per body
    max_samples: PositiveInt = 100_000  # and at most this many per body
    dir: str = Field(default_factory=_default_history_dir)  # the durable history's directory; "" keeps it in memory only
    max_bytes: PositiveInt = 4 << 30  # the most the history may take on disk (oldest chunks go first)
    max_bodies: PositiveInt = 64
    query_cap: PositiveInt = 10_000  # replies one query may return
    max_reestimate_window: PositiveFloat = 10.0  # seconds: the largest window a query may re-estimate with
    max_reestimate_span: PositiveFloat = 600.0  # seconds of poses one re-estimate query may cover
    # a body without a sample for this long (wall clock; default and minimum: duration) is evicted
    # with its history, and its slot serves a new body
    idle_timeout: PositiveFloat | None = None

    @model_validator(mode="after")
    def _idle_after_retention(self):
        if self.idle_timeout is None:
            self.idle_timeout = self.duration
        if self.idle_timeout < self.duration:
            raise ValueError(f"idle_timeout ({self.idle_timeout:g} s) may not be shorter than duration ({self.duration:g} s): "
                             "the history of an idle body is kept for duration after its last sample")
        return self


class GroupSettings(_Section):
    # instances of one prefix share the bodies: each body is published and answered by one of them
    # (the others estimate it too, to take over); false: every instance does everything
    share: bool = True
    join_after: PositiveFloat = 1.0  # s after warm-up (and at least two windows) before this instance takes bodies
    handover_timeout: PositiveFloat = 1.0  # s a joiner waits for the old owner's word before taking a body anyway


class QueueSettings(_Section):
    size: PositiveInt = 100_000  # samples waiting for the worker
    max_bytes: PositiveInt = 64 << 20  # and their payloads' bytes
    policy: Literal["drop", "block"] = "drop"


class WatchdogSettings(_Section):
    # a thread that died, or made no progress this long while it had work, makes the service
    # unhealthy: @status says so, the liveliness token goes, and `posedot serve` exits non-zero
    stall_timeout: PositiveFloat = 5.0
    log_lines_per_s: PositiveFloat = 20.0  # warnings past this rate are counted and summarised


class Settings(_Section):
    instance: str = Field(default_factory=lambda: f"{socket.gethostname()}-{os.getpid()}")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"  # any case
    zenoh: ZenohSettings = ZenohSettings()
    input: InputSettings = InputSettings()
    ros2: Ros2Settings = Ros2Settings()
    estimator: EstimatorSettings = EstimatorSettings()
    output: OutputSettings = OutputSettings()
    history: HistorySettings = Field(default_factory=HistorySettings)  # its dir is read when settings are made
    group: GroupSettings = GroupSettings()
    queue: QueueSettings = QueueSettings()
    watchdog: WatchdogSettings = WatchdogSettings()
    imu: dict[str, ImuSettings] = {}  # body name (or "*") -> virtual IMU

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, v):
        return v.upper() if isinstance(v, str) else v

    @field_validator("instance")
    @classmethod
    def _chunk(cls, v: str) -> str:
        if not v or any(c in v for c in "/*$?#"):
            raise ValueError("must be one key chunk (no '/', '*', '$', '?', '#')")
        return v


class SettingsError(ValueError):
    """A bad setting; the message names it (the file's key, or the environment variable)."""


ENV_PREFIX = "POSEDOT_"


class _Environment(EnvSettingsSource):
    """pydantic-settings' environment source over a given mapping (os.environ, or a test's)."""

    def __init__(self, settings_cls, environ):
        self._environ = environ  # read by _load_env_vars, which the base's __init__ calls
        super().__init__(settings_cls, case_sensitive=False, env_prefix=ENV_PREFIX, env_nested_delimiter="__")

    def _load_env_vars(self):
        return {k.lower(): v for k, v in self._environ.items() if k.upper() != "POSEDOT_CONFIG" and not k.upper().startswith(_IMU_PREFIX)}


_IMU_PREFIX = ENV_PREFIX + "IMU__"


def _imu_from_env(environ) -> dict:
    """POSEDOT_IMU__<body>__<KEY>: read here, not by the case-insensitive source, so that the body keeps its case."""
    out: dict = {}
    for name, raw in environ.items():
        if not name.upper().startswith(_IMU_PREFIX):
            continue
        body, _, key = name[len(_IMU_PREFIX) :].rpartition("__")
        try:
            value = json.loads(raw)
        except ValueError:
            value = raw
        out.setdefault(body, {})[key.lower()] = value
    return out


def _unknown(environ) -> list[str]:
    """POSEDOT_ variables that name no setting (a typo would otherwise be ignored)."""
    bad = []
    for name in environ:
        if not name.upper().startswith(ENV_PREFIX) or name.upper() == "POSEDOT_CONFIG":
            continue
        model, parts = Settings, name[len(ENV_PREFIX) :].lower().split("__")
        for k, part in enumerate(parts):
            if model is None or part not in model.model_fields:
                bad.append(name)
                break
            ann = model.model_fields[part].annotation
            if part == "imu" and model is Settings:  # a dict of bodies: POSEDOT_IMU__<BODY>__LEVER_ARM
                model = ImuSettings if len(parts) == k + 3 else None
                if model is not None and parts[k + 2] not in ImuSettings.model_fields:
                    bad.append(name)
                break
            model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
            if model is None and k < len(parts) - 1:
                bad.append(name)
                break
    return bad


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _env_name(loc, environ) -> str | None:
    """The environment variable that set the setting at loc, if one did."""
    name = ENV_PREFIX + "__".join(str(p) for p in loc).upper()
    return next((k for k in environ if k.upper() == name), None)


def load_settings(path: str | Path | None = None, env=None) -> Settings:
    """Settings from a TOML file (optional) and the environment (POSEDOT_<SECTION>__<KEY>, over the file);
    SettingsError names what is wrong: the file's setting, or the environment variable."""
    env = os.environ if env is None else env
    data: dict = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as exc:
            raise SettingsError(f"{path}: {exc.strerror or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"{path}: not valid TOML: {exc}") from None
    unknown = _unknown(env)
    if unknown:
        raise SettingsError(f"{unknown[0]}: no such setting (POSEDOT_<SECTION>__<KEY>, as in config/posedot.toml)")
    try:
        data = _merge(data, _Environment(Settings, env)())
        imu = _imu_from_env(env)
        if imu:
            data = _merge(data, {"imu": imu})
    except SourceError as exc:  # pydantic-settings': a list or table that is not JSON
        field = re.search(r'field "(\w+)"', str(exc))
        names = [k for k in env if field and k.upper().startswith(ENV_PREFIX + field.group(1).upper())]
        raise SettingsError(f"{' or '.join(names) or 'environment'}: not valid JSON; lists and tables are written as JSON, "
                            f"e.g. POSEDOT_ESTIMATOR__MODES='[\"causal\"]'") from None
    try:
        return Settings.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            var = _env_name(err["loc"], env)
            where = f"{var}={env[var]!r}" if var else "setting " + ".".join(str(p) for p in err["loc"])
            got = f" (got {err['input']!r})" if not var and "input" in err and not isinstance(err["input"], dict) else ""
            lines.append(f"{where}: {err['msg']}{got}")
        src = f"{path}: " if path else ""
        raise SettingsError(src + "; ".join(lines)) from None
