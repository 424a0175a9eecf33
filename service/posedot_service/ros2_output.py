"""The estimates as ROS 2 topics on rmw_zenoh keys: TwistStamped, AccelStamped, Odometry and Imu per body; and the node's
place in the ROS graph (its node token, a publisher token per topic, a subscription token per body's pose topic)."""

from __future__ import annotations

import time

import numpy as np
import zenoh

import posedot
import posedot.quaternion

from . import ros2, ros2_inputs
from .config import Ros2Settings

_SLOT_ENTITIES = 6  # entity ids per body slot: its publishers (4) and subscriptions (2)
_NODE_ENTITIES = 1 << 30  # entity ids of the subscriptions that name no body


class Ros2Output:
    """rmw_zenoh publishers (data key and graph token) per body, and the puts of each estimate."""

    def __init__(self, settings: Ros2Settings, session: zenoh.Session):
        self.settings = settings
        self.session = session
        self.zid = str(session.info.zid())
        sp, sq = settings.position_stddev, settings.orientation_stddev  # the mocap's noise, if known; else unknown
        self._orientation_cov = None if sq is None else np.diag([sq * sq] * 3)
        self._pose_cov = None if sp is None or sq is None else np.diag([sp * sp] * 3 + [sq * sq] * 3)

    def node_token(self):
        r = self.settings
        return self.session.liveliness().declare_token(ros2.node_token(r.domain, self.zid, 0, r.node_name))

    def input_tokens(self) -> list:
        """Subscription tokens of the input topics that name no body (tf, pose arrays), for the node's life."""
        r = self.settings
        fixed = [(r.tf_topic, ros2_inputs.TF_MESSAGE), (r.named_pose_array_topic, ros2_inputs.NAMED_POSE_ARRAY),
                 (r.rigid_bodies_topic, ros2_inputs.RIGID_BODIES)]
        return [self._token("MS", _NODE_ENTITIES + k, topic, msgtype) for k, (topic, msgtype) in enumerate(fixed) if r.enabled and topic]

    def declare(self, track) -> None:
        """The body's publishers (with [ros2] publish) and its pose topics' subscriptions (with enabled)."""
        r = self.settings
        z = self.session
        topics = []
        if r.publish:
            topics = [(ros2.TWIST_STAMPED, r.twist_topic), (ros2.ACCEL_STAMPED, r.accel_topic), (ros2.ODOMETRY, r.odometry_topic)]
            if track.imu is not None:
                topics.append((ros2.IMU, r.imu_topic))
        first = 1 + _SLOT_ENTITIES * track.slot  # a slot's entities: four publishers, two subscriptions
        for k, (msgtype, template) in enumerate(topics):
            topic = template.replace("{body}", track.name)
            pub = z.declare_publisher(ros2.topic_key(r.domain, topic, msgtype, r.distro == "humble"), encoding=zenoh.Encoding.APPLICATION_CDR)
            key = self._key("MP", first + k, topic, msgtype)
            track.ros[msgtype] = [pub, z.liveliness().declare_token(key), ros2.gid(key), 0]
        if r.enabled:
            per_body = [(r.pose_topic, ros2.POSE_STAMPED), (r.odometry_pose_topic, ros2_inputs.ODOMETRY)]
            track.ros_subscriptions = [self._token("MS", first + 4 + k, topic.replace("{body}", track.name), msgtype)
                                       for k, (topic, msgtype) in enumerate(per_body) if topic]

    def _key(self, kind: str, entity: int, topic: str, msgtype: str) -> str:
        r = self.settings
        return ros2.entity_token(kind, r.domain, self.zid, 0, entity, r.node_name, topic, msgtype, humble=r.distro == "humble")

    def _token(self, kind: str, entity: int, topic: str, msgtype: str):
        return self.session.liveliness().declare_token(self._key(kind, entity, topic, msgtype))

    @staticmethod
    def undeclare(track) -> None:
        for pub, token, _, _ in track.ros.values():
            token.undeclare()
            pub.undeclare()
        track.ros.clear()
        for token in track.ros_subscriptions:
            token.undeclare()
        track.ros_subscriptions = []

    def publish(self, tracks: list, est: posedot.Estimates) -> None:
        """Each estimate as TwistStamped (v, ω) and AccelStamped (Rᵀ·a_world = a + ω × v, α: the body-frame
        components of the world acceleration, as ROS expects, not posedot's d/dt of v), and Imu where configured."""
        r = self.settings
        ns_time = est.t.dtype.kind in "iu"
        now_ns = time.time_ns()
        for i, track in enumerate(tracks):
            if not est.valid[i] or not track.ros:
                continue
            t_ns = int(est.t[i]) if ns_time else int(round(float(est.t[i]) * 1e9))
            frame = r.frame_id.replace("{body}", track.name)
            messages = [
                (ros2.TWIST_STAMPED, ros2.encode_twist_stamped(t_ns, frame, est.v[i], est.omega[i])),
                (ros2.ACCEL_STAMPED, ros2.encode_accel_stamped(t_ns, frame, est.a[i] + np.cross(est.omega[i], est.v[i]), est.alpha[i])),
                (ros2.ODOMETRY, ros2.encode_odometry(t_ns, r.world_frame, frame, est.p[i], est.q[i], est.v[i], est.omega[i], self._pose_cov,
                                                     np.diag(np.concatenate([est.sigma_v[i], est.sigma_omega[i]]) ** 2))),
            ]
            if ros2.IMU in track.ros:
                one = est.take(slice(i, i + 1))
                reading = track.imu.measure(one)
                gyro_cov, accel_cov = track.imu.covariances(one)
                q_imu = posedot.quaternion.multiply(est.q[i], track.imu.orientation)
                imu_ns = int(track.imu.stamps(np.array([t_ns]))[0])  # on the IMU's clock: t_ns less time_offset, to the ns
                messages.append((ros2.IMU, ros2.encode_imu(imu_ns, f"{frame}_imu", q_imu, reading.gyro[0], reading.accel[0],
                                                           gyro_cov[0], accel_cov[0], self._orientation_cov)))
            for msgtype, payload in messages:
                entry = track.ros[msgtype]
                entry[3] += 1
                entry[0].put(payload, attachment=ros2.attachment(entry[3], now_ns, entry[2]))
