"""The estimates as a ROS 2 bag, through rosbags: TwistStamped, AccelStamped, Odometry and, with a virtual IMU, Imu.

The same messages as the service's ROS 2 output (docs/ros2.md): twist v, ω and accel
Rᵀ·a_world = a + ω × v, α in the body frame; Odometry with the measured pose in the world frame
and the twist in the body frame, its covariance diag(σ_v², σ_ω²); Imu with the specific force,
rate and covariances of posedot.VirtualImu. Each message is stamped, in its header and in the
bag, with its pose's capture time, the Imu on the IMU's clock (that time less the
VirtualImu's time_offset). Only valid estimates are written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..quaternion import multiply

STORAGE = {".mcap": "MCAP", ".db3": "SQLITE3"}


def bag_dir(output: str) -> Path:
    """A rosbag2 bag is a directory: OUT.mcap or OUT.db3 names the storage, OUT the directory (OUT/OUT.mcap)."""
    return Path(output).with_suffix("")


def write_estimates_bag(output: str, est, t_ns: np.ndarray, body: str, world_frame: str = "world", imu=None) -> int:
    """The valid estimates into a new bag at bag_dir(output); returns the messages written."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    path = bag_dir(output)
    if path.exists():
        raise FileExistsError(f"{path} exists: a bag is not overwritten")
    rows = np.flatnonzero(est.valid)
    ros_accel = est.a + np.cross(est.omega, est.v)
    reading = imu.measure(est) if imu is not None else None
    covs = imu.covariances(est) if imu is not None else None
    imu_ns = imu.stamps(t_ns) if imu is not None else None
    vec = lambda v: T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))  # noqa: E731
    quat = lambda q: T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))  # noqa: E731
    count = 0
    with Writer(path, version=9, storage_plugin=getattr(StoragePlugin, STORAGE[Path(output).suffix.lower()])) as bag:
        topics = {"twist": "geometry_msgs/msg/TwistStamped", "accel": "geometry_msgs/msg/AccelStamped", "odom": "nav_msgs/msg/Odometry"}
        if imu is not None:
            topics["imu"] = "sensor_msgs/msg/Imu"
        conns = {k: bag.add_connection(f"/posedot/{body}/{k}", msgtype, typestore=ts) for k, msgtype in topics.items()}
        for i in rows.tolist():
            stamp = int(t_ns[i])
            sec, nsec = divmod(stamp, 1_000_000_000)

            def header(frame, sec=sec, nsec=nsec):
                return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame)

            twist = T["geometry_msgs/msg/Twist"](linear=vec(est.v[i]), angular=vec(est.omega[i]))
            twist_var = np.diag(_known(np.concatenate([est.sigma_v[i], est.sigma_omega[i]]) ** 2))
            messages = {
                "twist": T["geometry_msgs/msg/TwistStamped"](header=header(body), twist=twist),
                "accel": T["geometry_msgs/msg/AccelStamped"](header=header(body), accel=T["geometry_msgs/msg/Accel"](
                    linear=vec(ros_accel[i]), angular=vec(est.alpha[i]))),
                "odom": T["nav_msgs/msg/Odometry"](
                    header=header(world_frame), child_frame_id=body,
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=float(est.p[i, 0]), y=float(est.p[i, 1]), z=float(est.p[i, 2])),
                        orientation=quat(est.q[i])), covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=twist_var.reshape(36))),
            }
            if imu is not None:
                messages["imu"] = T["sensor_msgs/msg/Imu"](
                    header=header(f"{body}_imu", *divmod(int(imu_ns[i]), 1_000_000_000)), orientation=quat(multiply(est.q[i], imu.orientation)),
                    orientation_covariance=np.zeros(9), angular_velocity=vec(reading.gyro[i]),
                    angular_velocity_covariance=_known(covs[0][i]).reshape(9), linear_acceleration=vec(reading.accel[i]),
                    linear_acceleration_covariance=_known(covs[1][i]).reshape(9))
            for k, msg in messages.items():
                bag.write(conns[k], int(imu_ns[i]) if k == "imu" else stamp, ts.serialize_cdr(msg, topics[k]))
                count += 1
    return count


def _known(values: np.ndarray) -> np.ndarray:
    """Variances not known (NaN, from the fewest samples) as 0: ROS's "unknown"."""
    return np.where(np.isfinite(values), values, 0.0)
