"""The world of ``ForestNav``: which forest a trip drives in, and its MuJoCo scene.

:func:`resolve_world` reads what ``ForestNav(world=...)`` was given (a preset, a config or a
drawn world), :func:`check_goal` refuses a goal the robot could never reach, and
:class:`ForestScene` is one drawn world with the robot at home in MuJoCo: the model and its
data, the odometry frame (the home base is its origin), and what the env reads off the scene
(the robot's state, its height over the terrain, the true clearance, the dead zone under it,
a contact with a tree).

Examples:
    >>> from cogrun.envs.forest.robots import ROBOTS
    >>> config, fixed = resolve_world("stones")
    >>> world = trip_world(config, fixed, seed=0, trip=0, density_jitter=0.25, goal=None,
    ...                    footprint=0.3)
    >>> scene = ForestScene(world, ROBOTS["vehicle"], physics_hz=400.0)
    >>> s = scene.state()
    >>> s.shape, bool(abs(s[0]) < 1e-9 and abs(s[1]) < 1e-9)   # at home: the origin
    ((12,), True)
"""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np

from cogrun.envs.forest.control import LowLevelController
from cogrun.envs.forest.robots import RobotConfig, robot_mjcf
from cogrun.envs.forest.world import PRESETS, World, WorldConfig, draw_world, world_mjcf

__all__ = ["ForestScene", "check_goal", "preset_name", "resolve_world", "rpy", "trip_world"]


def rpy(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch and yaw (rad) of the unit quaternion ``q = (w, x, y, z)``.

    Examples:
        >>> [round(v, 3) for v in rpy(np.array([math.cos(0.25), 0.0, 0.0, math.sin(0.25)]))]
        [0.0, 0.0, 0.5]
    """
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def resolve_world(world: str | WorldConfig | World) -> tuple[WorldConfig, World | None]:
    """``(config, fixed)`` of a preset name, a :class:`WorldConfig` or a drawn :class:`World`
    (``fixed``: that world, kept for every trip; ``None`` for a preset or a config, whose
    worlds are drawn). The config is validated.

    Examples:
        >>> config, fixed = resolve_world("leaves")
        >>> config == PRESETS["leaves"], fixed
        (True, None)
    """
    if isinstance(world, World):
        world.config.validate()
        return world.config, world
    if isinstance(world, str):
        if world not in PRESETS:
            raise ValueError(f"unknown world preset {world!r}; presets: {sorted(PRESETS)}")
        return PRESETS[world], None
    if not isinstance(world, WorldConfig):
        raise TypeError(f"world must be a preset name, a WorldConfig or a World, got "
                        f"{world!r}")
    world.validate()
    return world, None


def check_goal(world: World, footprint: float) -> None:
    """Refuses (``ValueError``) a goal outside ``world`` or closer to a tree or the fence than
    the robot's ``footprint``."""
    w, h = world.config.size
    goal = world.goal
    if not (0 <= goal[0] <= w and 0 <= goal[1] <= h):
        raise ValueError(f"goal {goal.tolist()} is outside the world [0, {w}] x [0, {h}]")
    if world.clearance(goal) < footprint:
        raise ValueError(
            f"goal {goal.tolist()} is inside a tree (or closer to a tree or the fence "
            f"than the robot's footprint {footprint} m): the robot could never reach it")


def trip_world(config: WorldConfig, fixed: World | None, seed: int, trip: int,
               density_jitter: float, goal: np.ndarray | None, footprint: float) -> World:
    """The world of one trip: a copy of ``fixed`` if there is one, else
    :func:`~cogrun.envs.forest.world.draw_world` of ``config`` for ``(seed, trip)`` (a pure
    function of them: a resumed life redraws it); ``goal`` (xy, world frame) overrides its
    goal, checked against it (:func:`check_goal`).

    Examples:
        >>> a = trip_world(PRESETS["stones"], None, 3, 1, 0.25, None, 0.3)
        >>> b = trip_world(PRESETS["stones"], None, 3, 1, 0.25, None, 0.3)
        >>> bool((a.trees == b.trees).all())
        True
    """
    if fixed is not None:
        world = copy.deepcopy(fixed)
    else:
        world = draw_world(config, seed, trip, density_jitter)
    if goal is not None:
        world.goal = goal.copy()
        check_goal(world, footprint)
    return world


def preset_name(config: WorldConfig) -> str:
    """The name of the preset ``config`` is, or ``"custom"``.

    Examples:
        >>> preset_name(PRESETS["rocky_path"]), preset_name(WorldConfig(tree_density=0.01))
        ('rocky_path', 'custom')
    """
    for name, preset in PRESETS.items():
        if preset == config:
            return name
    return "custom"


class ForestScene:
    """One drawn ``world`` in MuJoCo with ``robot`` standing at its home base.

    The odometry frame is the world's frame shifted to ``origin`` (home, on the terrain);
    states ``s`` are 12 entries: position, roll-pitch-yaw, linear velocity (odometry frame)
    and angular velocity (body frame) of the body.

    Args:
        world: the drawn world.
        robot: the robot's :class:`RobotConfig`.
        physics_hz: the physics rate (the MuJoCo timestep is its inverse).

    Attributes:
        world, xml, model, data: the world, its MJCF and the MuJoCo model and data.
        body, body_geom, support_geoms, tree_geoms: the robot's body and geom ids, and the
            ids of what a contact with is a collision (the trees and the fence).
        origin: the odometry frame's origin in the world, ``(x, y, z)``.
    """

    def __init__(self, world: World, robot: RobotConfig, physics_hz: float) -> None:
        home_z = world.height_at(*world.home)
        z0 = home_z + robot.nominal_height + 0.02
        xml = world_mjcf(world, robot_mjcf(robot, (*world.home, z0)), timestep=1.0 / physics_hz)
        self.world, self.xml = world, xml
        self.model = model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(model)
        self.body = model.body("robot").id
        self.body_geom = model.geom("body").id
        self.support_geoms = frozenset(model.geom(f"support{i}").id
                                       for i in range(len(robot.supports)))
        self.tree_geoms = np.array([model.geom(f"tree{i}").id for i in range(len(world.trees))]
                                   + [model.geom(f"wall{i}").id for i in range(4)],
                                   dtype=np.int64)  # what a contact with is a collision
        self.origin = np.array([*world.home, home_z])
        self._settled: mujoco.MjData | None = None

    # ------------------------------------------------------------------ what the env reads
    def state(self) -> np.ndarray:
        """The robot's state ``s`` now (odometry frame)."""
        d = self.data
        q = d.qpos
        roll, pitch, yaw = rpy(q[3:7])
        pos = q[0:3] - self.origin
        return np.concatenate([pos, (roll, pitch, yaw), d.qvel[0:3], d.qvel[3:6]])

    def height(self, s: np.ndarray) -> float:
        """The body centre's height above the terrain at the state ``s``."""
        o = self.origin
        wx, wy = s[0] + o[0], s[1] + o[1]
        return float(s[2] + o[2] - self.world.height_at(wx, wy))

    def clearance(self, s: np.ndarray) -> float:
        """True distance from the body centre to the nearest tree surface or the fence."""
        return self.world.clearance((s[0] + self.origin[0], s[1] + self.origin[1]))

    def dead_zone(self, s: np.ndarray) -> int:
        """The index of the dead zone under the body at the state ``s`` (-1: firm ground)."""
        world = self.world
        return world.inside(world.dead_zones, (s[0] + self.origin[0], s[1] + self.origin[1]))

    def touching_tree(self) -> bool:
        """Whether the body touches a tree or the fence now."""
        d = self.data
        if d.ncon == 0 or len(self.tree_geoms) == 0:
            return False
        geoms = d.contact.geom[: d.ncon]
        mine = (geoms == self.body_geom).any(1)
        trees = np.isin(geoms, self.tree_geoms).any(1)
        return bool((mine & trees).any())

    # ------------------------------------------------------------------ driving it
    def push(self, wrench: np.ndarray, steps: int) -> None:
        """``steps`` physics steps with ``wrench`` (world frame) on the body."""
        model, d = self.model, self.data
        d.xfrc_applied[self.body] = wrench
        for _ in range(steps):
            mujoco.mj_step(model, d)

    def settle(self, controller: LowLevelController, hold: np.ndarray, fast_steps: int,
               physics_per_fast: int) -> None:
        """Lets the springs take the robot's weight (``fast_steps`` of ``controller`` told
        ``hold``, still) and keeps the settled data: every trip starts from it
        (:meth:`restart`, warm starts included), so a rebuilt world and a reset one give the
        same trip to the last bit."""
        mujoco.mj_forward(self.model, self.data)
        controller.bind(self.model, self.data, self.support_geoms)
        controller.reset()
        for _ in range(fast_steps):
            self.push(controller.wrench(self.state(), hold, False), physics_per_fast)
        self.data.xfrc_applied[self.body] = 0.0
        self._settled = copy.copy(self.data)

    def restart(self) -> None:
        """Puts the robot back where :meth:`settle` left it."""
        if self._settled is None:
            raise RuntimeError("the scene has not settled yet: call settle() first")
        mujoco.mj_copyData(self.data, self.model, self._settled)
