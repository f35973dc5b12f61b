"""``StatePolicy``: the TensorDict face every Rational-Agent shares
(:mod:`~cogrun.modules.feedback`, :mod:`~cogrun.navigation.navigator`)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["StatePolicy"]


class StatePolicy(TensorDictModuleBase):
    """A controller as a TensorDictModule: ``forward`` reads ``state_key``, writes
    ``control(state)`` to ``action_key``, and names the key when it is missing.

    A subclass sets ``state_key``, ``action_key``, ``in_keys`` and ``out_keys`` and defines
    ``control``.

    Examples:
        >>> from tensordict import TensorDict
        >>> class Halve(StatePolicy):
        ...     def __init__(self):
        ...         super().__init__()
        ...         self.state_key, self.action_key = "state", "action"
        ...         self.in_keys, self.out_keys = ["state"], ["action"]
        ...     def control(self, state):
        ...         return state / 2
        >>> Halve()(TensorDict({"state": torch.ones(2)}))["action"].tolist()
        [0.5, 0.5]
    """

    state_key: NestedKey
    action_key: NestedKey

    def control(self, state: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.state_key, None)
        if state is None:
            raise KeyError(f"{type(self).__name__} needs {self.state_key!r} in the tensordict")
        tensordict.set(self.action_key, self.control(state))
        return tensordict
