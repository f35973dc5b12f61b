"""Env transforms: the :class:`SafetyCoordinator` (the paper's Coordinator, eq. 2), its
one-robot fast path, and the trigger rules that decide when the Rational-Agent takes over
(:class:`SetTrigger`, :class:`EnergyTrigger`, :class:`ShieldTrigger`, :class:`NeverTrigger`,
and :class:`StallTrigger` around any of them). Part of the envs layer (layer 5 of 8: safety →
replay → modules → navigation → **envs** → runtime → experiments → cli), where TorchRL keeps
its own transforms; it imports no robot env: it supervises any env that keeps the contract of
:mod:`cogrun.envs`.
"""

from cogrun.envs.transforms.coordinator import REWARD_TERM, SafetyCoordinator
from cogrun.envs.transforms.stall import StallTrigger
from cogrun.envs.transforms.triggers import (
    EnergyTrigger,
    NeverTrigger,
    SetTrigger,
    ShieldTrigger,
    Trigger,
    as_trigger,
)

__all__ = ["REWARD_TERM", "EnergyTrigger", "NeverTrigger", "SafetyCoordinator", "SetTrigger",
           "ShieldTrigger", "StallTrigger", "Trigger", "as_trigger"]
