"""What a user can get wrong, as one family of errors: :class:`UserError` and its kinds.

A :class:`UserError` is a mistake in what the user gave: a config or a preset, an argument, a
file or folder named, a run folder that is not what the command needs, a cluster address. The
``cogrun`` command prints one line for it and exits 2; any other exception is a bug and keeps
its traceback (exit 1). Each kind is also the builtin error a caller would catch for it, so
``except ValueError`` still catches a bad config:

- :class:`ConfigError` (a ``ValueError``): a config field, a preset, an argument value;
- :class:`MissingError` (a ``FileNotFoundError``): a file or folder named that is not there;
- :class:`RunExistsError` (a ``FileExistsError``): a fresh life asked for in a run folder that
  holds one;
- elsewhere: :class:`~cogrun.runtime.checkpoint.CheckpointError`,
  :class:`~cogrun.runtime.lock.RunDirBusyError`,
  :class:`~cogrun.experiments.ray_backend.ClusterUnreachableError`.

Examples:
    >>> try:
    ...     check_count(0, "jobs", 1)
    ... except ValueError as err:
    ...     print(type(err).__name__, isinstance(err, UserError), err)
    ConfigError True jobs must be an integer >= 1, got 0
"""

from __future__ import annotations

from cogrun.checks import check_integer

__all__ = ["ConfigError", "MissingError", "RunExistsError", "UserError", "check_count"]


class UserError(Exception):
    """A mistake in the user's input (see the module docstring): one line, exit 2."""


class ConfigError(UserError, ValueError):
    """A config field, a preset or an argument that is not valid."""


class MissingError(UserError, FileNotFoundError):
    """A file or folder the user named is not there."""


class RunExistsError(UserError, FileExistsError):
    """A new life was asked for in a run folder that already holds one."""


def check_count(value: object, name: str, low: int = 0, *, optional: bool = False) -> int:
    """:func:`cogrun.checks.check_integer` on a value the user gave: its error a
    :class:`ConfigError`."""
    try:
        return check_integer(value, name, low, optional=optional)
    except ValueError as err:
        raise ConfigError(str(err)) from None
