"""Environments and the Coordinator: the SafetyCoordinator transform, its trigger rules, and the
MuJoCo robots (SafeCartPole, ForestNav)."""

from cogrun.envs.cartpole import SafeCartPole
from cogrun.envs.coordinator import REWARD_TERM, SafetyCoordinator
from cogrun.envs.forest import ForestNav
from cogrun.envs.triggers import (
    EnergyTrigger,
    NeverTrigger,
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
                           entry_point="cogrun.envs.cartpole:SafeCartPoleGym",
                           max_episode_steps=None)
    if "cogrun/ForestNav-v0" not in gymnasium.registry:
        gymnasium.register("cogrun/ForestNav-v0", entry_point="cogrun.envs.forest:ForestNavGym",
                           max_episode_steps=None)


_register()

__all__ = ["REWARD_TERM", "EnergyTrigger", "ForestNav", "NeverTrigger", "SafeCartPole",
           "SafetyCoordinator", "SetTrigger", "ShieldTrigger", "StallTrigger", "Trigger"]
