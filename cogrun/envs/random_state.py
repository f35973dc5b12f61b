"""What a CogRun env's next episodes depend on besides its constructor: its random state.

:class:`RandomStateMixin` gives an env with an episode counter ``_episode`` (and, if it draws
random numbers, a ``numpy`` generator ``_rng``) the public pair a checkpoint uses:
:meth:`~RandomStateMixin.random_state` and :meth:`~RandomStateMixin.set_random_state`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cogrun.checks import check_integer

__all__ = ["RandomStateMixin"]

_KEYS = ("bit_generator", "episode")


class RandomStateMixin:
    """``random_state()`` / ``set_random_state(state)`` over ``self._episode`` (the episodes
    begun since the seed, -1 before the first) and ``self._rng`` (a ``numpy.random.Generator``,
    where the env has one): an env built with the same arguments and given another's random
    state produces the same next episode as it.

    Examples:
        >>> from cogrun.envs import SafeCartPole
        >>> a, b = SafeCartPole(seed=0), SafeCartPole(seed=1)
        >>> _ = a.reset()
        >>> b.set_random_state(a.random_state())
        >>> bool((a.reset()["state"] == b.reset()["state"]).all())
        True
    """

    def random_state(self) -> dict[str, Any]:
        """``{"bit_generator": the generator's state, "episode": the episode counter}`` (no
        ``"bit_generator"`` for an env that draws no random numbers): a copy, for a
        checkpoint."""
        state: dict[str, Any] = {}
        rng = getattr(self, "_rng", None)
        if rng is not None:
            state["bit_generator"] = rng.bit_generator.state
        state["episode"] = self._episode
        return state

    def set_random_state(self, state: Mapping[str, Any]) -> None:
        """Restores a :meth:`random_state`; a key it lacks leaves that part as it is."""
        if not isinstance(state, Mapping):
            raise TypeError(f"state must be a dict from random_state(), got "
                            f"{type(state).__name__}")
        unknown = sorted(set(state) - set(_KEYS))
        if unknown:
            raise ValueError(f"unknown random-state keys {unknown}; keys: {list(_KEYS)}")
        if "bit_generator" in state:
            rng = getattr(self, "_rng", None)
            if rng is None:
                raise ValueError(f"{type(self).__name__} draws no random numbers: its random "
                                 f"state has no 'bit_generator'")
            rng.bit_generator.state = state["bit_generator"]
        if "episode" in state:
            self._episode = check_integer(state["episode"], "episode", -1)
