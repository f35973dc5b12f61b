"""Modules: the Rational-Agent controllers, the DDPG networks and the BlendedActor."""

from cogrun.modules.blended import BlendedActor, blend, experience_action
from cogrun.modules.networks import PAPER_HIDDEN, make_ddpg_actor_critic
from cogrun.modules.rational import (
    CBFNavigator,
    LQRPolicy,
    PHYTeacher,
    RationalPolicyError,
    dlqr_gain,
)

__all__ = [
    "PAPER_HIDDEN",
    "BlendedActor",
    "CBFNavigator",
    "LQRPolicy",
    "PHYTeacher",
    "RationalPolicyError",
    "blend",
    "dlqr_gain",
    "experience_action",
    "make_ddpg_actor_critic",
]
