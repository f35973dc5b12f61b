"""Experience instances as :class:`~cogrun.replay.CognitiveSampler` reads them: out of a TorchRL
storage, checked (keys present, values finite, widths the stored ones) and featurised (their
family, eqs. 7 and 8).

An instance is ``I_i = concat(o_i, a_i, o_{i+1}, r_i)`` (eq. 4), one ``[n, d]`` tensor per key
as TorchRL stores it; :func:`~cogrun.replay.memory.instance_features` concatenates them. A key
names a leaf of the stored data: a TensorDict's (or tensorclass's) nested key, a pytree's path
(:func:`leaf_map`), ``()`` a plain tensor; :mod:`cogrun.replay.layout` says which keys make an
instance.

Storage access. :func:`key_tensors` reads TorchRL's private ``TensorStorage._storage`` (the
TensorDict of every slot). TorchRL 0.15's public ``storage.get(slice(0, n))`` returns the same
data without copying, but it builds a new TensorDict over every stored leaf twice (its
``_storage[:len]``, then ``[0:n]``), 0.1–3 ms a call for the 4 to 60 leaves of a life's
transitions, against about 10 µs for looking up the few keys the sampler reads: as much as the
draw itself. A TorchRL that renames the attribute makes :func:`key_tensors` raise (it never
falls back silently), and ``tests/replay/test_sampler.py`` checks the attribute against the
public read.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase, is_tensor_collection
from tensordict.utils import NestedKey
from torch.utils._pytree import tree_flatten_with_path
from torchrl.data.replay_buffers.storages import Storage

from cogrun.replay.memory import family_id, infusion_from_norms

__all__ = [
    "as_key",
    "check_finite",
    "check_widths",
    "contiguous_runs",
    "get_key",
    "instance_families",
    "instance_widths",
    "key_name",
    "key_tensors",
    "leaf_map",
    "non_finite_detail",
    "query_instance",
    "storage_device",
    "stored_items",
]

Rows = TensorDictBase | Mapping[NestedKey, torch.Tensor]  # what get_key reads

_STORAGE_ATTR = "_storage"  # TorchRL 0.15: TensorStorage's TensorDict of all slots
_MISSING = object()
_SMALL_BATCH = 64  # up to this many rows, featurise them concatenated


def as_key(key: NestedKey) -> NestedKey:
    """The canonical form of a nested key: a tuple, or a string for a one-level key.

    Examples:
        >>> as_key(["next", "reward"]), as_key(("observation",))
        (('next', 'reward'), 'observation')
    """
    if isinstance(key, list):
        key = tuple(key)
    if isinstance(key, tuple) and len(key) == 1:
        key = key[0]
    return key


def key_name(key: NestedKey) -> str:
    """How messages name a key: its ``repr``, ``the tensor`` for a plain tensor's ``()``.

    Examples:
        >>> key_name(("next", "reward")), key_name(())
        ("('next', 'reward')", 'the tensor')
    """
    return "the tensor" if key == () else repr(key)


def leaf_map(data: Any) -> dict[NestedKey, torch.Tensor]:
    """The tensor leaves of a tensor or a pytree of tensors (dicts, lists, tuples), by key: the
    leaf's path of dict keys and sequence positions as a nested key (``("b", "c", 0)``; one
    step is the step itself), ``()`` for a plain tensor.

    Examples:
        >>> tree = {"a": torch.zeros(2, 1), "b": {"c": [torch.ones(2, 3)]}, 30: torch.ones(2)}
        >>> {k: tuple(v.shape) for k, v in leaf_map(tree).items()}
        {'a': (2, 1), ('b', 'c', 0): (2, 3), 30: (2,)}
        >>> list(leaf_map(torch.zeros(4, 2)))
        [()]
    """
    leaves, _ = tree_flatten_with_path(data)
    return {as_key(tuple(_path_step(step) for step in path)): leaf for path, leaf in leaves
            if isinstance(leaf, torch.Tensor)}


def _path_step(entry: Any) -> Any:
    for attr in ("key", "idx", "name"):  # MappingKey, SequenceKey, GetAttrKey
        if hasattr(entry, attr):
            return getattr(entry, attr)
    return str(entry)


def get_key(td: Rows, key: NestedKey, where: str = "the stored data") -> torch.Tensor:
    """``td[key]`` as a plain tensor (a memmap becomes a view), from a TensorDict or a
    :func:`leaf_map`; a ``KeyError`` naming the keys present when it is missing.

    Examples:
        >>> from tensordict import TensorDict
        >>> get_key(TensorDict({"o": torch.ones(2, 3)}, [2]), "o").shape
        torch.Size([2, 3])
    """
    value = td.get(key, None)
    if value is None:
        present = (sorted(map(str, td.keys(include_nested=True, leaves_only=True)))
                   if is_tensor_collection(td) else sorted(map(key_name, td)))
        raise KeyError(f"instance key {key_name(key)} is missing from {where}; present keys: "
                       f"{present}")
    return value.as_subclass(torch.Tensor)


def stored_items(storage: Storage, n: int) -> Rows:
    """What :func:`key_tensors` reads: the storage's TensorDict of all slots, rows ``0 .. n − 1``
    of a storage of tensorclasses, or the :func:`leaf_map` of a storage of tensors or pytrees
    (views, no copy); a ``RuntimeError`` if TorchRL moved the attribute (module docstring).

    Examples:
        >>> from torchrl.data import LazyTensorStorage
        >>> storage = LazyTensorStorage(10)
        >>> storage.set(torch.arange(3), torch.ones(3, 2))
        >>> {k: tuple(v.shape) for k, v in stored_items(storage, 3).items()}
        {(): (10, 2)}
    """
    stored = getattr(storage, _STORAGE_ATTR, _MISSING)
    if stored is _MISSING:
        raise RuntimeError(
            f"{type(storage).__name__} has no attribute {_STORAGE_ATTR!r}: the TensorDict of all "
            f"slots that CognitiveSampler reads (TorchRL 0.15's TensorStorage). This TorchRL "
            f"stores it elsewhere; cogrun.replay.instances.key_tensors needs updating."
        )
    if isinstance(stored, TensorDictBase):
        return stored
    if is_tensor_collection(stored):  # a tensorclass
        return storage.get(slice(0, n))
    return leaf_map(stored)


def key_tensors(
    storage: Storage, keys: Sequence[NestedKey], n: int, reward_key: NestedKey | None
) -> dict[NestedKey, torch.Tensor]:
    """``[n, d]`` views (no copy) of rows ``0 .. n − 1`` of the stored tensors of ``keys``
    (:func:`stored_items`), integer data in the default float dtype; ``reward_key``, unless
    ``None``, must hold one value a row.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> storage = LazyTensorStorage(10)
        >>> data = TensorDict({"o": torch.ones(3, 2), "r": torch.zeros(3)}, [3])
        >>> storage.set(torch.arange(3), data)
        >>> {k: tuple(v.shape) for k, v in key_tensors(storage, ["o", "r"], 3, "r").items()}
        {'o': (3, 2), 'r': (3, 1)}
    """
    td = stored_items(storage, n)
    out = {}
    for key in keys:
        value = get_key(td, key)[:n].reshape(n, -1)  # memmap -> plain tensor view
        if not value.is_floating_point():
            value = value.to(torch.get_default_dtype())
        out[key] = value
    if reward_key is not None and out[reward_key].shape[1] != 1:
        raise ValueError(
            f"the reward {reward_key!r} must hold one value per transition, got "
            f"{out[reward_key].shape[1]} per transition"
        )
    return out


def storage_device(storage: Storage) -> torch.device:
    """The device of a storage's tensors (``"auto"`` and none: the CPU).

    Examples:
        >>> from torchrl.data import LazyTensorStorage
        >>> storage_device(LazyTensorStorage(10))
        device(type='cpu')
    """
    device = getattr(storage, "device", None)
    if device is None or device == "auto":
        return torch.device("cpu")
    return torch.device(device)


def contiguous_runs(
    tensors: dict[NestedKey, torch.Tensor], idx: torch.Tensor, max_runs: int = 8
) -> Iterator[tuple[torch.Tensor, dict[NestedKey, torch.Tensor]]]:
    """Yields ``(slots, rows)`` over sorted slots ``idx``: slices (views, no copy) for
    contiguous runs, as ring-buffer writes are, or one gathered copy when there are
    ``max_runs`` breaks or more.

    Examples:
        >>> rows = {"x": torch.arange(10.0).reshape(10, 1)}
        >>> [s.tolist() for s, _ in contiguous_runs(rows, torch.tensor([2, 3, 7]))]
        [[2, 3], [7]]
    """
    breaks = (idx[1:] - idx[:-1] != 1).nonzero().reshape(-1) + 1
    if breaks.numel() >= max_runs:
        yield idx, {k: t.index_select(0, idx) for k, t in tensors.items()}
        return
    bounds = [0, *breaks.tolist(), idx.numel()]
    for a, b in itertools.pairwise(bounds):
        lo, hi = int(idx[a]), int(idx[b - 1]) + 1
        yield idx[a:b], {k: t[lo:hi] for k, t in tensors.items()}


def non_finite_detail(rows: dict[NestedKey, torch.Tensor], index: torch.Tensor) -> str:
    """Names the keys and indices (``index[i]`` for row ``i``) of non-finite values in ``rows``.

    Examples:
        >>> non_finite_detail({"r": torch.tensor([[0.0], [float("nan")]])}, torch.tensor([5, 6]))
        "'r' at index [6]"
    """
    parts = []
    for key, value in rows.items():
        bad = ~torch.isfinite(value.reshape(value.shape[0], -1)).all(-1)
        if bool(bad.any()):
            parts.append(f"{key_name(key)} at index {index[bad].tolist()}")
    return "; ".join(parts) or "a norm overflows float32"


def check_finite(data: Any, keys: Sequence[NestedKey]) -> None:
    """Raises ``KeyError`` for a missing key of ``keys``, ``ValueError`` naming the batch
    indices and key of any non-finite value of ``data``: a TensorDict (any batch shape,
    flattened), or a tensor or pytree of tensors (batch along the first dimension).

    Examples:
        >>> from tensordict import TensorDict
        >>> check_finite(TensorDict({"r": torch.tensor([0.0, float("inf")])}, [2]), ["r"])
        Traceback (most recent call last):
        ...
        ValueError: non-finite values in the data: 'r' at index [1]
    """
    if is_tensor_collection(data):
        flat = data.reshape(-1)
        count = flat.shape[0]
    else:
        flat = leaf_map(data)
        count = next(iter(flat.values())).shape[0] if flat else 0
    rows = {key: get_key(flat, key, "the data").reshape(count, -1) for key in keys}
    bad = ~torch.stack([torch.isfinite(v).all(1) for v in rows.values()]).all(0)
    if bool(bad.any()):
        index = torch.arange(count)
        raise ValueError(f"non-finite values in the data: {non_finite_detail(rows, index)}")


def instance_widths(td: Rows, keys: Sequence[NestedKey]) -> dict[NestedKey, int]:
    """The number of values of each key of one instance ``td`` (batch size ``[]`` or ``[1]``,
    or the rows of :func:`query_instance`).

    Examples:
        >>> from tensordict import TensorDict
        >>> instance_widths(TensorDict({"o": torch.ones(1, 2, 3)}, [1]), ["o"])
        {'o': 6}
    """
    return {key: get_key(td, key, "the query instance").reshape(1, -1).shape[1]
            for key in keys}


def query_instance(instance: Any, keys: Sequence[NestedKey]) -> Rows:
    """``instance`` (one item: a TensorDict with any number of leaves, a tensor or a pytree of
    tensors) reduced to ``keys``: a TensorDict of batch size ``[1]``, or ``{key: [1, d]}`` rows;
    a clear error if it is not one item with every key, finite.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"o": torch.ones(3), "extra": torch.zeros(2)}, [])
        >>> query_instance(td, ["o"]).batch_size
        torch.Size([1])
        >>> query_instance(torch.ones(2, 3), [()])[()].shape
        torch.Size([1, 6])
    """
    if is_tensor_collection(instance) and not isinstance(instance, TensorDictBase):
        instance = instance.to_tensordict()  # a tensorclass
    if isinstance(instance, TensorDictBase) and all(map(_is_td_key, keys)):
        if instance.batch_size.numel() != 1:
            raise ValueError(
                f"set_query expects a single instance (batch size [] or [1]), "
                f"got batch size {list(instance.batch_size)}"
            )
        # select first: a life's transition holds some 60 leaves, an instance four
        inst = instance.select(*keys, strict=False).reshape(1)
        rows = {key: get_key(inst, key, "the query instance").reshape(1, -1) for key in keys}
    else:  # a tensor or pytree (or a TensorDict asked for a pytree's integer steps)
        leaves = (dict(instance.items(include_nested=True, leaves_only=True))
                  if isinstance(instance, TensorDictBase) else leaf_map(instance))
        if not leaves:
            raise TypeError(f"set_query expects a TensorDict, a tensor or a pytree of tensors, "
                            f"got {type(instance).__name__}")
        inst = rows = {key: get_key(leaves, key, "the query instance").reshape(1, -1)
                       for key in keys}
    if not all(bool(torch.isfinite(v).all()) for v in rows.values()):
        raise ValueError(
            f"non-finite values in the query instance: "
            f"{non_finite_detail(rows, torch.zeros(1, dtype=torch.long))}"
        )
    return inst


def _is_td_key(key: NestedKey) -> bool:
    return isinstance(key, str) or (isinstance(key, tuple) and bool(key)
                                    and all(isinstance(step, str) for step in key))


def instance_families(
    rows: dict[NestedKey, torch.Tensor],
    instance_keys: Sequence[NestedKey],
    infusion_keys: Sequence[NestedKey] | None,
    num_families: int,
    criterion: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The int32 family id (eq. 8) of the infusion (eq. 7, from the float64 norms) of every row
    of ``rows`` (``[P, d]`` per key), and whether each row is usable: a non-finite value
    anywhere makes the instance's squared norm non-finite, and a finite row whose squared norm
    overflows float32 is refused the same way (its distances would too). ``infusion_keys``
    ``None``: the infusion of the instance's norm, ``(‖I‖ + 0)·e⁰`` (no action, ``r = 0``).

    Examples:
        >>> rows = {"o": torch.tensor([[3.0, 4.0], [0.0, 0.0]]), "a": torch.zeros(2, 1),
        ...         "r": torch.tensor([[0.0], [float("nan")]])}
        >>> fam, ok = instance_families(rows, ["o", "a", "r"], ["o", "a", "r"], 10, 1.0)
        >>> fam[0].item(), ok.tolist()
        (5, [True, False])
        >>> instance_families(rows, ["o", "a", "r"], None, 10, 1.0)[0][0].item()
        5
    """
    o_key, a_key, r_key = infusion_keys or (None, None, None)
    norm_keys = () if infusion_keys is None else (o_key, a_key)
    if rows[instance_keys[0]].shape[0] <= _SMALL_BATCH and len(instance_keys) > 1:
        # few rows (the usual write of one transition): fewer, larger ops
        x = torch.cat([rows[k] for k in instance_keys], 1)
        raw = x.square().sum(1)
        norms = {k: torch.linalg.vector_norm(rows[k], dim=1) for k in norm_keys}
    else:
        norms = {k: torch.linalg.vector_norm(v, dim=1) for k, v in rows.items()}
        raw = torch.stack([norms[k] for k in instance_keys]).square_().sum(0)
    ok = torch.isfinite(raw.to(torch.float32))
    if infusion_keys is None:
        norm = raw.double().sqrt()
        zero = torch.zeros_like(norm)
        inf = infusion_from_norms(norm, zero, zero)
        return family_id(inf, num_families, criterion).to(torch.int32), ok
    o_norm, a_norm = norms[o_key], norms[a_key]
    reward = rows[r_key].reshape(-1)
    if not set(infusion_keys) <= set(instance_keys):
        ok &= torch.isfinite(o_norm + a_norm + reward)
    inf = infusion_from_norms(o_norm.double(), a_norm.double(), reward.double())
    return family_id(inf, num_families, criterion).to(torch.int32), ok


def check_widths(widths: dict[NestedKey, int], stored: dict[NestedKey, int]) -> None:
    """Refuses a query whose instance keys do not have the stored instances' widths.

    Examples:
        >>> check_widths({"o": 3}, {"o": 4})
        Traceback (most recent call last):
        ...
        ValueError: the query instance does not match the stored instances: 'o' has 3 ...
    """
    bad = {key: (w, stored[key]) for key, w in widths.items()
           if key in stored and w != stored[key]}
    if bad:
        detail = ", ".join(f"{key!r} has {w} values, the stored instances {s}"
                           for key, (w, s) in bad.items())
        raise ValueError(f"the query instance does not match the stored instances: {detail}")
