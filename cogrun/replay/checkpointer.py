"""``CompactStorageCheckpointer``: a storage's checkpoint holds its filled rows only.

TorchRL's ``TensorStorageCheckpointer`` saves the whole preallocated storage. A life of the
paper's experiments keeps ``capacity = 10⁶`` per buffer and fills 2–5% of it, so each
checkpoint wrote 0.9 GB of zeros per buffer, hashed it and fsynced it, after every trip. This
checkpointer writes rows ``[0, len)`` while the storage is not full (the whole storage once it
is), in TorchRL's own format (``storage_metadata.json`` and a memory-mapped TensorDict), and
loads both its own checkpoints and TorchRL's full-size ones.

It assumes what TorchRL's round-robin writer (every ``ReplayBuffer``'s default) does: until the
storage is full, the items written are rows ``0 … len − 1``. A one-dimensional tensordict
storage only; anything else is saved by TorchRL's checkpointer unchanged.

Storage access: the rows are read with ``storage.get(slice(0, len))`` (views, no copy) and
written with ``storage.set(slice(0, rows), saved, set_cursor=False)``. Only the length has no
public setter in TorchRL 0.15: loading sets the private ``storage._len`` (as TorchRL's own
``TensorStorageCheckpointer`` does) and then checks ``len(storage)``, so a TorchRL that renames
it gets a clear error instead of a storage of the wrong length.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tensordict import TensorDict, is_tensor_collection
from torchrl.data.replay_buffers.checkpointers import TensorStorageCheckpointer

__all__ = ["CompactStorageCheckpointer"]

_METADATA = "storage_metadata.json"


class CompactStorageCheckpointer(TensorStorageCheckpointer):
    """Saves a ``TensorStorage``'s filled rows; loads them back into a storage of the same
    capacity (lazy or not), leaving the rest of it as TorchRL leaves unwritten rows.

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> def buffer():
        ...     return TensorDictReplayBuffer(storage=LazyTensorStorage(1000),
        ...                                   checkpointer=CompactStorageCheckpointer())
        >>> rb = buffer()
        >>> _ = rb.extend(TensorDict({"x": torch.arange(3.0)}, [3]))
        >>> path = tempfile.mkdtemp()
        >>> rb.dumps(path)
        >>> TensorDict.load_memmap(f"{path}/storage").shape  # 3 rows on disk, not 1000
        torch.Size([3])
        >>> fresh = buffer()
        >>> fresh.loads(path)
        >>> len(fresh), fresh.storage.max_size, fresh[:]["x"].tolist()
        (3, 1000, [0.0, 1.0, 2.0])
    """

    def dumps(self, storage: Any, path: str | Path) -> None:
        if not self._applies(storage) or not storage.initialized or \
                len(storage) >= storage.max_size:
            return super().dumps(storage, path)
        path = Path(path)
        path.mkdir(exist_ok=True)
        rows = len(storage)
        if rows == 0:
            self._write_metadata(path, {}, is_pytree=False, length=0)
            return
        storage.get(slice(0, rows)).memmap(path, copy_existing=True)
        self._write_metadata(path, {}, is_pytree=False, length=rows)

    def loads(self, storage: Any, path: str | Path) -> None:
        path = Path(path)
        metadata = json.loads((path / _METADATA).read_text())
        if metadata["is_pytree"] or not self._applies(storage) or not metadata["len"]:
            return super().loads(storage, path)
        saved = TensorDict.load_memmap(path, allow_pickle=True)
        rows, length = saved.shape[0], int(metadata["len"])
        if saved.ndim != 1 or rows > storage.max_size or length > rows:
            raise ValueError(
                f"the storage saved at {path} has shape {list(saved.shape)} and length "
                f"{length}; it does not fit a storage of capacity {storage.max_size}"
            )
        storage.set(slice(0, rows), saved, set_cursor=False)  # initialises a lazy storage
        storage._len = length  # no public setter (module docstring)
        if len(storage) != length:
            raise RuntimeError(
                f"{type(storage).__name__} did not take the loaded length {length} (it reports "
                f"{len(storage)}): this TorchRL no longer keeps a storage's length in `_len`; "
                f"CompactStorageCheckpointer.loads needs updating"
            )

    @staticmethod
    def _applies(storage: Any) -> bool:
        """A one-dimensional storage of tensordicts (not a pytree, not multi-dimensional)."""
        if getattr(storage, "ndim", 1) != 1:
            return False
        return not storage.initialized or is_tensor_collection(storage.get(slice(0, 0)))
