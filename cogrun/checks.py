"""Argument checks shared across the package: one mistake, one message (an integer's bounds;
a key set renamed by name).

A leaf module: it imports nothing of the package, so any layer may use it.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

__all__ = ["check_integer", "renamed_keys"]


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


def renamed_keys(keys: Any, owner: str, *, optional: bool = False, **new: Any) -> Any:
    """A copy of the key set ``keys`` (a dataclass of tensordict keys, by name) with ``new``
    renamed, as TorchRL's ``set_keys`` does: an unknown name, two keys the same, or ``None``
    (a key that is off) where not ``optional``, is a ``ValueError`` naming ``owner`` and
    them.

    Examples:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Keys:
        ...     state: object = "state"
        ...     action: object = "action"
        >>> renamed_keys(Keys(), "Policy", state=["robot", "state"])
        Keys(state=('robot', 'state'), action='action')
        >>> renamed_keys(Keys(), "Policy", action="state")
        Traceback (most recent call last):
        ...
        ValueError: Policy's keys must differ, got ['state'] more than once
    """
    known = [f.name for f in fields(keys)]
    for name in new:
        if name not in known:
            raise ValueError(f"{owner} has no key {name!r}; its keys: {known}")
        if new[name] is None and not optional:
            raise ValueError(f"{owner}'s key {name!r} cannot be None")
    out = replace(keys, **{n: None if k is None else _key(k) for n, k in new.items()})
    values = [v for v in (getattr(out, n) for n in known) if v is not None]
    clash = sorted({str(v) for v in values if values.count(v) > 1})
    if clash:
        raise ValueError(f"{owner}'s keys must differ, got {clash} more than once")
    return out


def _key(key: Any) -> str | tuple[str, ...]:
    """One tensordict key: a string, or a nested key as a flat tuple of strings."""
    if isinstance(key, str):
        return key
    flat: list[str] = []
    for part in key:
        flat.extend([part] if isinstance(part, str) else _key(part))
    return flat[0] if len(flat) == 1 else tuple(flat)
