"""What the env contract (:mod:`cogrun.envs.contract`) asks of a ground robot, written once
for the simulated forest robot (:class:`~cogrun.envs.forest.ForestNav`) and a real one
(:class:`~cogrun.envs.ros2.Ros2Robot`): the blending envelope, the shield model, the
Rational-Agent, the supervisor hook and the perception protocol, all read from what the robot
senses (``perception``, a :class:`~cogrun.envs.forest.sensing.ForestPerception`).

A class that mixes :class:`GroundRobot` in sets ``robot``, ``perception``, ``runtime_map``,
``safety_set``, ``action_mode``, ``fast_hz``, ``frequency`` (the learning rate), ``controller``
(its :class:`~cogrun.envs.forest.control.LowLevelController`), ``supervisor`` and the action
bounds ``_low``/``_high``, and has ``_safety_state(s, height=None)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cogrun.envs.forest.shield import (
    BLEND_BAND,
    RETURN_MARGIN,
    forest_navigator,
    one_sided_envelope,
    shield_model,
)
from cogrun.safety import SafetyEnvelope

__all__ = ["GroundRobot"]


class GroundRobot:
    """The env contract of a ground robot that navigates by what it senses (module
    docstring)."""

    def blending_envelope(self, band: float = BLEND_BAND) -> SafetyEnvelope:
        """The envelope whose ``η(y) = min(yᵀPy, 1)`` weights the experience action
        (BlendedActor): the safety set's ellipsoid, with the one-sided ``d_min ≥ d₀`` row
        written as the box ``[d₀, d₀ + 2·band]`` and marked one-sided, so the ``d_min`` term is
        ``((d₀ + band − d_min) / band)²`` within ``band`` of the bound and 0 farther out: the
        Rational-Agent's experience weighs in as an obstacle nears, the actor drives alone in
        the open (the rate rows are two-sided as in the safety set).

        Examples:
            >>> import torch
            >>> from cogrun.envs import ForestNav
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
            >>> from cogrun.envs import ForestNav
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
            >>> from cogrun.envs import ForestNav
            >>> env = ForestNav(robot="vehicle", max_steps=5, seed=0)
            >>> td = env.reset()
            >>> round(float(env.goal_distance(td["state"])), 2)   # home to goal
            30.0
        """
        return self.perception.goal_distance(state)
