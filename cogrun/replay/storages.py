"""The storages :class:`~cogrun.replay.DualReplayBuffer` builds for B_L and B_R."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
from torchrl.data import LazyMemmapStorage, LazyTensorStorage
from torchrl.data.replay_buffers.storages import Storage

__all__ = ["storage_factory"]


def storage_factory(
    storage: str | Callable[[int], Storage],
    scratch_dir: str | Path | None,
    device: torch.device | str | None,
) -> Callable[[str, int], Storage]:
    """A factory ``(name, capacity) -> Storage`` for ``storage``: ``"memory"``
    (``LazyTensorStorage`` on ``device``), ``"memmap"`` (``LazyMemmapStorage`` under
    ``scratch_dir/name``) or a factory ``capacity -> Storage`` of the caller's.

    Examples:
        >>> make = storage_factory("memory", None, None)
        >>> type(make("learning", 10)).__name__
        'LazyTensorStorage'
    """
    if callable(storage):
        return lambda name, cap: storage(cap)
    if storage == "memory":
        return lambda name, cap: LazyTensorStorage(cap, device=device or "cpu")
    if storage == "memmap":
        def make(name: str, cap: int) -> Storage:
            folder = None if scratch_dir is None else str(Path(scratch_dir) / name)
            return LazyMemmapStorage(cap, scratch_dir=folder)
        return make
    raise ValueError(f"storage must be 'memory', 'memmap' or a factory, got {storage!r}")
