"""Between ROS 2 messages (``cyclonedds`` structs of :mod:`.messages`) and the vectors CogRun's
robot envs use: the state ``s`` ∈ R¹² of ForestNav (position, roll-pitch-yaw, linear velocity in
the odometry frame, angular velocity in the body frame) and ``nav_msgs/Odometry``
(:func:`odometry`, :func:`state_of`: the twist of an Odometry is in its child, body, frame), a
twist-mode action ``[v_x, v_y, ω_z]`` and ``geometry_msgs/Twist`` (:func:`twist`,
:func:`action_of`), and a rangefinder fan and ``sensor_msgs/LaserScan`` (:func:`laser_scan`,
:func:`fan_ranges`: any scan binned onto the fan ForestNav's feature reads).

A message CogRun must never act on (a NaN or inf in odometry, a scan that is not one) raises
:class:`BadMessage`, naming what is wrong.

Examples:
    >>> s = np.zeros(12); s[:3] = 1.0, 2.0, 0.3; s[5] = 0.5; s[6] = 1.0; s[11] = 0.2
    >>> back = state_of(odometry(s, 12.5, "odom", "base_link"))
    >>> bool(np.allclose(back, s)), seconds(odometry(s, 12.5, "odom", "base_link").header.stamp)
    (True, 12.5)
    >>> action_of(twist(np.array([0.5, 0.0, -0.2]))).tolist()
    [0.5, 0.0, -0.2]
"""

from __future__ import annotations

import math

import numpy as np

from cogrun.envs.ros2.messages import idl_type

__all__ = ["BadMessage", "action_of", "fan_ranges", "goal_of", "laser_scan", "odometry",
           "seconds", "stamp", "state_of", "string", "twist"]


class BadMessage(ValueError):
    """A message CogRun drops without acting on it."""


def _t(msgtype: str):
    return idl_type(msgtype)


def stamp(t: float):
    """A ``builtin_interfaces/Time`` of ``t`` seconds."""
    sec = math.floor(t)
    return _t("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=round((t - sec) * 1e9)
                                             % 1_000_000_000)


def seconds(time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return time.sec + time.nanosec * 1e-9


def _header(t: float, frame: str):
    return _t("std_msgs/msg/Header")(stamp=stamp(t), frame_id=frame)


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of roll-pitch-yaw (z-y-x intrinsic, as ``rpy`` reads it back)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The body-to-odometry rotation matrix of roll-pitch-yaw."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _vector3(v) -> object:
    return _t("geometry_msgs/msg/Vector3")(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def odometry(s: np.ndarray, t: float, frame: str, child_frame: str):
    """``nav_msgs/Odometry`` of the state ``s`` at ``t`` s: the pose in ``frame``, the twist in
    ``child_frame`` (the body's)."""
    roll, pitch, yaw = float(s[3]), float(s[4]), float(s[5])
    qx, qy, qz, qw = _quaternion(roll, pitch, yaw)
    body_v = _rotation(roll, pitch, yaw).T @ np.asarray(s[6:9], dtype=np.float64)
    pose = _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(s[0]), y=float(s[1]), z=float(s[2])),
        orientation=_t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw))
    zeros = [0.0] * 36
    return _t("nav_msgs/msg/Odometry")(
        header=_header(t, frame), child_frame_id=child_frame,
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=zeros),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(
            twist=_t("geometry_msgs/msg/Twist")(linear=_vector3(body_v),
                                                angular=_vector3(s[9:12])),
            covariance=zeros))


def _rpy(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        raise BadMessage("the orientation is not a rotation (a zero quaternion)")
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def state_of(msg) -> np.ndarray:
    """The state ``s`` of a ``nav_msgs/Odometry`` (float64), its linear velocity turned from
    the body frame into the odometry frame; :class:`BadMessage` for a NaN or inf anywhere."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    raw = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z,
           seconds(msg.header.stamp))
    if not all(math.isfinite(v) for v in raw):
        raise BadMessage("odometry with a NaN or inf")
    roll, pitch, yaw = _rpy(q.x, q.y, q.z, q.w)
    v = _rotation(roll, pitch, yaw) @ np.array([lin.x, lin.y, lin.z])
    return np.array([p.x, p.y, p.z, roll, pitch, yaw, v[0], v[1], v[2], ang.x, ang.y, ang.z])


def twist(action: np.ndarray):
    """``geometry_msgs/Twist`` of a twist-mode action ``[v_x, v_y, ω_z]`` (body frame)."""
    return _t("geometry_msgs/msg/Twist")(linear=_vector3((action[0], action[1], 0.0)),
                                         angular=_vector3((0.0, 0.0, action[2])))


def action_of(msg) -> np.ndarray:
    """The twist-mode action ``[v_x, v_y, ω_z]`` of a ``geometry_msgs/Twist``;
    :class:`BadMessage` for a NaN or inf."""
    a = np.array([msg.linear.x, msg.linear.y, msg.angular.z], dtype=np.float64)
    if not np.isfinite(a).all():
        raise BadMessage("a twist with a NaN or inf")
    return a


def string(text: str):
    """``std_msgs/String``."""
    return _t("std_msgs/msg/String")(data=text)


def goal_of(msg) -> np.ndarray:
    """The goal ``(x, y)`` of a ``geometry_msgs/PoseStamped``; :class:`BadMessage` for a NaN
    or inf."""
    g = np.array([msg.pose.position.x, msg.pose.position.y], dtype=np.float64)
    if not np.isfinite(g).all():
        raise BadMessage("a goal with a NaN or inf")
    return g


def laser_scan(ranges: np.ndarray, t: float, frame: str, angle_min: float, range_max: float,
               range_min: float = 0.0, scan_time: float = 0.0):
    """``sensor_msgs/LaserScan`` of ``ranges`` (one full turn from ``angle_min``, counter-
    clockwise, evenly spaced); a range at ``range_max`` or beyond is no return (+inf, REP 117)."""
    n = len(ranges)
    increment = 2 * math.pi / n
    out = np.asarray(ranges, dtype=np.float32).copy()
    out[out >= range_max] = np.inf
    return _t("sensor_msgs/msg/LaserScan")(
        header=_header(t, frame), angle_min=float(angle_min),
        angle_max=float(angle_min + (n - 1) * increment), angle_increment=float(increment),
        time_increment=0.0, scan_time=float(scan_time), range_min=float(range_min),
        range_max=float(range_max), ranges=out.tolist(), intensities=[])


def fan_ranges(msg, angles: np.ndarray, ray_range: float) -> np.ndarray:
    """A ``sensor_msgs/LaserScan`` binned onto the fan of ``angles`` (rad from the heading,
    evenly spaced over a turn, as ForestNav's rangefinder casts them): each fan ray reads the
    least range of the beams nearest its angle, ``ray_range`` where none returns (+inf, or
    beyond ``range_max`` or ``ray_range``, REP 117); a beam nearer than ``range_min`` (or
    -inf) reads ``range_min``. A scan with a NaN beam, non-finite angles or no beams raises
    :class:`BadMessage` (a NaN is no information: treated as free room it would be unsafe).

    Examples:
        >>> fan = np.linspace(-math.pi, math.pi, 8, endpoint=False)
        >>> scan = laser_scan(np.array([4.0, 4.0, 1.0, 4.0, 4.0, 2.0, 4.0, 4.0]), 0.0, "s",
        ...                   -math.pi, range_max=4.0)
        >>> fan_ranges(scan, fan, 4.0).tolist()
        [4.0, 4.0, 1.0, 4.0, 4.0, 2.0, 4.0, 4.0]
    """
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    head = (msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max)
    if len(ranges) == 0 or not all(math.isfinite(v) for v in head) or msg.angle_increment == 0:
        raise BadMessage("a scan without beams or with non-finite angles or limits")
    if np.isnan(ranges).any():
        raise BadMessage("a scan with a NaN range")
    beam = msg.angle_min + msg.angle_increment * np.arange(len(ranges))
    step = 2 * math.pi / len(angles)
    ray = np.rint((beam - angles[0]) / step).astype(np.int64) % len(angles)
    near = max(float(msg.range_min), 0.0)
    reading = np.where(ranges < near, near, ranges)
    reading = np.where(reading > min(msg.range_max, ray_range), ray_range, reading)
    out = np.full(len(angles), float(ray_range))
    np.minimum.at(out, ray, reading)
    return out
