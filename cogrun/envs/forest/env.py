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

from typing import ClassVar

from tensordict import TensorDictBase

from cogrun.envs.forest.ground import GroundRobot
from cogrun.envs.forest.shield import BLEND_BAND, RETURN_MARGIN, braking_room
from cogrun.envs.forest.sim import ForestSim
from cogrun.envs.forest.trip import EVENTS, REWARD_TERMS
from cogrun.envs.gym_adapter import TorchRLGymEnv

__all__ = ["BLEND_BAND", "EVENTS", "RETURN_MARGIN", "REWARD_TERMS", "ForestNav", "ForestNavGym",
           "braking_room"]


class ForestNav(GroundRobot, ForestSim):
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
