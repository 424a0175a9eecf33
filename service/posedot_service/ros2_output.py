"""The estimates as ROS 2 topics on rmw_zenoh keys: TwistStamped, AccelStamped and Imu per body."""

from __future__ import annotations

import time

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

    def node_token(self):
        r = self.settings
        return self.session.liveliness().declare_token(ros2.node_token(r.domain, self.zid, 0, r.node_name))

    def declare(self, track) -> None:
        r = self.settings
        z = self.session
        topics = [(ros2.TWIST_STAMPED, r.twist_topic), (ros2.ACCEL_STAMPED, r.accel_topic)]
        if track.imu is not None:
            topics.append((ros2.IMU, r.imu_topic))
        for msgtype, template in topics:
            entity = 1 + 3 * track.slot + len(track.ros)
            topic = template.replace("{body}", track.name)
            pub = z.declare_publisher(ros2.topic_key(r.domain, topic, msgtype), encoding=zenoh.Encoding.APPLICATION_CDR)
            token = z.liveliness().declare_token(ros2.publisher_token(r.domain, self.zid, 0, entity, r.node_name, topic, msgtype))
            gid = bytes.fromhex(self.zid.rjust(32, "0"))[:12] + entity.to_bytes(4, "little")
            track.ros[msgtype] = [pub, token, gid, 0]

    @staticmethod
    def undeclare(track) -> None:
        for pub, token, _, _ in track.ros.values():
            token.undeclare()
            pub.undeclare()

    def publish(self, tracks: list, est: posedot.Estimates) -> None:
        """Each estimate as TwistStamped and AccelStamped (body frame), and Imu where configured."""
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
                (ros2.ACCEL_STAMPED, ros2.encode_accel_stamped(t_ns, frame, est.a[i], est.alpha[i])),
            ]
            if ros2.IMU in track.ros:
                one = est.take(slice(i, i + 1))
                reading = track.imu.measure(one)
                q_imu = posedot.quaternion.multiply(est.q[i], track.imu.orientation)
                messages.append((ros2.IMU, ros2.encode_imu(t_ns, f"{frame}_imu", q_imu, reading.gyro[0], reading.accel[0], est.sigma_omega[i] ** 2)))
            for msgtype, payload in messages:
                entry = track.ros[msgtype]
                entry[3] += 1
                entry[0].put(payload, attachment=ros2.attachment(entry[3], now_ns, entry[2]))
