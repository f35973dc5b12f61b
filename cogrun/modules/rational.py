"""Rational-Agent controllers: non-learning, verifiable policies (paper section "Rational-Agent").

They are plain TensorDict modules that read a state key and write an action key, so the
``SafetyCoordinator`` can call any of them the same way. Each checks its own output: a
non-finite action raises :class:`RationalPolicyError` (the coordinator then applies the env's
emergency action), and an action outside the action spec is saturated to it (or refused, with
``on_violation="raise"``).

The controllers live in :mod:`cogrun.modules.feedback` (``LQRPolicy``, ``PHYTeacher``,
``dlqr_gain``), :mod:`cogrun.modules.cbf` (``cbf_constraints``, ``cbf_qp_2d``) and
:mod:`cogrun.modules.navigator` (``CBFNavigator``); this module gathers them under one name.
"""

from cogrun.modules.cbf import cbf_constraints, cbf_qp_2d
from cogrun.modules.errors import RationalPolicyError
from cogrun.modules.feedback import LQRPolicy, PHYTeacher, dlqr_gain
from cogrun.modules.navigator import CBFNavigator

__all__ = [
    "CBFNavigator",
    "LQRPolicy",
    "PHYTeacher",
    "RationalPolicyError",
    "cbf_constraints",
    "cbf_qp_2d",
    "dlqr_gain",
]
