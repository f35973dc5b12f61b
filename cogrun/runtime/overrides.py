"""Config overrides as nested dicts (a YAML file, ``--set``, a preset, an experiment's task):
:func:`merge` writes them over a config's dict section by section, and :data:`RENAMED` reads a
key's older name as its new one (the stored configs under ``results/`` say ``loop.episodes``
and ``coordinator.stall_patience``, ..., now ``loop.trips`` and ``stall.patience``, ...).

Examples:
    >>> merge({"loop": {"trips": 5, "learner": "sync"}, "seed": 0}, {"loop": {"episodes": 8}})
    {'loop': {'trips': 8, 'learner': 'sync'}, 'seed': 0}
"""

from __future__ import annotations

from typing import Any

from cogrun.runtime.errors import ConfigError

__all__ = ["RENAMED", "merge", "renamed"]

#: keys a config may still use under their older name: (section, old) -> (section, new)
RENAMED = {("loop", "episodes"): ("loop", "trips"),
           **{("coordinator", f"stall_{k}"): ("stall", k)
              for k in ("patience", "progress", "resume", "setback", "escalate", "finish")}}


def merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``overrides`` written over it, section by section (a copy)."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"config overrides must be a mapping, got {overrides!r}")
    base, overrides = renamed(base), renamed(overrides)
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def renamed(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` (a config or overrides, nested dicts) with the older key names of
    :data:`RENAMED` under their new ones (a copy where anything changed); both names in one
    section is an error."""
    out = data
    for (section, old), (to, new) in RENAMED.items():
        part = out.get(section)
        if not isinstance(part, dict) or old not in part:
            continue
        target = out.get(to) if to != section else part
        if target is not None and not isinstance(target, dict):
            continue  # (the section's own check names a section that is no mapping)
        if target is not None and new in target:
            raise ConfigError(f"the config has both '{section}.{old}' and '{to}.{new}' (the "
                              f"same setting: '{section}.{old}' is its older name); keep "
                              f"'{to}.{new}'")
        if to == section:
            out = {**out, section: {(new if k == old else k): v for k, v in part.items()}}
        else:
            out = {**out, section: {k: v for k, v in part.items() if k != old},
                   to: {**(target or {}), new: part[old]}}
    return out
