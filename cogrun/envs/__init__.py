"""Environments and the Coordinator: trigger rules now; SafetyCoordinator and robots next."""

from cogrun.envs.triggers import EnergyTrigger, SetTrigger, ShieldTrigger, Trigger

__all__ = ["EnergyTrigger", "SetTrigger", "ShieldTrigger", "Trigger"]
