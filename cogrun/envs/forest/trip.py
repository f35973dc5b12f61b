"""One trip of ``ForestNav``: the keys its steps carry, what happened on it (:class:`Trip`)
and what it earned (:class:`ForestReward`, the paper's reward terms).

Keys (:func:`trip_specs`; odometry frame: the home base is the origin, x towards the goal):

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

Examples:
    >>> from cogrun.envs.forest.robots import ROBOTS
    >>> trip = Trip(7, "stones", max_steps=100, robot=ROBOTS["vehicle"], goal=np.zeros(2))
    >>> trip.contact(True); trip.contact(True); trip.contact(False); trip.contact(True)
    >>> trip.summary["collisions"]                     # onsets: two separate contacts
    2
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, TensorSpec, Unbounded

from cogrun.envs.forest.robots import RobotConfig
from cogrun.envs.forest.scene import ForestScene
from cogrun.envs.scalars import flag, scalar

__all__ = ["EVENTS", "GOAL_RADIUS", "REWARD_TERMS", "ForestReward", "Trip", "observation_keys",
           "trip_specs", "weights_for"]

GOAL_RADIUS = 1.0  # m from the goal that reach it
EVENTS = ("collision", "loss_of_balance", "dead_zone", "goal_reached")
REWARD_TERMS = ("sta", "pathsafety", "goaldistance", "velocity", "jerk", "fall")
_EPS = 0.1  # ε of R_ps and R_vel


def trip_specs(features: int, action_limit: torch.Tensor
               ) -> tuple[Composite, TensorSpec, TensorSpec, Composite]:
    """``(observation_spec, action_spec, reward_spec, done_spec)`` of a ForestNav with a
    feature z of ``features`` entries and actions within ``±action_limit``.

    Examples:
        >>> obs, action, reward, done = trip_specs(24, torch.ones(3))
        >>> obs["observation"].shape, sorted(obs["events"].keys()), action.shape
        (torch.Size([38]), ['collision', 'dead_zone', 'goal_reached', 'loss_of_balance'], \
torch.Size([3]))
    """
    f32 = torch.float32
    flag_spec = Categorical(2, shape=(1,), dtype=torch.bool)
    observation_spec = Composite(
        observation=Unbounded(shape=(12 + features + 2,), dtype=f32),
        state=Unbounded(shape=(12,), dtype=f32),
        perception=Bounded(0.0, 1.0, shape=(features,), dtype=f32),
        safety_state=Unbounded(shape=(4,), dtype=f32),
        reward_terms=Composite({k: Unbounded(shape=(1,)) for k in REWARD_TERMS}),
        events=Composite({k: flag_spec.clone() for k in EVENTS}),
        metrics=Composite(obstacle_distance=Unbounded(shape=(1,)), time=Unbounded(shape=(1,))),
    )
    action_spec = Bounded(-action_limit, action_limit, shape=action_limit.shape, dtype=f32)
    reward_spec = Unbounded(shape=(1,), dtype=f32)
    done_spec = Composite(
        done=flag_spec.clone(), terminated=flag_spec.clone(), truncated=flag_spec.clone())
    return observation_spec, action_spec, reward_spec, done_spec


def observation_keys(s: np.ndarray, z: np.ndarray, goal: np.ndarray, safety_state: np.ndarray
                     ) -> TensorDict:
    """The observation keys of a step at the state ``s`` with the feature ``z``, the ``goal``
    (odometry frame; the observation holds it in the body frame) and the ``safety_state``.

    Examples:
        >>> s = np.zeros(12); s[5] = math.pi / 2                 # facing +y
        >>> td = observation_keys(s, np.ones(2), np.array([0.0, 3.0]), np.zeros(4))
        >>> td["observation"][-2:].round(decimals=4).tolist()     # the goal straight ahead
        [3.0, 0.0]
    """
    yaw = s[5]
    g = goal - s[:2]
    c, sn = math.cos(yaw), math.sin(yaw)
    goal_body = np.array([c * g[0] + sn * g[1], -sn * g[0] + c * g[1]])
    return TensorDict({
        "observation": torch.as_tensor(np.concatenate([s, z, goal_body]), dtype=torch.float32),
        "state": torch.as_tensor(s, dtype=torch.float32),
        "perception": torch.as_tensor(z, dtype=torch.float32),
        "safety_state": torch.as_tensor(safety_state, dtype=torch.float32),
    }, [])


def weights_for(robot: RobotConfig, action_mode: str,
                   overrides: dict[str, float] | None = None) -> dict[str, float]:
    """The paper's ξ for ``robot`` (its preset's weights; the end-to-end ``"acceleration"``
    task adds the jerk term, ξ₆ = 0.0002), with ``overrides`` (keys among them).

    Examples:
        >>> from cogrun.envs.forest.robots import ROBOTS
        >>> weights_for(ROBOTS["quadruped"], "acceleration")["jerk"]
        0.0002
        >>> weights_for(ROBOTS["vehicle"], "twist", {"fall": 0.0})["fall"]
        0.0
    """
    weights = dict(robot.reward_weights)
    if action_mode == "acceleration":
        weights["jerk"] = 0.0002
    for key, value in (overrides or {}).items():
        if key not in weights:
            raise ValueError(f"unknown reward term {key!r}; terms: {sorted(weights)}")
        weights[key] = float(value)
    return weights


class ForestReward:
    """The paper's reward of a learning step (eqs. 15–17 and 19, and the jerk): stability
    ``sta``, path safety ``pathsafety``, ``goaldistance``, ``velocity`` and ``jerk``, summed
    with ``weights``; and ``fall``, on the step that loses balance only: that step's reward
    once for every step left in the trip (weight ``weights["fall"]``), so ending the trip by
    falling is never worth more than driving on.

    Args:
        robot: the robot (nominal height, stability and velocity weights).
        weights: ξ of every term (:func:`weights_for`).
        max_steps: the trip's length in learning steps.

    Examples:
        >>> from cogrun.envs.forest.robots import ROBOTS
        >>> r = ROBOTS["vehicle"]
        >>> reward = ForestReward(r, weights_for(r, "twist"), max_steps=10)
        >>> reward.reset(3)
        >>> s = np.zeros(12); s[6] = 1.0                   # 1 m/s forward at home
        >>> terms, total = reward(s, np.zeros(3), height=r.nominal_height, d_min=0.9,
        ...                       goal=np.array([3.0, 4.0]), steps=1, fell=False)
        >>> terms["goaldistance"], terms["pathsafety"], terms["fall"]
        (-25.0, -1.0, 0.0)
    """

    def __init__(self, robot: RobotConfig, weights: dict[str, float], max_steps: int) -> None:
        """(:meth:`for_robot`: with the paper's weights.)"""
        missing = [k for k in REWARD_TERMS if k not in weights]
        if missing:
            raise ValueError(f"weights lack the reward terms {missing}")
        self.robot, self.weights, self.max_steps = robot, weights, max_steps
        self.prev_action = np.zeros(0)

    @classmethod
    def for_robot(cls, robot: RobotConfig, action_mode: str, max_steps: int,
                  overrides: dict[str, float] | None = None) -> ForestReward:
        """The reward with :func:`weights_for` ``(robot, action_mode, overrides)``."""
        return cls(robot, weights_for(robot, action_mode, overrides), max_steps)

    def reset(self, action_dim: int) -> None:
        """A new trip: the jerk term's previous action is zero."""
        self.prev_action = np.zeros(action_dim)

    def terms(self, s: np.ndarray, action: np.ndarray, height: float, d_min: float,
              goal: np.ndarray) -> dict[str, float]:
        """Every term but ``fall`` at the state ``s`` after the learning ``action``:
        ``height`` above the terrain, ``d_min`` the plain distance to the perceived points,
        ``goal`` in the odometry frame (remembers ``action`` for the next jerk)."""
        r = self.robot
        dev = np.array([height - r.nominal_height, s[3], s[4], s[8], s[9], s[10]])
        sta = -float((np.asarray(r.stability_weights) * dev * dev).sum())
        pathsafety = -1.0 / (d_min + _EPS)
        goaldistance = -float(((s[:2] - goal) ** 2).sum())
        yaw = s[5]
        vx = math.cos(yaw) * s[6] + math.sin(yaw) * s[7]
        vy = -math.sin(yaw) * s[6] + math.cos(yaw) * s[7]
        w1, w2 = r.velocity_weights
        velocity = -(w1 / (abs(vx) + _EPS) + w2 * vy * vy)
        jerk = -float(((action - self.prev_action) ** 2).sum())
        self.prev_action = action.copy()
        return {"sta": sta, "pathsafety": pathsafety, "goaldistance": goaldistance,
                "velocity": velocity, "jerk": jerk}

    def __call__(self, s: np.ndarray, action: np.ndarray, height: float, d_min: float,
                 goal: np.ndarray, steps: int, fell: bool) -> tuple[dict[str, float], float]:
        """``(terms, reward)`` of the learning step ``steps`` of the trip (``fell``: it lost
        balance)."""
        terms = self.terms(s, action, height, d_min, goal)
        reward = sum(self.weights[k] * v for k, v in terms.items())
        terms["fall"] = reward * (self.max_steps - steps) if fell else 0.0
        reward += self.weights["fall"] * terms["fall"]
        return terms, reward


class Trip:
    """The record of one trip: what ``ForestNav.summary()`` reports, and the counters the
    fast loop keeps (a plain object: attribute writes on an ``EnvBase``, an ``nn.Module``,
    cost microseconds each, and the fast loop makes many).

    ``summary``: collisions (onsets), loss_of_balance, dead_zone_encounters (distinct dead
    zones entered), dead_zones_met (their indices), goal_reached, time_to_goal (s),
    min_obstacle_distance (m), steps, time (s), world_seed and preset. ``events`` are the
    current learning step's (:data:`EVENTS`) and ``clearance`` its least true clearance. A
    loss of balance (tilt beyond the robot's ``tip_angle`` or the body down at its
    ``fall_height``) or reaching the ``goal`` (odometry frame, within ``GOAL_RADIUS``) ends the
    trip.
    """

    __slots__ = ("_cos_tip", "_fall_height", "_goal", "_reach", "clearance", "dead_zones_met",
                 "events", "fast_count", "max_steps", "steps", "summary", "touching")

    def __init__(self, world_seed: int, preset: str, max_steps: int, robot: RobotConfig,
                 goal: np.ndarray) -> None:
        self.steps, self.fast_count, self.max_steps = 0, 0, max_steps
        self._reach = robot.footprint + 0.05  # nearer a tree than this, look for a contact
        self._cos_tip = math.cos(robot.tip_angle)  # tilt > tip_angle ⇔ cos φ cos θ < cos tip
        self._fall_height, self._goal = robot.fall_height, goal
        self.events = dict.fromkeys(EVENTS, False)
        self.clearance = math.inf
        self.summary = {"collisions": 0, "loss_of_balance": False, "dead_zone_encounters": 0,
                        "dead_zones_met": [],
                        "goal_reached": False, "time_to_goal": None,
                        "min_obstacle_distance": math.inf, "steps": 0, "time": 0.0,
                        "world_seed": world_seed, "preset": preset}
        self.dead_zones_met: set[int] = set()
        self.touching = False

    def begin_step(self) -> None:
        """A new learning step: no events yet."""
        self.events = dict.fromkeys(EVENTS, False)
        self.clearance = math.inf

    @property
    def ended(self) -> bool:
        """Whether the current step lost balance or reached the goal (the trip ends)."""
        return self.events["loss_of_balance"] or self.events["goal_reached"]

    def record(self, scene: ForestScene, s: np.ndarray, zone: int) -> float:
        """The fast step that brought the robot to the state ``s`` in ``scene`` (over dead
        zone ``zone``, -1 for firm ground): contacts, dead zones, a loss of balance, the goal.
        Returns the height of ``s`` above the terrain."""
        events = self.events
        c = scene.clearance(s)
        self.clearance = min(self.clearance, c)
        touching = c < self._reach and scene.touching_tree()
        self.contact(touching)
        events["collision"] |= touching
        soft = zone >= 0
        if soft:
            self.dead_zone(zone)
        events["dead_zone"] |= soft
        height = scene.height(s)
        self.pose(s, height)
        return height

    def pose(self, s: np.ndarray, height: float) -> None:
        """The robot at the state ``s``, ``height`` above the ground: a tilt beyond the tip
        angle or the body down loses balance; else within ``GOAL_RADIUS`` of the goal reaches
        it (what a robot's own odometry tells, without the simulator's scene)."""
        events = self.events
        if math.cos(s[3]) * math.cos(s[4]) < self._cos_tip or height < self._fall_height:
            events["loss_of_balance"] = True
        else:
            g = self._goal - s[:2]
            if g[0] * g[0] + g[1] * g[1] < GOAL_RADIUS * GOAL_RADIUS:
                events["goal_reached"] = True

    def contact(self, touching: bool) -> None:
        """The body touches a tree or the fence at this fast step (or not): a collision is
        counted at its onset."""
        if touching and not self.touching:
            self.summary["collisions"] += 1
        self.touching = touching

    def dead_zone(self, zone: int) -> None:
        """The body is on dead zone ``zone`` at this fast step: counted once per trip."""
        if zone not in self.dead_zones_met:
            self.dead_zones_met.add(zone)
            self.summary["dead_zone_encounters"] += 1
            self.summary["dead_zones_met"] = sorted(self.dead_zones_met)

    def first_keys(self, out: TensorDictBase, clearance: float) -> TensorDictBase:
        """The trip's keys of a reset into ``out``: every term, event and flag zero, the true
        ``clearance`` at home."""
        for key in REWARD_TERMS:
            out.set(("reward_terms", key), torch.zeros(1))
        for key in EVENTS:
            out.set(("events", key), torch.zeros(1, dtype=torch.bool))
        out.set(("metrics", "obstacle_distance"), torch.tensor([clearance], dtype=torch.float32))
        out.set(("metrics", "time"), torch.zeros(1))
        for key in ("done", "terminated", "truncated"):
            out.set(key, torch.zeros(1, dtype=torch.bool))
        return out

    def end_step(self, out: TensorDictBase, terms: dict[str, float], reward: float,
                 time: float) -> TensorDictBase:
        """A learning step ended at ``time`` (s): its ``terms`` and ``reward``, its events and
        its least true clearance go into the summary and into ``out``, with the done flags
        (a loss of balance or the goal ends the trip, its length truncates it)."""
        events, clearance, summary = self.events, self.clearance, self.summary
        summary["min_obstacle_distance"] = min(summary["min_obstacle_distance"], clearance)
        summary["steps"], summary["time"] = self.steps, time
        if events["loss_of_balance"]:
            summary["loss_of_balance"] = True
        if events["goal_reached"] and not summary["goal_reached"]:
            summary["goal_reached"], summary["time_to_goal"] = True, time
        for key, value in terms.items():
            out.set(("reward_terms", key), scalar(value))
        out.set("reward", scalar(reward))
        for key, value in events.items():
            out.set(("events", key), flag(value))
        out.set(("metrics", "obstacle_distance"), scalar(clearance))
        out.set(("metrics", "time"), scalar(time))
        terminated = events["loss_of_balance"] or events["goal_reached"]
        truncated = self.steps >= self.max_steps and not terminated
        out.set("terminated", flag(terminated))
        out.set("truncated", flag(truncated))
        out.set("done", flag(terminated or truncated))
        return out

    def report(self) -> dict:
        """A copy of ``summary``."""
        summary = dict(self.summary)
        summary["dead_zones_met"] = list(summary["dead_zones_met"])
        return summary
