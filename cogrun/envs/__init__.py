"""Environments and the Coordinator: the SafetyCoordinator transform, its trigger rules, and the
MuJoCo robots (SafeCartPole now; ForestNav next)."""

from cogrun.envs.cartpole import SafeCartPole
from cogrun.envs.coordinator import REWARD_TERM, SafetyCoordinator
from cogrun.envs.triggers import EnergyTrigger, SetTrigger, ShieldTrigger, Trigger

__all__ = ["REWARD_TERM", "EnergyTrigger", "SafeCartPole", "SafetyCoordinator", "SetTrigger",
           "ShieldTrigger", "Trigger"]
