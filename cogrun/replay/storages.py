"""The storages :class:`~cogrun.replay.DualReplayBuffer` builds for B_L and B_R, and where they
are kept (:class:`BufferStorage`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torchrl.data import LazyMemmapStorage, LazyTensorStorage
from torchrl.data.replay_buffers.storages import Storage

__all__ = ["BufferStorage", "storage_factory"]


@dataclass(frozen=True)
class BufferStorage:
    """Where a :class:`~cogrun.replay.DualReplayBuffer` keeps B_L and B_R: ``kind``
    ``"memory"`` (``LazyTensorStorage`` on ``device``), ``"memmap"`` (``LazyMemmapStorage``
    under ``scratch_dir/learning`` and ``scratch_dir/rational``) or a factory ``capacity ->
    Storage`` of the caller's; ``rational_capacity``: B_R's capacity, if it differs from
    B_L's.

    Examples:
        >>> BufferStorage("disk")
        Traceback (most recent call last):
        ...
        ValueError: storage must be 'memory', 'memmap' or a factory, got 'disk'
    """

    kind: str | Callable[[int], Storage] = "memory"
    scratch_dir: str | Path | None = None
    rational_capacity: int | None = None
    device: torch.device | str | None = None

    def __post_init__(self) -> None:
        if not callable(self.kind) and self.kind not in ("memory", "memmap"):
            raise ValueError(f"storage must be 'memory', 'memmap' or a factory, got "
                             f"{self.kind!r}")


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
