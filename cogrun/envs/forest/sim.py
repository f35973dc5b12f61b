"""``ForestSim``: the simulated forest trip under :class:`~cogrun.envs.forest.ForestNav`.

It is the robot and its world in MuJoCo: the rates, the trip's world (drawn per episode or
kept), the physics at every fast sub-step with the low-level controller, what the robot senses
(the rangefinder, the runtime map's feed, ``d_min``), the trip's keys, record and reward, and
the cameras. :class:`~cogrun.envs.forest.ForestNav` adds what the env contract
(:mod:`cogrun.envs.contract`) asks of a robot: the safety set, the blending envelope, the
Rational-Agent, the shield model, the perception protocol and the supervisor hook. A robot env
that talks to real hardware keeps the same contract with its own sensing in place of this one.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from cogrun.checks import check_integer
from cogrun.envs.forest.control import LowLevelController
from cogrun.envs.forest.render import ForestCameras, depth_feature
from cogrun.envs.forest.robots import RobotConfig, robot_for
from cogrun.envs.forest.scene import ForestScene, check_goal, preset_name, resolve_world, trip_world
from cogrun.envs.forest.sensing import ForestPerception
from cogrun.envs.forest.settings import Rates, Sensing, WorldDraw
from cogrun.envs.forest.trip import ForestReward, Trip, observation_keys, trip_specs
from cogrun.envs.forest.world import World, WorldConfig
from cogrun.envs.random_state import RandomStateMixin

__all__ = ["ForestSim"]


class ForestSim(RandomStateMixin, EnvBase):
    """The simulated trip of a ground robot in a seeded forest, sub-stepping at ``fast_hz``:
    the base of :class:`~cogrun.envs.forest.ForestNav`, whose docstring lists the arguments."""

    def __init__(
        self,
        *,
        robot: str | RobotConfig = "vehicle",
        world: str | WorldConfig | World = "stones",
        action_mode: str = "twist",
        rates: Rates | None = None,
        sensing: Sensing | None = None,
        draw: WorldDraw | None = None,
        reward_weights: dict[str, float] | None = None,
        max_steps: int = 2400,
        safety_bounds: dict[str, tuple[float, float]] | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(batch_size=torch.Size([]))
        robot = robot_for(robot, safety_bounds)
        if action_mode not in ("twist", "acceleration"):
            raise ValueError(f"action_mode must be 'twist' or 'acceleration', got "
                             f"{action_mode!r}")
        check_integer(max_steps, "max_steps", 1)
        rates = Rates() if rates is None else rates
        sensing = Sensing() if sensing is None else sensing
        draw = WorldDraw() if draw is None else draw
        self.rates, self.sensing, self.draw = rates, sensing, draw
        self.physics_per_fast, self.substeps = rates.physics_per_fast, rates.substeps
        self.fast_per_scan = rates.fast_per_scan
        self.robot, self.action_mode = robot, action_mode
        self.perception_mode = sensing.perception
        self.physics_hz, self.fast_hz = float(rates.physics_hz), float(rates.fast_hz)
        self.frequency = float(rates.learning_hz)
        rays, features = sensing.rays, sensing.features
        self.rays, self.ray_range, self.features = rays, float(sensing.ray_range), features
        self.world_per_episode = draw.per_episode
        self.density_jitter = float(draw.density_jitter)
        self.max_steps, self.depth_size = max_steps, sensing.depth_size
        goal = draw.goal
        self._goal_override = None if goal is None else np.asarray(goal, dtype=np.float64)
        self.reward = ForestReward.for_robot(robot, action_mode, max_steps, reward_weights)
        self.reward_weights = self.reward.weights
        self.activation_weight = self.reward_weights["rational_activation"]
        self.safety_set = robot.safety_set()
        self.emergency_action = torch.zeros(3 if action_mode == "twist" else 6)
        self.supervisor = None
        limit = robot.twist_limit if action_mode == "twist" else robot.accel_limit
        (self.observation_spec, self.action_spec, self.reward_spec,
         self.done_spec) = trip_specs(features, torch.tensor(limit, dtype=torch.float32))
        self._low = self.action_spec.space.low.numpy().astype(np.float64)
        self._high = self.action_spec.space.high.numpy().astype(np.float64)
        self.controller = LowLevelController(robot, action_mode, self.fast_hz)
        self.memory = bool(sensing.memory)
        self.perception = ForestPerception.of_robot(robot, rays, self.ray_range, features,
                                                    self.memory, self.fast_hz,
                                                    sensing.map_options)
        self.runtime_map = self.perception.runtime_map
        self._use_world(world)
        if self._fixed_world is not None and self._goal_override is not None:
            fixed = copy.copy(self._fixed_world)  # a given world with a goal: refuse a bad one
            fixed.goal = self._goal_override
            check_goal(fixed, robot.footprint)
        self.world: World | None = None  # (drawn at the first reset, with the scene and the rest)
        self.model = self.scene = self.cameras = self._origin = self._trip = None
        self._pending_world = True
        self.set_seed(seed)

    def _use_world(self, world: str | WorldConfig | World) -> None:
        self._world_config, self._fixed_world = resolve_world(world)
        self.controller.friction = self._world_config.friction  # the traction it can count on

    def set_world(self, world: str | WorldConfig | World) -> None:
        """Switches the world (a preset, a config, or a drawn :class:`World` kept for every
        episode) from the next reset on: the specs, and so the learner, stay as they are (the
        paper's non-stationary transfer)."""
        self._use_world(world)
        self._pending_world = True

    def position(self) -> np.ndarray:
        """The robot's ``(x, y)`` in the forest's own frame (``world.trees``, ``world.home``,
        ``world.goal``): odometry plus home, for plotting where a trip went.

        Examples:
            >>> from cogrun.envs import ForestNav
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> _ = env.reset()
            >>> bool(np.allclose(env.position(), env.world.home, atol=0.05))
            True
        """
        s = self.scene.state()
        return np.array([s[0] + self._origin[0], s[1] + self._origin[1]])

    @property
    def origin(self) -> np.ndarray | None:
        """The odometry frame's origin in the forest's frame, ``(x, y, z)`` (home, on the
        terrain) as a read-only array; ``None`` before the first reset.

        Examples:
            >>> from cogrun.envs import ForestNav
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> env.origin is None
            True
            >>> _ = env.reset()
            >>> bool(np.allclose(env.origin[:2], env.world.home))
            True
        """
        if self._origin is None:
            return None
        view = self._origin.view()
        view.flags.writeable = False
        return view

    def _build(self) -> None:
        trip = self._episode if self.world_per_episode else 0  # (seed, trip): a resumed life
        world = trip_world(self._world_config, self._fixed_world, self._seed, trip,  # redraws it
                           self.density_jitter, self._goal_override, self.robot.footprint)
        self.scene = scene = ForestScene(world, self.robot, self.physics_hz)
        self.world, self.xml, self.model, self.data = world, scene.xml, scene.model, scene.data
        self._origin = scene.origin
        self.perception.new_forest(world)
        self.cameras = ForestCameras(scene.model, scene.data, self.depth_size)
        hold = np.zeros(self.action_spec.shape[-1])  # the springs take the weight, held still
        scene.settle(self.controller, hold, int(0.3 * self.fast_hz), self.physics_per_fast)
        self._pending_world = False

    def forget(self) -> None:
        """Clears the runtime map: everything sensed and felt in this forest so far."""
        self.perception.forget()

    def _feature(self) -> np.ndarray:
        if self.perception_mode == "rangefinder":
            return self.perception.rangefinder.feature()
        return depth_feature(self.render_depth(), self.features, self.ray_range)

    def _safety_state(self, s: np.ndarray, height: float | None = None) -> np.ndarray:
        """``[d_min, h, pitch rate, roll rate]`` at the state ``s``: ``d_min`` the
        braking-aware room of the perceived points and the remembered hazards (computed at
        every fast sub-step while a coordinator supervises)."""
        h = self.scene.height(s) if height is None else height
        return np.array([self.perception.d_min(s), h, s[10], s[9]])

    def _observe(self, s: np.ndarray) -> TensorDict:
        return observation_keys(s, self._feature(), self.perception.goal_odom,
                                self._safety_state(s))

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        self._episode += 1
        if self._pending_world or (self.world_per_episode and self._fixed_world is None):
            self._build()
        else:
            self.scene.restart()
        self._trip = Trip(self.world.seed, preset_name(self._world_config), self.max_steps,
                          self.robot, self.perception.goal_odom)
        self.reward.reset(self.action_spec.shape[-1])
        self.controller.reset()
        self.perception.scan(self.scene)
        s = self.scene.state()
        return self._trip.first_keys(self._observe(s), self.scene.clearance(s))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach()
        a_learn = action.cpu().numpy().astype(np.float64).reshape(-1)
        trip, scene = self._trip, self.scene
        trip.begin_step()
        s, height = scene.state(), None  # (the height of s, once the fall check has it)
        for _ in range(self.substeps):
            s, height = self._fast_step(s, height, a_learn)
            if trip.ended:
                break
        trip.steps += 1
        self.perception.scan(scene)
        out = self._observe(s)
        terms, reward = self.reward(s, action.numpy().reshape(-1).astype(np.float64),
                                    scene.height(s), self.perception.rangefinder.nearest(s),
                                    self.perception.goal_odom, trip.steps,
                                    trip.events["loss_of_balance"])
        return trip.end_step(out, terms, reward, trip.steps / self.frequency)

    def _fast_step(self, s: np.ndarray, height: float | None, a_learn: np.ndarray
                   ) -> tuple[np.ndarray, float]:
        """One fast step from the state ``s`` (its ``height``, if known): a scan when one is
        due, the supervisor's (or the learning) action through the low-level controller, the
        physics, proprioception, and the trip's record; the new state and its height."""
        trip, scene = self._trip, self.scene
        # a scan per perception period (the one at a step boundary is made at step end)
        if trip.fast_count % self.fast_per_scan == 0 and trip.fast_count % self.substeps:
            self.perception.scan(scene)
        trip.fast_count += 1
        a = self._command(s, height, a_learn)
        zone = scene.dead_zone(s)
        scene.push(self.controller.wrench(s, a, zone >= 0), self.physics_per_fast)
        s1 = scene.state()
        if self.runtime_map is not None:  # proprioception: asked for against achieved
            ax, ay = self.controller.demand
            self.runtime_map.feel(s1, (ax - (s1[6] - s[6]) * self.fast_hz,
                                       ay - (s1[7] - s[7]) * self.fast_hz))
        return s1, trip.record(scene, s1, zone)

    def _command(self, s: np.ndarray, height: float | None, a_learn: np.ndarray) -> np.ndarray:
        """The action applied at this fast step: the supervisor's (else the learning one),
        within the action bounds; a non-finite command never reaches the motors."""
        if self.supervisor is not None:
            a = self.supervisor(self._safety_state(s, height), s, a_learn)
            a = np.asarray(a, dtype=np.float64).reshape(-1)
        else:
            a = a_learn
        a = np.minimum(np.maximum(a, self._low), self._high)
        return a if np.isfinite(a).all() else np.zeros_like(a)

    def summary(self) -> dict:
        """The current episode: collisions (onsets), loss_of_balance, dead_zone_encounters
        (distinct dead zones entered) and dead_zones_met (their indices in
        ``world.dead_zones``: a scorer's view, never the robot's), goal_reached, time_to_goal
        (s), min_obstacle_distance (m), steps, time; with memory, hazards (how many the
        runtime map remembers)."""
        if self._trip is None:
            raise RuntimeError("no episode yet: reset the env first")
        summary = self._trip.report()
        if self.runtime_map is not None:
            summary["hazards"] = len(self.runtime_map.hazards)
        return summary

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the sequence of worlds (rebuilt at the next reset) and restarts it."""
        self._seed = int(np.random.SeedSequence(seed).entropy) if seed is None else int(seed)
        self._episode = -1
        self._pending_world = True

    def render_depth(self) -> np.ndarray:
        """The forward depth camera (``eye``), metres, ``depth_size`` pixels."""
        return self.cameras.depth()

    def render(self, width: int = 480, height: int = 320) -> np.ndarray:
        """An RGB frame from the chase camera (MuJoCo offscreen, ``MUJOCO_GL=egl``; after a
        reset)."""
        return self.cameras.rgb(width, height)

    def close(self, *, raise_if_closed: bool = True) -> None:
        cameras = getattr(self, "cameras", None)
        if cameras is not None:
            cameras.close()
        super().close(raise_if_closed=raise_if_closed)
