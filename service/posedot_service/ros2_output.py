"""The estimates as ROS 2 topics on rmw_zenoh keys: TwistStamped, AccelStamped and Imu per body; and the node's
place in the ROS graph (its node token, a publisher token per topic, a subscription token per body's pose topic)."""

from __future__ import annotations

import time

import numpy as np
import zenoh

import posedot
import posedot.quaternion

from . import ros2
from .config import Ros2Settings


class Ros2Output:
    """rmw_zenoh publishers (data key and graph token) per body, and the puts of each estimate."""

    def __init__(self, settings: Ros2Settings, session: zenoh.Session):
        self.settings = settings
        self.session = session
        self.zid = str(session.info.zid())
        sd = settings.orientation_stddev
        self._orientation_cov = None if sd is None else np.diag([sd * sd] * 3)  # the mocap's, if known; else unknown

    def node_token(self):
        r = self.settings
        return self.session.liveliness().declare_token(ros2.node_token(r.domain, self.zid, 0, r.node_name))

    def declare(self, track) -> None:
        """The body's publishers (with [ros2] publish) and the subscription to its pose topic (with enabled)."""
        r = self.settings
        z = self.session
        humble = r.distro == "humble"
        topics = []
        if r.publish:
            topics = [(ros2.TWIST_STAMPED, r.twist_topic), (ros2.ACCEL_STAMPED, r.accel_topic)]
            if track.imu is not None:
                topics.append((ros2.IMU, r.imu_topic))
        for k, (msgtype, template) in enumerate(topics):
            entity = 1 + 4 * track.slot + k  # a slot's entities: up to three publishers and a subscription
            topic = template.replace("{body}", track.name)
            pub = z.declare_publisher(ros2.topic_key(r.domain, topic, msgtype, humble), encoding=zenoh.Encoding.APPLICATION_CDR)
            key = ros2.entity_token("MP", r.domain, self.zid, 0, entity, r.node_name, topic, msgtype, humble=humble)
            track.ros[msgtype] = [pub, z.liveliness().declare_token(key), ros2.gid(key), 0]
        if r.enabled:
            topic = r.pose_topic.replace("{body}", track.name)
            key = ros2.entity_token("MS", r.domain, self.zid, 0, 4 + 4 * track.slot, r.node_name, topic, ros2.POSE_STAMPED, humble=humble)
            track.ros_subscription = z.liveliness().declare_token(key)

    @staticmethod
    def undeclare(track) -> None:
        for pub, token, _, _ in track.ros.values():
            token.undeclare()
            pub.undeclare()
        track.ros.clear()
        if track.ros_subscription is not None:
            track.ros_subscription.undeclare()
            track.ros_subscription = None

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
            ]
            if ros2.IMU in track.ros:
                one = est.take(slice(i, i + 1))
                reading = track.imu.measure(one)
                gyro_cov, accel_cov = track.imu.covariances(one)
                q_imu = posedot.quaternion.multiply(est.q[i], track.imu.orientation)
                messages.append((ros2.IMU, ros2.encode_imu(t_ns, f"{frame}_imu", q_imu, reading.gyro[0], reading.accel[0],
                                                           gyro_cov[0], accel_cov[0], self._orientation_cov)))
            for msgtype, payload in messages:
                entry = track.ros[msgtype]
                entry[3] += 1
                entry[0].put(payload, attachment=ros2.attachment(entry[3], now_ns, entry[2]))
