"""What :class:`~cogrun.replay.CognitiveSampler` reads as an experience instance, whatever a
TorchRL storage holds, and which storages it can read.

An instance is read as parts, one ``[n, d]`` tensor per key (:mod:`cogrun.replay.instances`
names the leaves: a TensorDict's nested keys, a pytree's paths, ``()`` a plain tensor). Its
:class:`InstanceLayout` is fixed by the first data the sampler checks or draws from
(:func:`resolve_layout`); keys given to the sampler are used as they are, and without them:

* **instance**: the RL keys :data:`DEFAULT_INSTANCE_KEYS`, ``I_i = concat(o_i, a_i, o_{i+1},
  r_i)`` (eq. 4), where the data has all four; else every floating-point leaf, each flattened
  per item and concatenated in :func:`leaf_order`, sorted by key (step by step: integer
  steps, the positions in a list or tuple, in numerical order before string steps in
  alphabetical order). Integer and boolean leaves (the ``"index"`` that TorchRL's TensorDict
  writers add, ``done`` flags) are left out. A plain tensor is its own instance, flattened per
  item (integer and boolean data in the default float dtype).
* **infusion** (eq. 7): ``(‖o‖ + ‖a‖)·e^r`` from :data:`DEFAULT_INFUSION_KEYS` where the data
  has all three; else the instance's norm ``‖I_i‖`` (eq. 7 with ``o = I_i``, no action and
  ``r = 0``), so the families (eq. 8) group instances by norm.

The same rule reads a dict pytree holding the RL keys as the RL instance: its paths are the
nested keys.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import is_tensor_collection
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.storages import Storage, TensorStorage

from cogrun.replay.instances import as_key, key_name, leaf_map

__all__ = [
    "DEFAULT_INFUSION_KEYS",
    "DEFAULT_INSTANCE_KEYS",
    "InstanceLayout",
    "check_storage",
    "leaf_dtypes",
    "leaf_order",
    "resolve_layout",
]

DEFAULT_INSTANCE_KEYS: tuple[NestedKey, ...] = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
)
DEFAULT_INFUSION_KEYS: tuple[NestedKey, NestedKey, NestedKey] = (
    "observation",
    "action",
    ("next", "reward"),
)


@dataclass(frozen=True)
class InstanceLayout:
    """What an instance is made of.

    Attributes:
        keys: the parts of the instance, in order.
        infusion: the ``(o, a, r)`` keys of the infusion (eq. 7), or ``None``: the infusion is
            the instance's norm.

    Examples:
        >>> layout = InstanceLayout(("a", ("next", "reward")), None)
        >>> layout.read_keys, layout.reward_key
        (('a', ('next', 'reward')), None)
    """

    keys: tuple[NestedKey, ...]
    infusion: tuple[NestedKey, NestedKey, NestedKey] | None

    @property
    def read_keys(self) -> tuple[NestedKey, ...]:
        """Every key read: the parts, then the infusion's other keys."""
        return tuple(dict.fromkeys(self.keys + (self.infusion or ())))

    @property
    def reward_key(self) -> NestedKey | None:
        """The infusion's reward key (one value per item), ``None`` without one."""
        return None if self.infusion is None else self.infusion[2]


def leaf_dtypes(data: Any) -> dict[NestedKey, torch.dtype]:
    """The dtype of every tensor leaf of ``data`` (a TensorDict or tensorclass, a tensor, a
    pytree of tensors, or a :func:`~cogrun.replay.instances.leaf_map`), by key.

    Examples:
        >>> from tensordict import TensorDict
        >>> leaf_dtypes(TensorDict({"a": torch.zeros(2), "n": {"i": torch.ones(2).long()}}, [2]))
        {'a': torch.float32, ('n', 'i'): torch.int64}
    """
    if is_tensor_collection(data):
        items = data.items(include_nested=True, leaves_only=True)
    else:
        items = leaf_map(data).items()
    return {as_key(k): v.dtype for k, v in items if isinstance(v, torch.Tensor)}


def leaf_order(key: NestedKey) -> tuple[tuple[int, int, str], ...]:
    """The sort key of the default instance's leaves: step by step, integer steps in numerical
    order before string steps in alphabetical order.

    Examples:
        >>> sorted(["b", ("a", 1), ("a", 0), 30, ("next", "reward")], key=leaf_order)
        [30, ('a', 0), ('a', 1), 'b', ('next', 'reward')]
    """
    steps = key if isinstance(key, tuple) else (key,)
    return tuple((0, s, "") if isinstance(s, int) else (1, 0, str(s)) for s in steps)


def resolve_layout(
    data: Any,
    instance_keys: Sequence[NestedKey] | None = None,
    infusion_keys: Sequence[NestedKey] | None = None,
) -> InstanceLayout:
    """The :class:`InstanceLayout` of ``data`` (the stored data, or a batch or query like it):
    the keys given, else the defaults of the module docstring.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"b": torch.zeros(2, 3), "a": torch.zeros(2, 1),
        ...                  "index": torch.zeros(2, dtype=torch.long)}, [2])
        >>> resolve_layout(td)
        InstanceLayout(keys=('a', 'b'), infusion=None)
        >>> resolve_layout(torch.zeros(5, 2, dtype=torch.long)).keys
        ((),)
    """
    dtypes = leaf_dtypes(data) if instance_keys is None or infusion_keys is None else {}
    if instance_keys is not None:
        keys = tuple(as_key(k) for k in instance_keys)
    elif all(k in dtypes for k in DEFAULT_INSTANCE_KEYS):
        keys = DEFAULT_INSTANCE_KEYS
    elif list(dtypes) == [()]:  # a plain tensor
        keys = ((),)
    else:
        keys = tuple(sorted((k for k, dtype in dtypes.items() if dtype.is_floating_point),
                            key=leaf_order))
        if not keys:
            raise ValueError(
                f"CognitiveSampler found no floating-point leaf to build instances from "
                f"(leaves: {sorted(f'{key_name(k)}: {d}' for k, d in dtypes.items())}); "
                f"name the keys to read with instance_keys="
            )
    if infusion_keys is not None:
        infusion = tuple(as_key(k) for k in infusion_keys)
    elif all(k in dtypes for k in DEFAULT_INFUSION_KEYS):
        infusion = DEFAULT_INFUSION_KEYS
    else:
        infusion = None
    return InstanceLayout(keys, infusion)


def check_storage(storage: Storage, high: int) -> int:
    """The number of stored items, after checking that CognitiveSampler can read ``storage``:
    a 1-d, non-empty TensorStorage whose writes it was told of (to ``high`` slots).

    Examples:
        >>> from torchrl.data import ListStorage
        >>> check_storage(ListStorage(10), 0)
        Traceback (most recent call last):
        ...
        TypeError: CognitiveSampler needs a TensorStorage (...), got ListStorage: ...
    """
    if not isinstance(storage, TensorStorage):
        raise TypeError(
            f"CognitiveSampler needs a TensorStorage (LazyTensorStorage, LazyMemmapStorage), "
            f"got {type(storage).__name__}: it reads every stored item as tensors"
        )
    n = len(storage)
    if n == 0:
        raise RuntimeError("CognitiveSampler: cannot sample from an empty replay buffer")
    if storage.ndim != 1:
        raise ValueError(f"CognitiveSampler needs a 1-d storage, got ndim={storage.ndim}")
    if n > high:
        raise RuntimeError(
            f"CognitiveSampler is out of step with its storage: the storage holds {n} items "
            f"but the sampler was told of writes to {high} slots. It needs to be told of every "
            f"write (ReplayBuffer and TensorDictReplayBuffer tell it; PrioritizedReplayBuffer "
            f"with sync=False does not): attach the sampler before writing, or load its state "
            f"together with the storage (rb.loads)."
        )
    return n
