"""What ``ForestNav``'s robot senses and knows of its forest.

:class:`Rangefinder` casts the robot's 360° fan of rays at the trees and the fence
(``mujoco.mj_multiRay``) and keeps what the latest scan saw: the ranges, the obstacle points in
the odometry frame, and the rays' ends.
:class:`ForestPerception` is what the robot knows: the latest scan, the runtime map it keeps of
the forest (memory) and its goal; the braking-aware ``d_min`` of what it knows; the perception
protocol its Rational-Agent reads (``obstacles()``, ``goal()``, ``runtime_map``).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from cogrun.envs.forest.robots import RobotConfig
from cogrun.envs.forest.scene import ForestScene, rpy
from cogrun.envs.forest.shield import BrakingRoom
from cogrun.envs.forest.world import World
from cogrun.navigation import RuntimeMap

__all__ = ["MAP_MARGIN", "ForestPerception", "Rangefinder"]

MAP_MARGIN = (10.0, 12.0)  # m the runtime map reaches beyond home and goal (x, y)


class Rangefinder:
    """A horizontal 360° fan of ``rays`` rays up to ``ray_range`` from ``sensor_height`` above
    the body centre, seeing the trees and the fence only (geom group 1), and its feature:
    the ranges min-pooled into ``features`` sectors, divided by the range.

    After :meth:`scan`: ``ranges`` (``[rays]``, a miss reads ``ray_range``), ``points`` (the
    hits, ``[N, 2]``, odometry frame; no points before the first scan), ``sensor`` (the
    sensor's xy, odometry frame) and ``hit`` (which rays hit).

    Examples:
        >>> finder = Rangefinder(rays=8, ray_range=4.0, features=4, sensor_height=0.2)
        >>> finder.points.shape, finder.nearest(np.zeros(12))   # nothing seen yet
        ((0, 2), 4.0)
        >>> finder.ranges = np.array([4.0, 4.0, 1.0, 4.0, 4.0, 2.0, 4.0, 4.0])
        >>> finder.feature().tolist()
        [1.0, 0.25, 0.5, 1.0]
    """

    def __init__(self, rays: int, ray_range: float, features: int, sensor_height: float) -> None:
        if rays % features:
            raise ValueError(f"rays ({rays}) must be a multiple of features ({features})")
        self.rays, self.ray_range, self.features = rays, float(ray_range), features
        self.sensor_height = float(sensor_height)
        self.angles = np.linspace(-math.pi, math.pi, rays, endpoint=False)  # from the heading
        self._geomgroup = np.array([0, 1, 0, 0, 0, 0], dtype=np.uint8)  # trees only
        self._ray_id = np.zeros(rays, dtype=np.int32)
        self._ray_dist = np.zeros(rays, dtype=np.float64)
        self.points = np.zeros((0, 2))
        self.ranges = np.full(rays, self.ray_range)
        self.sensor = np.zeros(2)
        self.hit = np.zeros(rays, dtype=bool)
        self._directions = np.zeros((rays, 3))

    def scan(self, model: mujoco.MjModel, data: mujoco.MjData, body: int,
             origin: np.ndarray) -> None:
        """Casts the fan from the robot ``body`` (its own geoms unseen) in ``data``;
        ``origin``: the odometry frame's origin in the world."""
        yaw = rpy(data.qpos[3:7])[2]
        a = self.angles + yaw
        vec = np.zeros((self.rays, 3))
        vec[:, 0], vec[:, 1] = np.cos(a), np.sin(a)
        pnt = data.qpos[0:3] + np.array([0.0, 0.0, self.sensor_height])
        mujoco.mj_multiRay(model, data, pnt, vec.reshape(-1), self._geomgroup, 1, body,
                           self._ray_id, self._ray_dist, None, self.rays, self.ray_range)
        dist = self._ray_dist.copy()
        hit = (self._ray_id >= 0) & (dist >= 0) & (dist <= self.ray_range)
        self._place(dist, hit, pnt[:2] - origin[:2], vec)

    def take(self, ranges: np.ndarray, sensor: np.ndarray, yaw: float) -> None:
        """A scan measured elsewhere (a robot's): ``ranges`` along this fan's rays (``[rays]``;
        ``ray_range`` or more: no return) from ``sensor`` (xy, odometry frame) with the robot
        heading ``yaw``.

        Examples:
            >>> finder = Rangefinder(rays=4, ray_range=4.0, features=2, sensor_height=0.2)
            >>> finder.take(np.array([4.0, 1.0, 4.0, 4.0]), np.zeros(2), 0.0)
            >>> finder.points.round(6).tolist(), finder.feature().tolist()   # ray 1: −π/2
            ([[0.0, -1.0]], [0.25, 1.0])
        """
        a = self.angles + yaw
        vec = np.zeros((self.rays, 3))
        vec[:, 0], vec[:, 1] = np.cos(a), np.sin(a)
        dist = np.asarray(ranges, dtype=np.float64).copy()
        self._place(dist, dist < self.ray_range, np.asarray(sensor, dtype=np.float64), vec)

    def _place(self, dist: np.ndarray, hit: np.ndarray, sensor: np.ndarray,
               vec: np.ndarray) -> None:
        dist[~hit] = self.ray_range
        self.ranges, self.hit, self._directions = dist, hit, vec
        self.points = sensor + dist[hit, None] * vec[hit, :2]
        self.sensor = sensor

    def ends(self) -> np.ndarray:
        """Every ray's end in the latest scan, ``[rays, 2]`` (odometry frame; a miss: the
        range's end)."""
        return self.sensor + self.ranges[:, None] * self._directions[:, :2]

    def nearest(self, s: np.ndarray) -> float:
        """The plain distance from the position in the state ``s`` to the nearest point of the
        latest scan (``ray_range`` when it saw none): what path safety's reward reads."""
        pts = self.points
        if len(pts) == 0:
            return self.ray_range
        diff = pts - s[:2]
        return float(np.sqrt((diff * diff).sum(1)).min())

    def feature(self) -> np.ndarray:
        """The latest ranges min-pooled into ``features`` sectors, divided by the range."""
        sectors = self.ranges.reshape(self.features, -1).min(1)
        return sectors / self.ray_range


class ForestPerception:
    """What the robot knows of its forest: the ``rangefinder``'s latest scan (its points
    stay put in the odometry frame between scans), the ``runtime_map`` it keeps of the forest
    (``None``: a memoryless robot) and the goal, and the braking-aware ``d_min`` of them
    (``braking``: the perceived points and the remembered hazards' rims).

    Memory. Every scan's points are placed in the map by odometry, and at every fast step the
    robot's proprioception is fed to it (by ``ForestNav``): its state and the shortfall of the
    acceleration its low-level controller asked for against the acceleration achieved (what
    the IMU and leg or wheel odometry measure), from which the map marks soft ground it drives
    over and holes that tilt it (:meth:`RuntimeMap.feel`). The world's dead zones and holes
    are never handed to it. ``d_min`` counts the remembered hazards' rims as obstacles
    (negative inside one), so the Coordinator hands over before the robot re-enters a hazard
    it has met, and the Rational-Agent plans its route on the map. The map persists across
    trips in the same forest (:meth:`new_forest` keeps it, also a map restored from a
    checkpoint) and is cleared when the forest changes or by :meth:`forget`.

    Examples:
        >>> finder = Rangefinder(rays=8, ray_range=4.0, features=4, sensor_height=0.2)
        >>> known = ForestPerception(finder, BrakingRoom(brake=2.0, ray_range=4.0))
        >>> known.obstacles().shape, known.d_min(np.zeros(12))   # nothing seen, at rest
        ((0, 2), 4.0)
    """

    def __init__(self, rangefinder: Rangefinder, braking: BrakingRoom, runtime_map=None) -> None:
        self.rangefinder, self.braking, self.runtime_map = rangefinder, braking, runtime_map
        self.goal_odom = np.zeros(2)

    @classmethod
    def of_robot(cls, robot: RobotConfig, rays: int, ray_range: float, features: int,
                 memory: bool, fast_hz: float, map_options: dict | None = None
                 ) -> ForestPerception:
        """What ``robot`` knows with a fan of ``rays`` rays up to ``ray_range`` (pooled into
        ``features`` sectors): its ``d_min`` brakes at the weaker of its forward and lateral
        acceleration limits, as it may close on a point sideways; with ``memory``, a
        :class:`~cogrun.navigation.runtime_map.RuntimeMap` (keywords ``map_options``) fed at
        ``fast_hz``, one object for a life (:meth:`new_forest` re-centres it).

        Examples:
            >>> from cogrun.envs.forest.robots import ROBOTS
            >>> known = ForestPerception.of_robot(ROBOTS["quadruped"], 192, 8.0, 24, True, 200.0)
            >>> known.braking.brake, known.runtime_map is not None
            (2.0, True)
        """
        runtime_map = None
        if memory:
            runtime_map = RuntimeMap((-1.0, 1.0, -1.0, 1.0),
                                     **{"dt": 1.0 / fast_hz, **(map_options or {})})
        return cls(Rangefinder(rays, ray_range, features, robot.sensor_height),
                   BrakingRoom(min(robot.accel_limit[0], robot.accel_limit[1]), ray_range),
                   runtime_map)

    def obstacles(self) -> np.ndarray:
        """The obstacle points of the latest scan, ``[N, 2]``, odometry frame."""
        return self.rangefinder.points

    def goal(self) -> np.ndarray:
        """The goal in the odometry frame (what the robot's mission gives it)."""
        return self.goal_odom

    def goal_distance(self, state):
        """The straight-line distance from the position in ``state`` (``[..., 12]``, odometry
        frame; a tensor or an array) to the goal."""
        gx, gy = (float(v) for v in self.goal_odom)
        return ((state[..., 0] - gx) ** 2 + (state[..., 1] - gy) ** 2) ** 0.5

    def new_forest(self, world: World) -> None:
        """The goal of ``world`` and a runtime map for it: an empty one reaching past home
        and goal for a new forest, the same map for the same forest."""
        goal = world.goal - world.home
        gx, gy = (float(v) for v in goal)
        self.new_site(goal, repr((world.seed, dataclasses.astuple(world.config),
                                            round(gx, 6), round(gy, 6))))

    def new_site(self, goal: np.ndarray, label: str) -> None:
        """The ``goal`` (odometry frame) of a site named ``label`` and a runtime map for it: an
        empty one reaching past home (the origin) and goal for a new site, the same map for
        the same ``label`` (also a map restored from a checkpoint)."""
        self.goal_odom = np.asarray(goal, dtype=np.float64)
        m = self.runtime_map
        if m is None or label == m.label:
            return
        gx, gy = (float(v) for v in self.goal_odom)
        m.recenter((min(0.0, gx) - MAP_MARGIN[0], max(0.0, gx) + MAP_MARGIN[0],
                    min(0.0, gy) - MAP_MARGIN[1], max(0.0, gy) + MAP_MARGIN[1]), label)

    def forget(self) -> None:
        """Clears the runtime map: everything sensed and felt in this forest so far."""
        if self.runtime_map is not None:
            self.runtime_map.clear()

    def scan(self, scene: ForestScene) -> None:
        """A rangefinder scan from the robot in ``scene``, every ray's end placed in the
        map by odometry (a miss: the range's end)."""
        finder = self.rangefinder
        finder.scan(scene.model, scene.data, scene.body, scene.origin)
        self._map_scan()

    def take_scan(self, ranges: np.ndarray, sensor: np.ndarray, yaw: float) -> None:
        """A robot's scan (:meth:`Rangefinder.take`), placed in the map as :meth:`scan` places
        a simulated one."""
        self.rangefinder.take(ranges, sensor, yaw)
        self._map_scan()

    def _map_scan(self) -> None:
        finder = self.rangefinder
        if self.runtime_map is not None:
            self.runtime_map.add_scan(finder.sensor, finder.ends(), finder.hit)

    def d_min(self, s: np.ndarray) -> float:
        """The braking-aware ``d_min`` at the state ``s``
        (:func:`~cogrun.envs.forest.shield.braking_room` of the perceived points and the
        remembered hazards)."""
        hazards = None if self.runtime_map is None else self.runtime_map.hazards
        return self.braking(self.rangefinder.points, hazards, s)
