"""The tracking law of a ground robot's low-level controller, once, and the navigator's settings.

The forest's robots follow a twist ``[v_x, v_y, ω_z]`` (body frame) through a low-level law:
the horizontal acceleration ``k_v (v_cmd − v)`` and the yaw acceleration ``k_ω (ω_cmd − ω)``
(:func:`tracking`), with the roll and pitch held level by a PD, ``−k_p·angle − k_d·rate``
(:func:`levelling`). Three parts use it: the robot's :class:`LowLevelController` (world frame,
with an integral on top), the shield model that predicts the robot one decision ahead (world
frame), and the :class:`~cogrun.navigation.CBFNavigator` in the acceleration action mode, which
commands the acceleration the law would give (body frame). :func:`rotate` turns a planar
vector between the two frames.

The navigator's settings are small frozen dataclasses: :class:`Tracking` (the twist limits, the
heading and speed shaping, the law's gains) and :class:`RouteRules` (when a blocked robot makes
its planner avoid the spot ahead).

Examples:
    >>> tracking(1.0, 0.0, 0.5, 0.25, 0.0, 0.0, 4.0, 2.0)   # (v_cmd, ω_cmd) against (v, ω)
    (3.0, 0.0, 1.0)
    >>> levelling(0.1, -0.2, 0.0, 0.0, 40.0, 10.0)          # roll, pitch, their rates
    (-4.0, 8.0)
    >>> [round(v, 12) for v in rotate(0.0, 1.0, 1.0, 0.0)]  # yaw 90°: body x is world y
    [0.0, 1.0]
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["RouteRules", "Tracking", "levelling", "rotate", "tracking"]


def rotate(c: float, s: float, x: float, y: float) -> tuple[float, float]:
    """The planar vector ``(x, y)`` turned by the yaw whose cosine and sine are ``c`` and
    ``s`` (body frame to world; ``rotate(c, -s, ...)`` turns it back)."""
    return c * x - s * y, s * x + c * y


def tracking(vx_cmd: float, vy_cmd: float, wz_cmd: float, vx: float, vy: float, wz: float,
             kv: float, kw: float) -> tuple[float, float, float]:
    """The tracking law's accelerations ``(k_v (v_x,cmd − v_x), k_v (v_y,cmd − v_y),
    k_ω (ω_cmd − ω))``, the command and the velocity in one frame."""
    return kv * (vx_cmd - vx), kv * (vy_cmd - vy), kw * (wz_cmd - wz)


def levelling(roll: float, pitch: float, roll_rate: float, pitch_rate: float, kp: float,
              kd: float) -> tuple[float, float]:
    """The levelling PD's angular accelerations ``(−k_p·roll − k_d·roll rate, −k_p·pitch −
    k_d·pitch rate)``: roll and pitch held level."""
    return -kp * roll - kd * roll_rate, -kp * pitch - kd * pitch_rate


@dataclass(frozen=True)
class Tracking:
    """How the navigator turns its velocity into a command: the twist limits ``|v_x|, |v_y|,
    |ω_z|``, the heading gain (yaw rate per radian of heading error), the speed shaping (the
    cruise speed divided by ``1 + balance_gain·(|pitch rate| + |roll rate|)`` and slowed within
    ``goal_slowdown`` m of the goal), and, in the acceleration action mode, the tracking law's
    gains ``(k_v, k_ω)`` and ``(k_p, k_d)`` and the acceleration limits."""

    twist_limit: tuple[float, float, float] = (1.0, 1.0, 1.0)
    heading_gain: float = 1.5
    balance_gain: float = 2.0
    goal_slowdown: float = 2.0
    tracking_gain: tuple[float, float] = (4.0, 4.0)
    attitude_gain: tuple[float, float] = (40.0, 10.0)
    accel_limit: tuple[float, ...] | None = None


@dataclass(frozen=True)
class RouteRules:
    """With a route: how long (``block_seconds``, s) the distance left along it may stay within
    ``block_progress`` (m) of its best before the spot ahead is avoided, and ``headway``, the
    share of the nominal speed along the route below which a barrier that is not the last (the
    return clearance, the hazards) gives way."""

    block_seconds: float = 4.0
    block_progress: float = 0.25
    headway: float = 0.25

    def __post_init__(self) -> None:
        for name in ("block_seconds", "block_progress", "headway"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
