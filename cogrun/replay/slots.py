"""``SlotBook``: the per-slot state :class:`~cogrun.replay.CognitiveSampler` keeps in step with
its storage, and the TorchRL write hooks that keep it current.

Per storage slot, 12 bytes: the write step (int64, the step of the slot's newest write,
counted in writes to the buffer) and the family id (int32, eq. 8, or one of the codes
:data:`~cogrun.replay.sampler_state.PENDING` and
:data:`~cogrun.replay.sampler_state.UNWRITTEN`). Besides them: the number of writes, the slots
queued for featurisation (new items are featurised lazily, at the next draw), the count of
slots excluded for non-finite values, the family activations
(:class:`~cogrun.replay.activation.ActivationTracker`, eq. 10) and the distances of the last
full pass (:class:`~cogrun.replay.anchor.AnchorCache`).

Writes. TorchRL's buffers call :meth:`SlotBook.mark_update` and :meth:`SlotBook.extend` (or
:meth:`SlotBook.add`) with the slots each write filled, ring-buffer overwrite included. A
writer marks an item it did not keep with a negative index (``TensorDictMaxValueWriter``: -1)
or ``None``: those are skipped, so they are neither counted in frequency and recency nor
touch a slot.
"""

from __future__ import annotations

import math

import torch
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.storages import Storage

from cogrun.replay.activation import ActivationTracker
from cogrun.replay.anchor import AnchorCache
from cogrun.replay.instances import contiguous_runs, instance_families, non_finite_detail
from cogrun.replay.layout import InstanceLayout
from cogrun.replay.sampler_state import PENDING, UNWRITTEN

__all__ = ["SlotBook", "written_slots"]

_FEATURE_CHUNK = 1 << 14  # rows per chunk when new items are featurised


def written_slots(index: int | torch.Tensor | None) -> torch.Tensor:
    """The slots a write filled, as a flat int64 tensor, without the ones a writer marks as not
    written (negative indices, ``None``).

    Examples:
        >>> written_slots(torch.tensor([3, -1, 4])).tolist(), written_slots(None).numel()
        ([3, 4], 0)
    """
    if index is None:
        return torch.empty(0, dtype=torch.int64)
    index = torch.as_tensor(index).reshape(-1).to(torch.int64)
    if index.numel() and bool((index < 0).any()):
        index = index[index >= 0]
    return index


class SlotBook:
    """The per-slot state of a sampler, in step with its storage (module docstring); the base
    of :class:`~cogrun.replay.CognitiveSampler`, which reads the stored rows and draws.

    Args:
        num_families: ``F``; family ``F + 1`` marks the slots excluded from sampling.
        family_criterion: ``c``, the width of a family on the infusion axis.
        decay: ``λ``, the memory decay of the activations.

    Examples:
        >>> book = SlotBook(10, 1.0, 0.5)
        >>> book.extend(torch.tensor([0, 1, -1, 2]))  # -1: an item the writer did not keep
        >>> book._count, book._write_step[:3].tolist(), book._last_index
        (3, [0, 1, 2], 2)
    """

    def __init__(self, num_families: int, family_criterion: float, decay: float) -> None:
        self.num_families = num_families
        self.family_criterion = float(family_criterion)
        self.decay = float(decay)
        self._excluded = num_families + 1  # family id of slots kept out of sampling
        self._tracker = ActivationTracker(num_families, self.decay)
        self._empty()

    def _empty(self) -> None:
        self._write_step = torch.empty(0, dtype=torch.int64)
        self._family = torch.empty(0, dtype=torch.int32)
        self._count = 0  # writes so far; the newest write has step count - 1
        self._high = 0  # one past the largest slot ever written
        self._last_index = -1
        self._pending: list[torch.Tensor] = []
        self._pending_count = 0
        self.last_candidates = 0  # instances ranked in float64 in the last draw (diagnostics)
        self.last_pass = ""  # "full": the features were read; "anchored": from the anchor
        self._anchor = AnchorCache()  # a cache of each slot's distance to a recent query
        self.last_slack = 0.0  # 0: the last top-K was certified exact; see CognitiveSampler
        self._n_excluded = 0
        self._table_cache: tuple[tuple[int, int], torch.Tensor] | None = None
        self._tracker.reset()

    def _grow(self, size: int, exact: bool = False) -> None:
        old = self._write_step.numel()
        if size <= old and not exact:
            return
        new = size if exact else max(size, old + old // 2)
        if new == old:
            return
        dev = self._write_step.device

        def resized(t: torch.Tensor, fill: float) -> torch.Tensor:
            out = torch.full((new,), fill, dtype=t.dtype, device=dev)
            keep = min(old, new)
            out[:keep] = t[:keep]
            return out

        self._write_step = resized(self._write_step, -1)
        self._family = resized(self._family, UNWRITTEN)
        self._anchor.drop()

    def _to_device(self, device: torch.device) -> None:
        """Moves the per-slot state to the storage's device (the cached tables are rebuilt)."""
        if self._write_step.device == device:
            return
        self._write_step = self._write_step.to(device)
        self._family = self._family.to(device)
        self._pending = [p.to(device) for p in self._pending]
        self._table_cache = None
        self._anchor.drop()
        self._tracker.reset()

    # ------------------------------------------------------------------ TorchRL's write hooks
    def extend(self, index: torch.Tensor) -> None:
        index = written_slots(index)
        n = index.numel()
        if n == 0:
            return
        index = index.to(self._write_step.device)
        top = int(index.max()) + 1
        self._grow(top)
        if not bool((self._family[index] == PENDING).all()):  # else mark_update queued them
            self._queue(index)
        steps = torch.arange(self._count, self._count + n, device=index.device)
        # "amax" keeps the newest step when one extend wraps around the ring onto a slot twice.
        self._write_step.scatter_reduce_(0, index, steps, reduce="amax", include_self=False)
        self._count += n
        self._high = max(self._high, top)
        self._last_index = int(index[-1])
        self._table_cache = None

    def add(self, index: int | None) -> None:
        if index is not None:
            self.extend(torch.tensor([index]))

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        """Re-featurises slots whose content changed (TorchRL's writers call it on every write)."""
        index = written_slots(index).to(self._family.device)
        if index.numel():
            self._grow(int(index.max()) + 1)
            if not bool((self._family[index] == PENDING).all()):  # else already queued
                self._queue(index)
            self._table_cache = None

    def _queue(self, index: torch.Tensor) -> None:
        """Queues slots for featurisation; tells the activation tracker what they held."""
        family = self._family[index]
        self._tracker.touch(index, self._write_step[index], family)
        if self._n_excluded:
            self._n_excluded -= int((family == self._excluded).sum())
        self._family[index] = PENDING
        self._pending.append(index)
        self._pending_count += index.numel()

    def state_bytes(self) -> int:
        """Bytes of per-slot state this sampler holds (12 per slot)."""
        return sum(t.numel() * t.element_size() for t in (self._write_step, self._family))

    # ------------------------------------------------------------------ featurisation
    def _featurise_pending(
        self, tensors: dict[NestedKey, torch.Tensor], n: int, layout: InstanceLayout
    ) -> None:
        """Computes the family id of every slot written since the last draw."""
        if not self._pending:
            return
        if self._pending_count > n // 8:  # many: one scan beats sorting the queue
            idx = (self._family[:n] == PENDING).nonzero().reshape(-1)
        else:
            idx = torch.cat(self._pending) if len(self._pending) > 1 else self._pending[0]
            if idx.numel() > 1 and not bool((idx[1:] > idx[:-1]).all()):
                idx = idx.unique()  # sorted, without the repeats of a ring that wrapped
            idx = idx[idx < n]
        self._pending, self._pending_count = [], 0
        if idx.numel() == 0:
            return
        base = self._tracker.base_step
        if base is not None and bool((self._write_step[idx] <= base).any()):
            self._tracker.reset()  # content changed without a new write (rb.mark_update)
        bad = torch.cat([self._featurise_rows(rows, sel, layout)
                         for sel, rows in contiguous_runs(tensors, idx)])
        if bad.numel():
            self._family[bad] = self._excluded
            self._n_excluded += bad.numel()
            detail = non_finite_detail({k: t.index_select(0, bad) for k, t in tensors.items()},
                                       bad)
            raise ValueError(
                f"CognitiveSampler: non-finite values in stored instances ({detail}). These "
                f"storage slots are excluded from sampling until overwritten; validate data "
                f"before writing with CognitiveSampler.check_instances()."
            )

    def _featurise_rows(self, rows: dict[NestedKey, torch.Tensor], sel: torch.Tensor,
                        layout: InstanceLayout) -> torch.Tensor:
        """Featurises ``rows`` (``[P, d]`` per key, stored at slots ``sel``); returns the
        slots that hold non-finite values."""
        self._anchor.add_rows([rows[key] for key in layout.keys], sel)
        bad = []
        for start in range(0, sel.numel(), _FEATURE_CHUNK):
            part = {k: v[start:start + _FEATURE_CHUNK] for k, v in rows.items()}
            fam, ok = instance_families(part, layout.keys, layout.infusion, self.num_families,
                                        self.family_criterion)
            chunk = sel[start:start + _FEATURE_CHUNK]
            if bool(ok.all()):
                self._family[chunk] = fam
                bad.append(chunk[:0])
                continue
            good = chunk[ok]
            if good.numel():
                self._family[good] = fam[ok]
            bad.append(chunk[~ok])
        return bad[0] if len(bad) == 1 else torch.cat(bad)

    # ------------------------------------------------------------------ activations
    def _table(self, n: int) -> torch.Tensor:
        """The per-family activation table (float64), with the excluded family's entry at
        ``-inf``; cached until the next write."""
        key = (self._count, n)
        if self._table_cache is not None and self._table_cache[0] == key:
            return self._table_cache[1]
        table = self._tracker.table(self._family[:n], self._write_step[:n], self._count - 1,
                                    all_valid=not self._n_excluded)
        table64 = torch.cat([table, table.new_full((1,), -math.inf)])
        self._table_cache = (key, table64)
        return table64

    def _newest_valid(self, n: int) -> int:
        """The slot of the newest write not excluded from sampling (the default query)."""
        last = self._last_index
        if last < 0 or last >= n or int(self._family[last]) == self._excluded:
            # The newest write is unusable (excluded): fall back on the newest valid instance.
            ws = self._write_step[:n].clone()
            ws[self._family[:n] == self._excluded] = -1
            last = int(ws.argmax())
        return last
