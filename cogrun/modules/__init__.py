"""Modules: the Rational-Agent controllers (and, next, the networks and BlendedActor)."""

from cogrun.modules.rational import LQRPolicy, PHYTeacher, RationalPolicyError, dlqr_gain

__all__ = ["LQRPolicy", "PHYTeacher", "RationalPolicyError", "dlqr_gain"]
