"""Environments and the Coordinator: the SafetyCoordinator transform, its trigger rules, and the
MuJoCo robots (SafeCartPole now; ForestNav next)."""

from cogrun.envs.cartpole import SafeCartPole
from cogrun.envs.coordinator import REWARD_TERM, SafetyCoordinator
from cogrun.envs.triggers import EnergyTrigger, SetTrigger, ShieldTrigger, Trigger


def _register() -> None:
    """gymnasium ids: ``gymnasium.make("cogrun/SafeCartPole-v0")`` once ``cogrun.envs`` is
    imported (or ``gymnasium.make("cogrun.envs:cogrun/SafeCartPole-v0")``)."""
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if "cogrun/SafeCartPole-v0" not in gymnasium.registry:
        gymnasium.register("cogrun/SafeCartPole-v0",
                           entry_point="cogrun.envs.cartpole:SafeCartPoleGym",
                           max_episode_steps=None)


_register()

__all__ = ["REWARD_TERM", "EnergyTrigger", "SafeCartPole", "SafetyCoordinator", "SetTrigger",
           "ShieldTrigger", "Trigger"]
