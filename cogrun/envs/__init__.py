"""Environments and the Coordinator: the SafetyCoordinator transform and its trigger rules."""

from cogrun.envs.coordinator import REWARD_TERM, SafetyCoordinator
from cogrun.envs.triggers import EnergyTrigger, SetTrigger, ShieldTrigger, Trigger

__all__ = ["REWARD_TERM", "EnergyTrigger", "SafetyCoordinator", "SetTrigger", "ShieldTrigger",
           "Trigger"]
