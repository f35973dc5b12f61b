"""The error the Rational-Agent controllers raise (:mod:`cogrun.modules.feedback`,
:mod:`cogrun.navigation.navigator`)."""

from __future__ import annotations

__all__ = ["RationalPolicyError"]


class RationalPolicyError(RuntimeError):
    """A rational controller produced an action it cannot vouch for (non-finite, out of spec)."""
