"""Envs: the robots and the transform that keeps them safe. Layer 5 of 8 (safety → replay →
modules → navigation → **envs** → runtime → experiments → cli): :mod:`.transforms` holds the
:class:`SafetyCoordinator` and its triggers, :mod:`.forest` the forest robot
(:class:`ForestNav`), :mod:`.cartpole` Real-DRL's cart-pole (:class:`SafeCartPole`); beside
them the env contract every robot env keeps (:mod:`.contract`), the gymnasium face of both,
their random state and the per-step scalars.
"""

from cogrun.envs.cartpole import SafeCartPole
from cogrun.envs.contract import (
    FastLoop,
    Perceiving,
    RationalAgent,
    SafeEnv,
    check_robot_env,
)
from cogrun.envs.forest import ForestNav
from cogrun.envs.transforms import (
    REWARD_TERM,
    EnergyTrigger,
    NeverTrigger,
    SafetyCoordinator,
    SetTrigger,
    ShieldTrigger,
    StallTrigger,
    Trigger,
)


def _register() -> None:
    """gymnasium ids: ``gymnasium.make("cogrun/SafeCartPole-v0")`` and
    ``gymnasium.make("cogrun/ForestNav-v0", robot="vehicle")`` once ``cogrun.envs`` is imported
    (or ``gymnasium.make("cogrun.envs:cogrun/ForestNav-v0")``)."""
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if "cogrun/SafeCartPole-v0" not in gymnasium.registry:
        gymnasium.register("cogrun/SafeCartPole-v0",
                           entry_point="cogrun.envs.cartpole.env:SafeCartPoleGym",
                           max_episode_steps=None)
    if "cogrun/ForestNav-v0" not in gymnasium.registry:
        gymnasium.register("cogrun/ForestNav-v0", entry_point="cogrun.envs.forest.env:ForestNavGym",
                           max_episode_steps=None)


_register()

__all__ = ["REWARD_TERM", "EnergyTrigger", "FastLoop", "ForestNav", "NeverTrigger", "Perceiving",
           "RationalAgent", "SafeCartPole", "SafeEnv", "SafetyCoordinator", "SetTrigger",
           "ShieldTrigger", "StallTrigger", "Trigger", "check_robot_env"]
