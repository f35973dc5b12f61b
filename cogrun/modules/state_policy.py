"""``StatePolicy``: the TensorDict face every Rational-Agent shares
(:mod:`~cogrun.modules.feedback`, :mod:`~cogrun.navigation.navigator`)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key

__all__ = ["StatePolicy"]


class StatePolicy(TensorDictModuleBase):
    """A controller as a TensorDictModule: ``forward`` reads its one in-key (the state),
    writes ``control(state)`` to its one out-key (the action), and names the key when it is
    missing. ``in_keys`` and ``out_keys`` are TorchRL's (default ``["state"]`` and
    ``["action"]``; a string or a tuple is one key, as tensordict reads it); a subclass
    defines ``control``.

    Examples:
        >>> from tensordict import TensorDict
        >>> class Halve(StatePolicy):
        ...     def control(self, state):
        ...         return state / 2
        >>> Halve()(TensorDict({"state": torch.ones(2)}))["action"].tolist()
        [0.5, 0.5]
        >>> Halve(in_keys="s", out_keys=("robot", "u"))(TensorDict({"s": torch.ones(1)}))[
        ...     "robot", "u"].tolist()
        [0.5]
    """

    def __init__(self, in_keys: NestedKey | Sequence[NestedKey] = "state",
                 out_keys: NestedKey | Sequence[NestedKey] = "action") -> None:
        super().__init__()
        self.in_keys = _one_key(in_keys, "in_keys", type(self).__name__)
        self.out_keys = _one_key(out_keys, "out_keys", type(self).__name__)

    def control(self, state: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        state = tensordict.get(key, None)
        if state is None:
            raise KeyError(f"{type(self).__name__} needs {key!r} in the tensordict")
        tensordict.set(self.out_keys[0], self.control(state))
        return tensordict


def _one_key(keys: NestedKey | Sequence[NestedKey], name: str, owner: str) -> list[NestedKey]:
    """``[key]`` from one key (a string, or a tuple: one nested key) or a list of one."""
    keys = [keys] if isinstance(keys, str | tuple) else list(keys)
    if len(keys) != 1:
        raise ValueError(f"{owner} reads one state and writes one action: {name} must hold one "
                         f"key, got {keys}")
    return [unravel_key(keys[0])]
