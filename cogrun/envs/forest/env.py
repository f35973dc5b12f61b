"""``ForestNav``: a ground robot in a procedurally generated wild forest (paper "Experiment").

The robot (``robot="quadruped"`` or ``"vehicle"``, :mod:`cogrun.envs.forest.robots`) drives
from its home base to a goal about 30 m away through a seeded forest
(:mod:`cogrun.envs.forest.world`): trees it perceives only through its onboard rangefinder,
rough terrain with swales, leaf-covered holes that only proprioception notices, and dead zones
of soft ground that slow it to a crawl.

Rates (docs/DESIGN.md, "Multi-rate execution"): physics at ``physics_hz`` (400 Hz by default, two
steps per fast step: the paper's 500 Hz state estimator beside a 200 Hz coordinator is a
real-robot figure whose ratio is not an integer; any integer multiple of ``fast_hz`` works);
the fast step at ``fast_hz`` (200 Hz), where the low-level controller
and the coordinator's supervisor run; the learning step at ``learning_hz`` (20 Hz). The
rangefinder is cast at ``perception_hz`` (the learning rate by default) with
``mujoco.mj_multiRay``; between scans the perceived points stay put in the odometry frame
and ``d_min`` is recomputed from them at every fast step, as an onboard obstacle buffer does.

The keys a step carries (``state``, ``perception``, ``observation``, ``safety_state`` with the
braking-aware ``d_min``, the paper's ``reward_terms``, ``events`` and ``metrics``) are listed in
:mod:`cogrun.envs.forest.trip`.

A loss of balance (tilt beyond ``tip_angle`` or the body down at ``fall_height``) or reaching
the goal (within 1 m) ends the episode; ``env.summary()`` reports the episode.

``ForestNav`` composes parts with one job each: the world (:mod:`~cogrun.envs.forest.scene`:
the trip's forest in MuJoCo), the low-level controller (:mod:`~cogrun.envs.forest.control`),
what the robot senses and knows (:mod:`~cogrun.envs.forest.sensing`), the safety models
(:mod:`~cogrun.envs.forest.shield`: the braking-aware ``d_min``, the envelopes, the shield
model), the trip's keys, record and reward (:mod:`~cogrun.envs.forest.trip`) and the cameras
(:mod:`~cogrun.envs.forest.render`); ``ForestNavGym`` is its gymnasium face.

Examples:
    >>> env = ForestNav(robot="vehicle", seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape, td["next", "safety_state"].shape
    (torch.Size([3, 38]), torch.Size([3, 4]))
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from tensordict import TensorDictBase

from cogrun.envs.forest.shield import (
    BLEND_BAND,
    RETURN_MARGIN,
    braking_room,
    forest_navigator,
    one_sided_envelope,
    shield_model,
)
from cogrun.envs.forest.sim import ForestSim
from cogrun.envs.forest.trip import EVENTS, REWARD_TERMS
from cogrun.envs.gym_adapter import TorchRLGymEnv
from cogrun.safety import SafetyEnvelope

__all__ = ["BLEND_BAND", "EVENTS", "RETURN_MARGIN", "REWARD_TERMS", "ForestNav", "ForestNavGym",
           "braking_room"]


class ForestNav(ForestSim):
    """A ground robot navigating an unknown wild forest, sub-stepping for the coordinator.

    Args:
        robot: ``"quadruped"``, ``"vehicle"`` or a :class:`RobotConfig`.
        world: a world preset (``"stones"``, ``"leaves"``, ``"rocky_path"``), a
            :class:`WorldConfig`, or a drawn :class:`World` (kept for every episode); switch it
            between episodes with :meth:`set_world`.
        action_mode: ``"twist"`` (``[v_x, v_y, ω_z]`` for the low-level controller) or
            ``"acceleration"`` (a 6-DoF body acceleration; adds the jerk term, ξ₆ = 0.0002).
        rates: the rates (:class:`~cogrun.envs.forest.settings.Rates`: physics, fast step,
            learning step, rangefinder; integer ratios).
        sensing: what the robot senses and keeps
            (:class:`~cogrun.envs.forest.settings.Sensing`: rangefinder or depth feature, the
            fan, the runtime map, which ``d_min`` and the Rational-Agent's route read).
        draw: how each trip's world is drawn (:class:`~cogrun.envs.forest.settings.WorldDraw`:
            a new world each episode or the first kept, the density jitter, a goal override).
        reward_weights: override the preset's ξ (keys of ``REWARD_TERMS``).
        max_steps: learning steps before truncation.
        safety_bounds: rows over the robot's safety set, ``{name: (lower, upper)}`` on the
            safety state ``[d_min, h, pitch_rate, roll_rate]`` (see
            :meth:`RobotConfig.with_safety_bounds`): e.g. ``{"roll_rate": (-1, 1),
            "pitch_rate": (-1, 1)}`` on the quadruped, whose paper set (d_min, h) does not see
            a tilt.
        seed: seeds the worlds (and nothing else: the physics is deterministic).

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

    # ------------------------------------------------------------------ the env contract
    def blending_envelope(self, band: float = BLEND_BAND) -> SafetyEnvelope:
        """The envelope whose ``η(y) = min(yᵀPy, 1)`` weights the experience action
        (BlendedActor): the safety set's ellipsoid, with the one-sided ``d_min ≥ d₀`` row
        written as the box ``[d₀, d₀ + 2·band]`` and marked one-sided, so the ``d_min`` term is
        ``((d₀ + band − d_min) / band)²`` within ``band`` of the bound and 0 farther out: the
        Rational-Agent's experience weighs in as an obstacle nears, the actor drives alone in
        the open (the rate rows are two-sided as in the safety set).

        Examples:
            >>> import torch
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> envelope = env.blending_envelope()
            >>> y = torch.tensor([[0.55, 0.0, 0.0, 0.0], [1.05, 0.0, 0.0, 0.0],
            ...                   [5.0, 0.0, 0.0, 0.0]])
            >>> [round(float(e), 3) for e in envelope.eta(y)]
            [1.0, 0.25, 0.0]
        """
        return one_sided_envelope(self.safety_set, band, shift=0.0)

    def shield_model(self, dt: float | None = None, margin: float = RETURN_MARGIN
                     ) -> dict[str, Any]:
        """What a Model Predictive Shielding trigger needs here (``SafetyCoordinator(...,
        trigger=ShieldTrigger(**env.shield_model()))``): ``model``, ``safety_fn`` and
        ``envelope`` (:func:`~cogrun.envs.forest.shield.shield_model` of this robot's low-level
        controller).

        ``model`` predicts the state one decision (``dt``, the learning period by default)
        ahead; ``safety_fn`` is the safety state of a predicted state against the obstacles
        perceived now; ``envelope`` is the safety set with ``margin`` more ``d_min`` (the
        clearance the Rational-Agent restores), the invariant set the backup must reach.

        Examples:
            >>> import torch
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
        return shield_model(self.controller, self._safety_state, self.safety_set, self._low,
                            self._high, dt, margin)

    def rational_agent(self, route: bool = True, **kwargs):
        """The forest's Rational-Agent (:func:`~cogrun.envs.forest.shield.forest_navigator`):
        a :class:`~cogrun.navigation.CBFNavigator` with this robot's parameters, reading this
        env's perception (``obstacles()``, ``goal()``, ``runtime_map``); it restores
        ``RETURN_MARGIN`` beyond the safety set's ``d_min`` bound once handed control. With
        ``route`` (and the env's memory), it follows a route planned on the runtime map;
        ``route=False`` drives straight at the goal with the memoryless detour rule."""
        return forest_navigator(self.robot, self, self.safety_set, self.runtime_map,
                                self.action_mode, self.fast_hz, route, **kwargs)

    def set_supervisor(self, fn) -> None:
        """``fn(safety_state, state, learning_action) -> applied_action`` at every fast step,
        with float64 numpy vectors (the learning action held for the env step); the action
        returned may be an array or a tensor."""
        self.supervisor = fn

    def obstacles(self) -> np.ndarray:
        """The obstacle points of the latest scan, ``[N, 2]``, odometry frame."""
        return self.perception.obstacles()

    def goal(self) -> np.ndarray:
        """The goal in the odometry frame (what the robot's mission gives it)."""
        return self.perception.goal_odom

    def goal_distance(self, state):
        """The straight-line distance from the position in ``state`` (``[..., 12]``, odometry
        frame; a tensor or an array) to the goal: the progress a
        :class:`~cogrun.envs.StallTrigger` watches.

        Examples:
            >>> import torch
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> td = env.reset()
            >>> round(float(env.goal_distance(td["state"])), 2)   # home to goal
            30.0
        """
        return self.perception.goal_distance(state)


class ForestNavGym(TorchRLGymEnv):
    """``ForestNav`` as a gymnasium env (``gymnasium.make("cogrun/ForestNav-v0",
    robot="vehicle")``); keyword arguments go to :class:`ForestNav`.

    The observation is o = [s, z, goal]; ``info`` carries ``state``, ``safety_state``,
    ``reward_terms``, ``events`` and, when the episode ends, ``episode`` (the summary).
    The coordinator's fast loop is TorchRL-side: use ``ForestNav`` with a
    ``SafetyCoordinator`` for it.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 20}
    sim_class = ForestNav

    def info(self, td: TensorDictBase, done: bool) -> dict:
        info = super().info(td, done)
        info["events"] = {k: bool(v) for k, v in td["events"].items()}
        if done:
            info["episode"] = self.sim.summary()
        return info
