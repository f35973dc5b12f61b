"""``ForestNav``: a ground robot in a procedurally generated wild forest (paper "Experiment").

The robot (``robot="quadruped"`` or ``"vehicle"``, :mod:`cogrun.envs.forest_robots`) drives
from its home base to a goal about 30 m away through a seeded forest
(:mod:`cogrun.envs.forest_world`): trees it perceives only through its onboard rangefinder,
rough terrain with swales, leaf-covered holes that only proprioception notices, and dead zones
of soft ground that slow it to a crawl.

Rates (docs/design.md, "Multi-rate execution"): physics at ``physics_hz`` (400 Hz by default, two
steps per fast step: the paper's 500 Hz state estimator beside a 200 Hz coordinator is a
real-robot figure whose ratio is not an integer; any integer multiple of ``fast_hz`` works);
the fast step at ``fast_hz`` (200 Hz), where the low-level controller
and the coordinator's supervisor run; the learning step at ``learning_hz`` (20 Hz). The
rangefinder is cast at ``perception_hz`` (the learning rate by default) with
``mujoco.mj_multiRay``; between scans the perceived points stay put in the odometry frame
and ``d_min`` is recomputed from them at every fast step, as an onboard obstacle buffer does.

Keys (odometry frame: the home base is the origin, x towards the goal):

* ``state`` s ∈ R¹²: position, roll-pitch-yaw, linear velocity (odometry frame) and angular
  velocity (body frame) of the body;
* ``perception`` z ∈ R²⁴: the rangefinder fan min-pooled into sectors, divided by the range
  (``perception="depth"``: the forward depth camera through a fixed column-min encoder);
* ``observation`` o = [s, z, goal in the body frame (2)];
* ``safety_state`` = [d_min, h, pitch rate, roll rate] (robot's ``safety_set()`` uses some),
  where ``d_min`` is the braking-aware distance to the perceived obstacle points: each point's
  distance less the stopping distance ``v_c² / (2 a)`` at the speed ``v_c`` closing on it
  (``a`` the robot's weaker horizontal acceleration limit, forward or lateral), so a robot
  closing fast leaves the safety set early enough for the Rational-Agent to stop it (a fixed
  0.55 m is not enough at 1.4 m/s);
* ``("reward_terms", name)`` for sta, pathsafety, goaldistance, velocity, jerk and their
  weighted sum in ``reward`` (the rational-activation term, ξ₄ = ``env.activation_weight``,
  comes from the ``SafetyCoordinator``); and ``fall``, on the step that loses balance only:
  that step's reward once for every step left in the trip (a fallen robot stays where it fell
  until the trip's time is up). Every other term is negative, so without it ending the trip by
  falling would be worth more to a learner than driving on (weight 1; 0 turns it off);
* ``("events", name)`` for collision, loss_of_balance, dead_zone, goal_reached during the
  step (a collision is a contact with a tree or with the fence around the world);
  ``("metrics", "obstacle_distance")`` (true distance from the body centre to the nearest tree
  surface or the fence, minimum over the step) and ``("metrics", "time")``.

A loss of balance (tilt beyond ``tip_angle`` or the body down at ``fall_height``) or reaching
the goal (within 1 m) ends the episode; ``env.summary()`` reports the episode.

Examples:
    >>> env = ForestNav(robot="vehicle", seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape, td["next", "safety_state"].shape
    (torch.Size([3, 38]), torch.Size([3, 4]))
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any, ClassVar

import mujoco
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from cogrun.checks import check_integer
from cogrun.envs.forest_robots import ROBOTS, RobotConfig, robot_mjcf
from cogrun.envs.forest_world import PRESETS, World, WorldConfig, draw_world, world_mjcf
from cogrun.envs.gym_adapter import TorchRLGymEnv
from cogrun.envs.scalars import flag, scalar
from cogrun.safety import SafetyEnvelope, SafetySet, safety_envelope

__all__ = ["EVENTS", "REWARD_TERMS", "ForestNav", "ForestNavGym"]

EVENTS = ("collision", "loss_of_balance", "dead_zone", "goal_reached")
REWARD_TERMS = ("sta", "pathsafety", "goaldistance", "velocity", "jerk", "fall")
GOAL_RADIUS = 1.0
RETURN_MARGIN = 0.1  # m restored beyond the safety set's d_min bound (rational_agent)
BLEND_BAND = 1.0  # m beyond the d_min bound within which η rises (blending_envelope)
MAP_MARGIN = (10.0, 12.0)  # m the runtime map reaches beyond home and goal (x, y)
_EPS = 0.1  # ε of R_ps and R_vel


def _rpy(q: np.ndarray) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class _Run:
    """The mutable state of the running episode (a plain object: attribute writes on an
    ``EnvBase``, an ``nn.Module``, cost microseconds each, and the fast loop makes many)."""

    __slots__ = (
        "dead_zones_met",
        "demand",
        "fast_count",
        "integral",
        "points",
        "prev_action",
        "ranges",
        "steps",
        "summary",
        "touching",
    )


def _ratio(high: float, low: float, names: str) -> int:
    r = high / low
    if r < 1 or abs(r - round(r)) > 1e-9:
        raise ValueError(f"{names} must be an integer multiple, got {high} and {low}")
    return round(r)


_NO_HAZARDS = np.zeros((0, 3))


def braking_room(points: np.ndarray, hazards: np.ndarray, s: np.ndarray, brake: float,
                 ray_range: float) -> float:
    """The braking-aware ``d_min`` (the safety state's first entry): ``min_i (r_i −
    max(0, v·(o_i − p)/r_i)² / (2a))`` over the perceived ``points`` ``o_i`` (rows ``(x, y)``)
    and the remembered ``hazards`` (rows ``(x, y, ρ)``: ``r_i`` the distance to a hazard's
    rim, negative inside it), with ``p`` and ``v`` the position and velocity in ``s``: the room
    left after braking at ``brake`` from the speed closing on each point; and never more than
    ``ray_range − |v|²/(2a)``, the room left inside the sensor's range (what lies beyond it is
    unknown: faster than it can stop within what it sees, a robot has left S).

    This is the reference form in numpy; the env computes it with a compiled loop (numba)
    when it can. Both use the same plain products and sums, so they agree to the bit (the
    tests check it); a matrix product would round through fused multiply-adds instead.

    Examples:
        >>> s = np.zeros(12); s[6] = 2.0                   # 2 m/s along x
        >>> braking_room(np.array([[3.0, 0.0]]), np.zeros((0, 3)), s, 4.0, 10.0)  # 3 − 4/8
        2.5
    """
    px, py, vx, vy = float(s[0]), float(s[1]), float(s[6]), float(s[7])
    room = ray_range - (vx * vx + vy * vy) / (2.0 * brake)
    for rows, rims in ((points, False), (hazards, True)):
        if not len(rows):
            continue
        dx, dy = rows[:, 0] - px, rows[:, 1] - py
        r = np.sqrt(dx * dx + dy * dy)
        closing = np.maximum((dx * vx + dy * vy) / np.maximum(r, 1e-9), 0.0)
        if rims:
            r = r - rows[:, 2]
        least = float((r - closing * closing / (2.0 * brake)).min())
        room = least if least != least or least < room else room  # a NaN stays NaN
    return room


def _braking_room_loop(points, hazards, px, py, vx, vy, brake, ray_range):  # pragma: no cover
    """:func:`braking_room` as one loop over the rows (compiled by numba: no temporaries). A
    NaN anywhere gives NaN on both: a state that is not a number is never inside S."""
    room = ray_range - (vx * vx + vy * vy) / (2.0 * brake)
    for rows, rims in ((points, False), (hazards, True)):
        for i in range(rows.shape[0]):
            dx, dy = rows[i, 0] - px, rows[i, 1] - py
            r = math.sqrt(dx * dx + dy * dy)
            closing = max((dx * vx + dy * vy) / max(r, 1e-9), 0.0)
            if rims:
                r = r - rows[i, 2]
            value = r - closing * closing / (2.0 * brake)
            if value != value or value < room:
                room = value
    return room


_ROOM_KERNEL: Any = False  # False: not built yet; None: numba unavailable


def _room_kernel():
    """The compiled :func:`_braking_room_loop` (built on first use; None without numba)."""
    global _ROOM_KERNEL
    if _ROOM_KERNEL is False:
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a dependency
            _ROOM_KERNEL = None
        else:
            _ROOM_KERNEL = numba.njit(nogil=True, cache=True)(_braking_room_loop)
    return _ROOM_KERNEL


class ForestNav(EnvBase):
    """A ground robot navigating an unknown wild forest, sub-stepping for the coordinator.

    Args:
        robot: ``"quadruped"``, ``"vehicle"`` or a :class:`RobotConfig`.
        world: a world preset (``"stones"``, ``"leaves"``, ``"rocky_path"``), a
            :class:`WorldConfig`, or a drawn :class:`World` (kept for every episode); switch it
            between episodes with :meth:`set_world`.
        action_mode: ``"twist"`` (``[v_x, v_y, ω_z]`` for the low-level controller) or
            ``"acceleration"`` (a 6-DoF body acceleration; adds the jerk term, ξ₆ = 0.0002).
        perception: ``"rangefinder"`` (default) or ``"depth"`` (the learning feature z from
            the forward depth camera; the safety state and the navigator keep the rangefinder).
        physics_hz, fast_hz, learning_hz, perception_hz: the rates (integer ratios).
        rays, ray_range, features: the rangefinder fan (360°) and the size of z.
        world_per_episode: draw a new world (and tree density, ±``density_jitter``) each
            episode; ``False`` keeps the first one.
        goal: override the goal (xy, world frame); a goal inside or touching a tree is refused.
        reward_weights: override the preset's ξ (keys of ``REWARD_TERMS``).
        max_steps: learning steps before truncation.
        depth_size: the depth camera's image (rows, columns).
        safety_bounds: rows over the robot's safety set, ``{name: (lower, upper)}`` on the
            safety state ``[d_min, h, pitch_rate, roll_rate]`` (see
            :meth:`RobotConfig.with_safety_bounds`): e.g. ``{"roll_rate": (-1, 1),
            "pitch_rate": (-1, 1)}`` on the quadruped, whose paper set (d_min, h) does not see
            a tilt.
        memory: keep a :class:`~cogrun.modules.runtime_map.RuntimeMap` (``runtime_map``) of
            what the robot senses and feels, for the trips of one forest (see "Memory" below);
            ``False``: a memoryless robot (no remembered hazards, no route).
        map_options: keyword arguments of the map (``cell``, ``zone_radius``, ...).
        seed: seeds the worlds (and nothing else: the physics is deterministic).

    Memory. Every scan's points are placed in the map by odometry, and at every fast step the
    robot's proprioception is fed to it: its state and the shortfall of the acceleration its
    low-level controller asked for against the acceleration achieved (what the IMU and leg or
    wheel odometry measure), from which the map marks soft ground it drives over and holes
    that tilt it (:meth:`RuntimeMap.feel`). The world's dead zones and holes are never handed
    to it. ``d_min`` counts the remembered hazards' rims as obstacles (negative inside one), so
    the Coordinator hands over before the robot re-enters a hazard it has met, and the
    Rational-Agent (:meth:`rational_agent`) plans its route on the map. The map persists
    across trips in the same forest and is cleared when the forest changes (a new world each
    trip, :meth:`set_world`) or by :meth:`forget`.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from cogrun.envs import SafetyCoordinator
        >>> base = ForestNav(robot="quadruped", world="leaves", seed=0)
        >>> env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set))
        >>> td = env.rollout(2)
        >>> sorted(td["next", "events"].keys())
        ['collision', 'dead_zone', 'goal_reached', 'loss_of_balance']
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        *,
        robot: str | RobotConfig = "vehicle",
        world: str | WorldConfig | World = "stones",
        action_mode: str = "twist",
        perception: str = "rangefinder",
        physics_hz: float = 400.0,
        fast_hz: float = 200.0,
        learning_hz: float = 20.0,
        perception_hz: float | None = None,
        rays: int = 192,
        ray_range: float = 8.0,
        features: int = 24,
        world_per_episode: bool = True,
        density_jitter: float = 0.25,
        goal: tuple[float, float] | None = None,
        reward_weights: dict[str, float] | None = None,
        max_steps: int = 2400,
        depth_size: tuple[int, int] = (32, 96),
        safety_bounds: dict[str, tuple[float, float]] | None = None,
        memory: bool = True,
        map_options: dict[str, float] | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(batch_size=torch.Size([]))
        if isinstance(robot, str):
            if robot not in ROBOTS:
                raise ValueError(f"unknown robot {robot!r}; robots: {sorted(ROBOTS)}")
            robot = ROBOTS[robot]
        if safety_bounds:
            robot = robot.with_safety_bounds(safety_bounds)
        if action_mode not in ("twist", "acceleration"):
            raise ValueError(f"action_mode must be 'twist' or 'acceleration', got "
                             f"{action_mode!r}")
        if perception not in ("rangefinder", "depth"):
            raise ValueError(f"perception must be 'rangefinder' or 'depth', got {perception!r}")
        for name, value in (("rays", rays), ("features", features), ("max_steps", max_steps)):
            check_integer(value, name, 1)
        if rays % features:
            raise ValueError(f"rays ({rays}) must be a multiple of features ({features})")
        if not ray_range > 0 or not 0 <= density_jitter < 1:
            raise ValueError("ray_range must be > 0 and density_jitter in [0, 1)")
        perception_hz = learning_hz if perception_hz is None else perception_hz
        self.physics_per_fast = _ratio(physics_hz, fast_hz, "physics_hz / fast_hz")
        self.substeps = _ratio(fast_hz, learning_hz, "fast_hz / learning_hz")
        self.fast_per_scan = _ratio(fast_hz, perception_hz, "fast_hz / perception_hz")
        _ratio(perception_hz, learning_hz, "perception_hz / learning_hz")
        self.robot, self.action_mode, self.perception_mode = robot, action_mode, perception
        # m/s², the braking of d_min (safety state): the weaker of the forward and lateral
        # acceleration limits, as a robot may close on a point sideways
        self._brake = float(min(robot.accel_limit[0], robot.accel_limit[1]))
        self.physics_hz, self.fast_hz = float(physics_hz), float(fast_hz)
        self.frequency = float(learning_hz)
        self.rays, self.ray_range, self.features = rays, float(ray_range), features
        self.world_per_episode, self.density_jitter = world_per_episode, float(density_jitter)
        self.max_steps, self.depth_size = max_steps, depth_size
        self._goal_override = None if goal is None else np.asarray(goal, dtype=np.float64)
        weights = dict(robot.reward_weights)
        if action_mode == "acceleration":
            weights["jerk"] = 0.0002
        for key, value in (reward_weights or {}).items():
            if key not in weights:
                raise ValueError(f"unknown reward term {key!r}; terms: {sorted(weights)}")
            weights[key] = float(value)
        self.reward_weights = weights
        self.activation_weight = weights["rational_activation"]
        self.safety_set = robot.safety_set()
        self.emergency_action = torch.zeros(3 if action_mode == "twist" else 6)
        self.supervisor = None
        self._make_specs()
        angles = np.linspace(-math.pi, math.pi, rays, endpoint=False)
        self._ray_angles = angles
        self._geomgroup = np.array([0, 1, 0, 0, 0, 0], dtype=np.uint8)  # trees only
        self._run = _Run()
        self._run.points = np.zeros((0, 2))
        self._low = self.action_spec.space.low.numpy().astype(np.float64)
        self._high = self.action_spec.space.high.numpy().astype(np.float64)
        ix, iy, iz = robot.inertia()
        self._dyn = (robot.total_mass, ix, iy, iz)
        self._cos_tip = math.cos(robot.tip_angle)  # tilt > tip_angle ⇔ cos φ cos θ < cos tip
        xs = [abs(x) for x, _ in robot.supports]
        ys = [abs(y) for _, y in robot.supports]
        weight = robot.total_mass * 9.81
        self._tilt_torque = (weight * max(ys), weight * max(xs))  # roll, pitch
        self._ray_id = np.zeros(rays, dtype=np.int32)
        self._ray_dist = np.zeros(rays, dtype=np.float64)
        self.memory = bool(memory)
        self.runtime_map = None
        if memory:  # (one object for the life: re-centred on each new forest's goal)
            from cogrun.modules.runtime_map import RuntimeMap

            self.runtime_map = RuntimeMap((-1.0, 1.0, -1.0, 1.0),
                                          **{"dt": 1.0 / self.fast_hz, **(map_options or {})})
        self._world_config = self._as_config(world)
        if self._fixed_world is not None:  # a given world with a goal: refuse a bad one now
            fixed = copy.copy(self._fixed_world)
            if self._goal_override is not None:
                fixed.goal = self._goal_override
            self._check_goal(fixed)
        self.world: World | None = None
        self.model: mujoco.MjModel | None = None
        self._pending_world = True
        self.set_seed(seed)

    # ------------------------------------------------------------------ configuration
    def _as_config(self, world: str | WorldConfig | World) -> WorldConfig:
        self._fixed_world = world if isinstance(world, World) else None
        if isinstance(world, World):
            world.config.validate()
            return world.config
        if isinstance(world, str):
            if world not in PRESETS:
                raise ValueError(f"unknown world preset {world!r}; presets: {sorted(PRESETS)}")
            return PRESETS[world]
        if not isinstance(world, WorldConfig):
            raise TypeError(f"world must be a preset name, a WorldConfig or a World, got "
                            f"{world!r}")
        world.validate()
        return world

    def set_world(self, world: str | WorldConfig | World) -> None:
        """Switches the world (a preset, a config, or a drawn :class:`World` kept for every
        episode) from the next reset on: the specs, and so the learner, stay as they are (the
        paper's non-stationary transfer)."""
        self._world_config = self._as_config(world)
        self._pending_world = True

    def _make_specs(self) -> None:
        f32 = torch.float32
        flag = Categorical(2, shape=(1,), dtype=torch.bool)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(12 + self.features + 2,), dtype=f32),
            state=Unbounded(shape=(12,), dtype=f32),
            perception=Bounded(0.0, 1.0, shape=(self.features,), dtype=f32),
            safety_state=Unbounded(shape=(4,), dtype=f32),
            reward_terms=Composite({k: Unbounded(shape=(1,)) for k in REWARD_TERMS}),
            events=Composite({k: flag.clone() for k in EVENTS}),
            metrics=Composite(obstacle_distance=Unbounded(shape=(1,)),
                              time=Unbounded(shape=(1,))),
        )
        if self.action_mode == "twist":
            limit = torch.tensor(self.robot.twist_limit, dtype=f32)
        else:
            limit = torch.tensor(self.robot.accel_limit, dtype=f32)
        self.action_spec = Bounded(-limit, limit, shape=limit.shape, dtype=f32)
        self.reward_spec = Unbounded(shape=(1,), dtype=f32)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone())

    def blending_envelope(self, band: float = BLEND_BAND) -> SafetyEnvelope:
        """The envelope whose ``η(y) = min(yᵀPy, 1)`` weights the experience action
        (BlendedActor): the safety set's ellipsoid, with the one-sided ``d_min ≥ d₀`` row
        written as the box ``[d₀, d₀ + 2·band]`` and marked one-sided, so the ``d_min`` term is
        ``((d₀ + band − d_min) / band)²`` within ``band`` of the bound and 0 farther out: the
        Rational-Agent's experience weighs in as an obstacle nears, the actor drives alone in
        the open (the rate rows are two-sided as in the safety set).

        Examples:
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> envelope = env.blending_envelope()
            >>> y = torch.tensor([[0.55, 0.0, 0.0, 0.0], [1.05, 0.0, 0.0, 0.0],
            ...                   [5.0, 0.0, 0.0, 0.0]])
            >>> [round(float(e), 3) for e in envelope.eta(y)]
            [1.0, 0.25, 0.0]
        """
        return self._one_sided_envelope(band, shift=0.0)

    def _one_sided_envelope(self, band: float, shift: float) -> SafetyEnvelope:
        """The safety set's ellipsoid with ``d_min ≥ d₀ + shift`` as the one-sided box
        ``[d₀ + shift, d₀ + shift + 2·band]`` (see :meth:`blending_envelope`)."""
        if not band > 0:
            raise ValueError(f"band must be > 0, got {band}")
        S = self.safety_set
        lower, upper = S.lower.clone(), S.upper.clone()
        d_row = S.names.index("d_min")
        if not (S.C[d_row] != 0).sum() == 1:
            raise ValueError("the d_min row of the safety set must read one coordinate")
        lower[d_row] = lower[d_row] + shift
        upper[d_row] = lower[d_row] + 2 * band
        envelope = safety_envelope(SafetySet(S.C, lower, upper, names=S.names))
        envelope.one_sided = S.C[d_row] != 0
        return envelope

    def shield_model(self, dt: float | None = None, margin: float = RETURN_MARGIN
                     ) -> dict[str, Any]:
        """What a Model Predictive Shielding coordinator needs here (``SafetyCoordinator(
        ..., trigger="shield", **env.shield_model())``): ``model``, ``safety_fn`` and
        ``envelope``.

        ``model(state, action)`` predicts the 12-entry ``state`` one decision (``dt``, the
        learning period by default) ahead: planar motion under this robot's low-level
        controller (twist: velocity and yaw-rate tracking at the tracking gains; acceleration:
        the body acceleration turned to the world frame), the horizontal acceleration limited
        to the traction ``μ·g``; height, attitude and their rates held. ``safety_fn(state)`` is
        the safety state of a predicted state against the obstacles perceived now (the
        braking-aware ``d_min``, the height above the terrain there, the rates). ``envelope``
        is the invariant set the backup must reach: the safety set with ``margin`` more
        ``d_min`` (the clearance the Rational-Agent restores).

        Examples:
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> td = env.reset()
            >>> shield = env.shield_model()
            >>> s = td["state"].double()
            >>> s1 = shield["model"](s, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
            >>> round(float(s1[6] - s[6]), 3)  # 4 /s · 1 m/s · 0.05 s (below the traction)
            0.2
            >>> bool(shield["envelope"].contains(shield["safety_fn"](s)))
            True
        """
        dt = 1.0 / self.frequency if dt is None else float(dt)
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        r = self.robot
        kv, kw = r.tracking_gain
        twist = self.action_mode == "twist"
        low, high = self._low, self._high

        def model(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            s = state.detach().cpu().numpy().astype(np.float64).copy()
            a = np.clip(action.detach().cpu().numpy().astype(np.float64).reshape(-1),
                        low, high)
            yaw = s[5]
            c, sn = math.cos(yaw), math.sin(yaw)
            if twist:
                vx, vy, wz = a
                ax = kv * (c * vx - sn * vy - s[6])
                ay = kv * (sn * vx + c * vy - s[7])
                alpha = kw * (wz - s[11])
            else:
                ax, ay, alpha = c * a[0] - sn * a[1], sn * a[0] + c * a[1], a[5]
            limit = self._world_config.friction * 9.81
            norm = math.hypot(ax, ay)
            if norm > limit:
                ax, ay = ax * limit / norm, ay * limit / norm
            v0 = s[6:8].copy()
            s[6:8] = v0 + dt * np.array([ax, ay])
            s[0:2] += 0.5 * dt * (v0 + s[6:8])
            w0 = s[11]
            s[11] = w0 + dt * alpha
            s[5] += 0.5 * dt * (w0 + s[11])
            return torch.from_numpy(s).to(state.dtype)

        def safety_fn(state: torch.Tensor) -> torch.Tensor:
            s = state.detach().cpu().numpy().astype(np.float64)
            return torch.from_numpy(self._safety_state(s)).to(state.dtype)

        return {"model": model, "safety_fn": safety_fn,
                "envelope": self._one_sided_envelope(BLEND_BAND, shift=margin)}

    def rational_agent(self, route: bool = True, **kwargs):
        """The forest's Rational-Agent: a :class:`~cogrun.modules.CBFNavigator` with this
        robot's parameters, reading this env's perception (``obstacles()``, ``goal()``,
        ``runtime_map``). Once a coordinator hands it control, it restores ``RETURN_MARGIN``
        beyond the safety set's ``d_min`` bound (its ``return_clearance``), so control comes
        back to the Learning-Agent. With ``route`` (and the env's memory), it follows a route
        planned on the runtime map (:class:`~cogrun.modules.planner.RoutePlanner`: nearly
        closed where the return clearance cannot be kept, preferring a map cell more);
        ``route=False`` drives straight at the goal with the memoryless detour rule."""
        from cogrun.modules import CBFNavigator
        from cogrun.modules.planner import RoutePlanner

        S = self.safety_set
        clearance = kwargs.get("clearance", self.robot.navigator_clearance)
        if "d_min" in S.names and "return_clearance" not in kwargs:
            bound = float(S.lower[S.names.index("d_min")])
            kwargs["return_clearance"] = max(clearance, bound + RETURN_MARGIN)
        if route and self.runtime_map is not None and "planner" not in kwargs:
            # where the return clearance cannot be kept, a coordinator's hand-over would
            # stall: nearly closed (hard); a map cell beyond it, the route's preferred room
            hard = kwargs.get("return_clearance") or clearance
            kwargs["planner"] = RoutePlanner(self.runtime_map, keep=hard + self.runtime_map.cell,
                                             hard=hard, dt=1.0 / self.fast_hz)
        kwargs.setdefault("call_hz", self.fast_hz)
        return CBFNavigator.from_robot(self.robot, self, action_mode=self.action_mode, **kwargs)

    def _check_goal(self, world: World) -> None:
        w, h = world.config.size
        goal = world.goal
        if not (0 <= goal[0] <= w and 0 <= goal[1] <= h):
            raise ValueError(f"goal {goal.tolist()} is outside the world [0, {w}] x [0, {h}]")
        if world.clearance(goal) < self.robot.footprint:
            raise ValueError(
                f"goal {goal.tolist()} is inside a tree (or closer to a tree or the fence "
                f"than the robot's footprint {self.robot.footprint} m): the robot could never "
                f"reach it")

    # ------------------------------------------------------------------ perception protocol
    def obstacles(self) -> np.ndarray:
        """The obstacle points of the latest scan, ``[N, 2]``, odometry frame."""
        return self._run.points

    def goal(self) -> np.ndarray:
        """The goal in the odometry frame (what the robot's mission gives it)."""
        return self._goal_odom

    def position(self) -> np.ndarray:
        """The robot's ``(x, y)`` in the forest's own frame (``world.trees``, ``world.home``,
        ``world.goal``): odometry plus home, for plotting where a trip went.

        Examples:
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> _ = env.reset()
            >>> bool(np.allclose(env.position(), env.world.home, atol=0.05))
            True
        """
        s = self._state_vector()
        return np.array([s[0] + self._origin[0], s[1] + self._origin[1]])

    def set_supervisor(self, fn) -> None:
        """``fn(safety_state, state, learning_action) -> applied_action`` at every fast step,
        with float64 numpy vectors (the learning action held for the env step); the action
        returned may be an array or a tensor."""
        self.supervisor = fn

    # ------------------------------------------------------------------ the world and model
    def _build(self) -> None:
        config = self._world_config
        if self._fixed_world is not None:
            world = copy.deepcopy(self._fixed_world)
        else:
            # each trip's world is a pure function of (seed, trip): a resumed life redraws it
            trip = self._episode if self.world_per_episode else 0
            world = draw_world(config, self._seed, trip, self.density_jitter)
        if self._goal_override is not None:
            world.goal = self._goal_override.copy()
            self._check_goal(world)
        home_z = world.height_at(*world.home)
        z0 = home_z + self.robot.nominal_height + 0.02
        xml = world_mjcf(world, robot_mjcf(self.robot, (*world.home, z0)),
                         timestep=1.0 / self.physics_hz)
        self.world, self.xml = world, xml
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._body = self.model.body("robot").id
        self._body_geom = self.model.geom("body").id
        self._support_geoms = frozenset(self.model.geom(f"support{i}").id
                                        for i in range(len(self.robot.supports)))
        self._contact_force = np.zeros(6)
        self._tree_geoms = np.array([self.model.geom(f"tree{i}").id
                                     for i in range(len(world.trees))]
                                    + [self.model.geom(f"wall{i}").id for i in range(4)],
                                    dtype=np.int64)  # what a contact with is a collision
        self._origin = np.array([*world.home, home_z])
        self._goal_odom = world.goal - world.home
        self._keep_map(world)
        self._renderers: dict = {}
        mujoco.mj_forward(self.model, self.data)
        self._run.integral = [0.0, 0.0, 0.0]
        hold = np.zeros(self.action_spec.shape[-1])
        for _ in range(int(0.3 * self.fast_hz)):  # the springs take the weight, held still
            self.data.xfrc_applied[self._body] = self._wrench(self._state_vector(), hold, False)
            for _ in range(self.physics_per_fast):
                mujoco.mj_step(self.model, self.data)
        self.data.xfrc_applied[self._body] = 0.0
        # every trip starts from this exact data (warm starts included): a rebuilt world and a
        # reset one give the same trip to the last bit
        self._settled = copy.copy(self.data)
        self._pending_world = False

    def _keep_map(self, world: World) -> None:
        """An empty runtime map for a new forest (its extent reaching past home and goal);
        the same map for the same forest."""
        if self.runtime_map is None:
            return
        gx, gy = (float(v) for v in self._goal_odom)
        label = repr((world.seed, dataclasses.astuple(world.config), round(gx, 6), round(gy, 6)))
        if label == self.runtime_map.label:  # (also a map restored from a checkpoint)
            return
        self.runtime_map.recenter((min(0.0, gx) - MAP_MARGIN[0], max(0.0, gx) + MAP_MARGIN[0],
                                   min(0.0, gy) - MAP_MARGIN[1], max(0.0, gy) + MAP_MARGIN[1]),
                                  label)

    def forget(self) -> None:
        """Clears the runtime map: everything sensed and felt in this forest so far."""
        if self.runtime_map is not None:
            self.runtime_map.clear()

    # ------------------------------------------------------------------ sensing
    def _pose(self):
        d = self.data
        q = d.qpos
        roll, pitch, yaw = _rpy(q[3:7])
        pos = q[0:3] - self._origin
        return pos, (roll, pitch, yaw), d.qvel[0:3], d.qvel[3:6]

    def _state_vector(self) -> np.ndarray:
        pos, rpy, v, w = self._pose()
        return np.concatenate([pos, rpy, v, w])

    def _height(self, s: np.ndarray) -> float:
        wx, wy = s[0] + self._origin[0], s[1] + self._origin[1]
        return float(s[2] + self._origin[2] - self.world.height_at(wx, wy))

    def _offsets(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The perceived points relative to the body and their distances (None: no points)."""
        pts = self._run.points
        if len(pts) == 0:
            return None
        diff = pts - s[:2]
        return diff, np.sqrt((diff * diff).sum(1))

    def _d_min(self, s: np.ndarray) -> float:
        offsets = self._offsets(s)
        return self.ray_range if offsets is None else float(offsets[1].min())

    def _scan(self) -> None:
        d = self.data
        yaw = _rpy(d.qpos[3:7])[2]
        a = self._ray_angles + yaw
        vec = np.zeros((self.rays, 3))
        vec[:, 0], vec[:, 1] = np.cos(a), np.sin(a)
        pnt = d.qpos[0:3] + np.array([0.0, 0.0, self.robot.sensor_height])
        mujoco.mj_multiRay(self.model, d, pnt, vec.reshape(-1), self._geomgroup, 1, self._body,
                           self._ray_id, self._ray_dist, None, self.rays, self.ray_range)
        dist = self._ray_dist.copy()
        hit = (self._ray_id >= 0) & (dist >= 0) & (dist <= self.ray_range)
        dist[~hit] = self.ray_range
        self._run.ranges = dist
        self._run.points = (pnt[:2] - self._origin[:2]) + dist[hit, None] * vec[hit, :2]
        if self.runtime_map is not None:  # every ray's end (a miss: the range's end)
            origin = pnt[:2] - self._origin[:2]
            self.runtime_map.add_scan(origin, origin + dist[:, None] * vec[:, :2], hit)

    def _feature(self) -> np.ndarray:
        if self.perception_mode == "rangefinder":
            sectors = self._run.ranges.reshape(self.features, -1).min(1)
            return sectors / self.ray_range
        return self._depth_feature()

    def _depth_feature(self) -> np.ndarray:
        """The fixed encoder: the depth camera's rows at and just above the horizon, column
        minimum, pooled into ``features`` sectors, divided by the range (camera depth, not
        Euclidean range: off-axis obstacles read nearer than they are)."""
        depth = self.render_depth()
        h = depth.shape[0]
        band = depth[h // 2 - 3: h // 2]  # at and just above the horizon: obstacles, no ground
        cols = band.min(0)
        w = (len(cols) // self.features) * self.features
        sectors = cols[:w].reshape(self.features, -1).min(1)
        return np.clip(sectors, 0.0, self.ray_range) / self.ray_range

    def _true_clearance(self, s: np.ndarray) -> float:
        """True distance from the body centre to the nearest tree surface or the fence."""
        return self.world.clearance((s[0] + self._origin[0], s[1] + self._origin[1]))

    def _touching_tree(self) -> bool:
        d = self.data
        if d.ncon == 0 or len(self._tree_geoms) == 0:
            return False
        geoms = d.contact.geom[: d.ncon]
        mine = (geoms == self._body_geom).any(1)
        trees = np.isin(geoms, self._tree_geoms).any(1)
        return bool((mine & trees).any())

    # ------------------------------------------------------------------ low-level control
    def _wrench(self, s: np.ndarray, action: np.ndarray, soft: bool) -> np.ndarray:
        """The world-frame wrench of the low-level controller for ``action``.

        Twist mode: PI velocity and yaw-rate tracking and a roll/pitch levelling PD;
        acceleration mode: the commanded body acceleration, the roll and pitch parts on top of
        the same levelling PD (a legged robot's own controller keeps its balance under any
        command); both modes: the push of the terrain on the supports is cancelled (a slope
        does not carry the robot away), the horizontal force is limited by traction ``μ·m·g``
        and the levelling torque by what shifting the weight between the supports can give
        (``m·g·`` half the track)."""
        r = self.robot
        m, ix, iy, iz = self._dyn
        roll, pitch, yaw = s[3], s[4], s[5]
        c, sn = math.cos(yaw), math.sin(yaw)
        if self.action_mode == "twist":
            kv, kw = r.tracking_gain
            kp, kd = r.attitude_gain
            vx, vy, wz = action
            vcx, vcy = c * vx - sn * vy, sn * vx + c * vy
            # PI tracking: the integral takes what the slope compensation leaves (up to 1 m/s²);
            # it is bounded and leaks (5 s), so a blocked robot does not wind it up
            e = (vcx - s[6], vcy - s[7], wz - s[11])
            integral = self._run.integral
            dt, cap = 1.0 / self.fast_hz, 1.0 / kv
            for k in range(3):
                integral[k] = min(max(0.999 * integral[k] + e[k] * dt, -cap), cap)
            ax = kv * e[0] + kv * integral[0]  # world frame
            ay = kv * e[1] + kv * integral[1]
            az = 0.0
            alpha = (-kp * roll - kd * s[9], -kp * pitch - kd * s[10],
                     kw * e[2] + kw * integral[2])
        else:  # the commanded body acceleration, on top of the balance reflex
            kp, kd = r.attitude_gain
            bx, by, az = action[0], action[1], action[2]
            ax, ay = c * bx - sn * by, sn * bx + c * by
            alpha = (action[3] - kp * roll - kd * s[9], action[4] - kp * pitch - kd * s[10],
                     action[5])
        self._run.demand = (ax, ay)  # the horizontal acceleration asked for (world frame)
        px, py = self._support_push()
        fx, fy = m * ax - px, m * ay - py
        mu = self._world_config.friction
        traction = mu * m * 9.81 * (0.2 if soft else 1.0)
        norm = math.hypot(fx, fy)
        if norm > traction:
            fx, fy = fx * traction / norm, fy * traction / norm
        if soft:  # soft ground: a drag the robot must push through
            fx -= 6.0 * m * s[6]
            fy -= 6.0 * m * s[7]
        # body-frame torques to the world frame (yaw only; roll and pitch stay small)
        lim_x, lim_y = self._tilt_torque
        tx_b = min(max(ix * alpha[0], -lim_x), lim_x)
        ty_b = min(max(iy * alpha[1], -lim_y), lim_y)
        tz_b = iz * alpha[2]
        tx, ty = c * tx_b - sn * ty_b, sn * tx_b + c * ty_b
        return np.array([fx, fy, m * az, tx, ty, tz_b])

    def _support_push(self) -> tuple[float, float]:
        """The horizontal force the terrain puts on the supports now (world frame): what the
        low-level controller feels through its legs or wheels and cancels, so a slope does
        not carry the robot away (a wheel or foot off an edge feels nothing)."""
        d, model = self.data, self.model
        fx = fy = 0.0
        supports, force = self._support_geoms, self._contact_force
        for i in range(d.ncon):
            contact = d.contact[i]
            g1, g2 = contact.geom1, contact.geom2
            sign = 1.0 if g2 in supports else (-1.0 if g1 in supports else 0.0)
            if sign:
                mujoco.mj_contactForce(model, d, i, force)
                n = contact.frame  # the first row is the normal, from geom1 to geom2
                fx += sign * force[0] * n[0]
                fy += sign * force[0] * n[1]
        return fx, fy

    # ------------------------------------------------------------------ episode
    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        self._episode += 1
        if self._pending_world or (self.world_per_episode and self._fixed_world is None):
            self._build()
        else:
            mujoco.mj_copyData(self.data, self.model, self._settled)
        run = self._run
        run.steps, run.fast_count = 0, 0
        run.prev_action = np.zeros(self.action_spec.shape[-1])
        run.summary = {"collisions": 0, "loss_of_balance": False, "dead_zone_encounters": 0,
                       "dead_zones_met": [],
                       "goal_reached": False, "time_to_goal": None,
                       "min_obstacle_distance": math.inf, "steps": 0, "time": 0.0,
                       "world_seed": self.world.seed, "preset": self._preset_name()}
        run.dead_zones_met, run.touching = set(), False
        run.integral = [0.0, 0.0, 0.0]
        self._scan()
        s = self._state_vector()
        out = self._observe(s)
        for key in REWARD_TERMS:
            out.set(("reward_terms", key), torch.zeros(1))
        for key in EVENTS:
            out.set(("events", key), torch.zeros(1, dtype=torch.bool))
        out.set(("metrics", "obstacle_distance"),
                torch.tensor([self._true_clearance(s)], dtype=torch.float32))
        out.set(("metrics", "time"), torch.zeros(1))
        for key in ("done", "terminated", "truncated"):
            out.set(key, torch.zeros(1, dtype=torch.bool))
        return out

    def _preset_name(self) -> str:
        for name, config in PRESETS.items():
            if config == self._world_config:
                return name
        return "custom"

    def _safety_state(self, s: np.ndarray, height: float | None = None) -> np.ndarray:
        h = self._height(s) if height is None else height
        return np.array([self._braking_distance(s), h, s[10], s[9]])

    def _braking_distance(self, s: np.ndarray) -> float:
        """:func:`braking_room` of the perceived points and the remembered hazards at the
        state ``s`` (computed at every fast sub-step while a coordinator supervises)."""
        hazards = None if self.runtime_map is None else self.runtime_map.hazards
        if hazards is None or not len(hazards):
            hazards = _NO_HAZARDS
        kernel = _room_kernel()
        if kernel is None:
            return braking_room(self._run.points, hazards, s, self._brake, self.ray_range)
        return kernel(self._run.points, hazards, s[0], s[1], s[6], s[7], self._brake,
                      self.ray_range)

    def _observe(self, s: np.ndarray) -> TensorDict:
        z = self._feature()
        yaw = s[5]
        g = self._goal_odom - s[:2]
        c, sn = math.cos(yaw), math.sin(yaw)
        goal_body = np.array([c * g[0] + sn * g[1], -sn * g[0] + c * g[1]])
        st = torch.as_tensor(s, dtype=torch.float32)
        return TensorDict({
            "observation": torch.as_tensor(np.concatenate([s, z, goal_body]), dtype=torch.float32),
            "state": st,
            "perception": torch.as_tensor(z, dtype=torch.float32),
            "safety_state": torch.as_tensor(self._safety_state(s), dtype=torch.float32),
        }, [])

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach()
        a_learn = action.cpu().numpy().astype(np.float64).reshape(-1)
        d, model, r, run, world = self.data, self.model, self.robot, self._run, self.world
        memory = self.runtime_map
        events = dict.fromkeys(EVENTS, False)
        clearance = math.inf
        s = self._state_vector()
        height = None  # of s, once the fall check has computed it
        for _ in range(self.substeps):
            # a scan per perception period (the one at a step boundary is made at step end)
            if run.fast_count % self.fast_per_scan == 0 and run.fast_count % self.substeps:
                self._scan()
            run.fast_count += 1
            if self.supervisor is not None:
                a = self.supervisor(self._safety_state(s, height), s, a_learn)
                a = np.asarray(a, dtype=np.float64).reshape(-1)
            else:
                a = a_learn
            a = np.minimum(np.maximum(a, self._low), self._high)
            if not np.isfinite(a).all():
                a = np.zeros_like(a)  # a non-finite command never reaches the motors
            zone = world.inside(world.dead_zones, (s[0] + self._origin[0],
                                                   s[1] + self._origin[1]))
            soft = zone >= 0
            d.xfrc_applied[self._body] = self._wrench(s, a, soft)
            for _ in range(self.physics_per_fast):
                mujoco.mj_step(model, d)
            v_before = s[6:8]
            s = self._state_vector()
            if memory is not None:  # proprioception: asked for against achieved acceleration
                ax, ay = run.demand
                memory.feel(s, (ax - (s[6] - v_before[0]) * self.fast_hz,
                                ay - (s[7] - v_before[1]) * self.fast_hz))
            c = self._true_clearance(s)
            clearance = min(clearance, c)
            touching = c < r.footprint + 0.05 and self._touching_tree()
            if touching and not run.touching:
                run.summary["collisions"] += 1
            run.touching = touching
            events["collision"] |= touching
            if soft and zone not in run.dead_zones_met:  # a dead zone counts once per trip
                run.dead_zones_met.add(zone)
                run.summary["dead_zone_encounters"] += 1
                run.summary["dead_zones_met"] = sorted(run.dead_zones_met)
            events["dead_zone"] |= soft
            height = self._height(s)
            if math.cos(s[3]) * math.cos(s[4]) < self._cos_tip or height < r.fall_height:
                events["loss_of_balance"] = True
                break
            g = self._goal_odom - s[:2]
            if g[0] * g[0] + g[1] * g[1] < GOAL_RADIUS * GOAL_RADIUS:
                events["goal_reached"] = True
                break
        run.steps += 1
        self._scan()
        out = self._observe(s)
        terms = self._reward_terms(s, action.numpy().reshape(-1).astype(np.float64))
        reward = sum(self.reward_weights[k] * v for k, v in terms.items())
        terms["fall"] = reward * (self.max_steps - run.steps) if events["loss_of_balance"] \
            else 0.0
        reward += self.reward_weights["fall"] * terms["fall"]
        for key, value in terms.items():
            out.set(("reward_terms", key), scalar(value))
        out.set("reward", scalar(reward))
        for key, value in events.items():
            out.set(("events", key), flag(value))
        time = run.steps / self.frequency
        out.set(("metrics", "obstacle_distance"), scalar(clearance))
        out.set(("metrics", "time"), scalar(time))
        summary = run.summary
        summary["min_obstacle_distance"] = min(summary["min_obstacle_distance"], clearance)
        summary["steps"], summary["time"] = run.steps, time
        if events["loss_of_balance"]:
            summary["loss_of_balance"] = True
        if events["goal_reached"] and not summary["goal_reached"]:
            summary["goal_reached"], summary["time_to_goal"] = True, time
        terminated = events["loss_of_balance"] or events["goal_reached"]
        truncated = run.steps >= self.max_steps and not terminated
        out.set("terminated", flag(terminated))
        out.set("truncated", flag(truncated))
        out.set("done", flag(terminated or truncated))
        return out

    def _reward_terms(self, s: np.ndarray, action: np.ndarray) -> dict[str, float]:
        """The paper's terms (eqs. 15–17 and 19, and the jerk)."""
        r = self.robot
        dev = np.array([self._height(s) - r.nominal_height, s[3], s[4], s[8], s[9], s[10]])
        sta = -float((np.asarray(r.stability_weights) * dev * dev).sum())
        pathsafety = -1.0 / (self._d_min(s) + _EPS)
        goaldistance = -float(((s[:2] - self._goal_odom) ** 2).sum())
        yaw = s[5]
        vx = math.cos(yaw) * s[6] + math.sin(yaw) * s[7]
        vy = -math.sin(yaw) * s[6] + math.cos(yaw) * s[7]
        w1, w2 = r.velocity_weights
        velocity = -(w1 / (abs(vx) + _EPS) + w2 * vy * vy)
        jerk = -float(((action - self._run.prev_action) ** 2).sum())
        self._run.prev_action = action.copy()
        return {"sta": sta, "pathsafety": pathsafety, "goaldistance": goaldistance,
                "velocity": velocity, "jerk": jerk}

    def summary(self) -> dict:
        """The current episode: collisions (onsets), loss_of_balance, dead_zone_encounters
        (distinct dead zones entered) and dead_zones_met (their indices in
        ``world.dead_zones``: a scorer's view, never the robot's), goal_reached, time_to_goal
        (s), min_obstacle_distance (m), steps, time; with memory, hazards (how many the
        runtime map remembers)."""
        summary = dict(self._run.summary)
        summary["dead_zones_met"] = list(summary["dead_zones_met"])
        if self.runtime_map is not None:
            summary["hazards"] = len(self.runtime_map.hazards)
        return summary

    def goal_distance(self, state):
        """The straight-line distance from the position in ``state`` (``[..., 12]``, odometry
        frame; a tensor or an array) to the goal: the progress a
        :class:`~cogrun.envs.triggers.StallTrigger` watches.

        Examples:
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> td = env.reset()
            >>> round(float(env.goal_distance(td["state"])), 2)   # home to goal
            30.0
        """
        gx, gy = float(self._goal_odom[0]), float(self._goal_odom[1])
        return ((state[..., 0] - gx) ** 2 + (state[..., 1] - gy) ** 2) ** 0.5

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the sequence of worlds (rebuilt at the next reset) and restarts it."""
        self._seed = int(np.random.SeedSequence(seed).entropy) if seed is None else int(seed)
        self._episode = -1
        self._pending_world = True

    # ------------------------------------------------------------------ rendering
    def _renderer(self, width: int, height: int, depth: bool) -> mujoco.Renderer:
        key = (width, height, depth)
        renderer = self._renderers.get(key)
        if renderer is None:
            renderer = mujoco.Renderer(self.model, height=height, width=width)
            if depth:
                renderer.enable_depth_rendering()
            self._renderers[key] = renderer
        return renderer

    def render_depth(self) -> np.ndarray:
        """The forward depth camera (``eye``), metres, ``depth_size`` pixels."""
        h, w = self.depth_size
        renderer = self._renderer(w, h, True)
        renderer.update_scene(self.data, camera="eye")
        return renderer.render()

    def render(self, width: int = 480, height: int = 320) -> np.ndarray:
        """An RGB frame from the chase camera (MuJoCo offscreen, ``MUJOCO_GL=egl``)."""
        renderer = self._renderer(width, height, False)
        renderer.update_scene(self.data, camera="chase")
        return renderer.render()

    def close(self, *, raise_if_closed: bool = True) -> None:
        for renderer in getattr(self, "_renderers", {}).values():
            renderer.close()
        self._renderers = {}
        super().close(raise_if_closed=raise_if_closed)


class ForestNavGym(TorchRLGymEnv):
    """``ForestNav`` as a gymnasium env (``gymnasium.make("cogrun/ForestNav-v0",
    robot="vehicle")``); keyword arguments go to :class:`ForestNav`.

    The observation is o = [s, z, goal]; ``info`` carries ``state``, ``safety_state``,
    ``reward_terms``, ``events`` and, when the episode ends, ``episode`` (the summary).
    The coordinator's fast loop is TorchRL-side: use ``ForestNav`` with a
    ``SafetyCoordinator`` for it.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, render_mode: str | None = None, **kwargs) -> None:
        super().__init__(render_mode)
        self.sim = ForestNav(**kwargs)
        n = self.sim.observation_spec["observation"].shape[-1]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        space = self.sim.action_spec.space
        self.action_space = spaces.Box(space.low.numpy(), space.high.numpy(), dtype=np.float32)

    def info(self, td: TensorDictBase, done: bool) -> dict:
        info = {
            "state": td["state"].numpy(),
            "safety_state": td["safety_state"].numpy(),
            "reward_terms": {k: float(v) for k, v in td["reward_terms"].items()},
            "events": {k: bool(v) for k, v in td["events"].items()},
        }
        if done:
            info["episode"] = self.sim.summary()
        return info
