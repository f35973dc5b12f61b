"""Modules: the Rational-Agent controllers and the DDPG networks (BlendedActor comes next)."""

from cogrun.modules.networks import PAPER_HIDDEN, make_ddpg_actor_critic
from cogrun.modules.rational import LQRPolicy, PHYTeacher, RationalPolicyError, dlqr_gain

__all__ = [
    "PAPER_HIDDEN",
    "LQRPolicy",
    "PHYTeacher",
    "RationalPolicyError",
    "dlqr_gain",
    "make_ddpg_actor_critic",
]
