"""Argument checks shared across the package: one mistake, one message.

A leaf module: it imports nothing of the package, so any layer may use it.
"""

from __future__ import annotations

__all__ = ["check_integer"]


def check_integer(value: object, name: str, low: int = 0, *, optional: bool = False) -> int:
    """``value`` if it is an integer ``>= low`` (a ``bool`` is not one), else a ``ValueError``
    naming ``name``, the bound and the value; ``optional``: ``None`` passes too.

    Examples:
        >>> check_integer(3, "k", 1)
        3
        >>> check_integer(True, "k", 1)
        Traceback (most recent call last):
        ...
        ValueError: k must be an integer >= 1, got True
        >>> check_integer(None, "threads", 1, optional=True) is None
        True
    """
    if optional and value is None:
        return value
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        kind = "None or an integer" if optional else "an integer"
        raise ValueError(f"{name} must be {kind} >= {low}, got {value!r}")
    return value
