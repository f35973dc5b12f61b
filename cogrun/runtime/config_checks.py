"""The checks a config's fields go through, each naming the field and what is wrong
(:class:`~cogrun.runtime.errors.ConfigError`)."""

from __future__ import annotations

from cogrun.runtime.errors import ConfigError, check_count

__all__ = ["_choice", "_integer", "_numbers", "_positive"]


def _positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


def _integer(obj, name: str, low: int) -> None:
    check_count(getattr(obj, name), f"{type(obj).__name__}.{name}", low)


def _numbers(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{type(obj).__name__}.{name} must be a number, got {value!r}")


def _choice(obj, name: str, choices) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ConfigError(f"{type(obj).__name__}.{name} must be one of {list(choices)}, got "
                          f"{value!r}")
