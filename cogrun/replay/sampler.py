"""``CognitiveSampler``: cognition-driven batch sampling (eq. 5, Algorithm 1) for TorchRL."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage, TensorStorage

from cogrun.checks import check_integer
from cogrun.replay.activation import ActivationTracker
from cogrun.replay.anchor import AnchorCache
from cogrun.replay.instances import (
    as_key,
    check_finite,
    check_widths,
    contiguous_runs,
    instance_families,
    instance_widths,
    key_tensors,
    non_finite_detail,
    query_instance,
    storage_device,
)
from cogrun.replay.memory import _check_decay, _check_family_args, instance_features
from cogrun.replay.retrieval import generator_on, pool_topk, softmax_topk
from cogrun.replay.sampler_state import PENDING, UNWRITTEN, SamplerState, load_state, save_state
from cogrun.replay.topk import single_intra_op_thread

__all__ = ["DEFAULT_INFUSION_KEYS", "DEFAULT_INSTANCE_KEYS", "CognitiveSampler"]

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

_FEATURE_CHUNK = 1 << 14  # rows per chunk when new items are featurised


class CognitiveSampler(Sampler):
    """Retrieves the top-K stored instances by ``rank = S + (F + R)`` (eq. 5, Algorithm 1).

    Each stored transition is an experience instance ``I_i = concat(o_i, a_i, o_{i+1}, r_i)``.
    It is ranked against the real-time instance ``I_t`` (by default the newest instance written
    to the buffer; :meth:`set_query` overrides it) by similarity ``S = (1 + ‖I_i − I_t‖)⁻¹`` plus
    the ACT-R-style frequency+recency activation of its family ``log Σ_k Δ_k^(−λ)``
    (:mod:`cogrun.replay.memory`). A batch is the top-``batch_size`` instances, highest rank
    first; ``rank``, ``similarity`` and ``activation`` (F + R) of each come with it.

    Args:
        num_families: ``F ≥ 1``, the number of families (plus the overflow family ``F``).
        family_criterion: ``c > 0``, the width of a family on the infusion axis.
        decay: ``λ > 0``, the memory decay.

    Keyword Args:
        instance_keys: the keys concatenated into an instance, in order. Defaults to
            ``("observation", "action", ("next", "observation"), ("next", "reward"))``.
        infusion_keys: ``(o, a, r)`` keys of the infusion ``(‖o‖ + ‖a‖)·e^r`` (eq. 7).
            Defaults to ``("observation", "action", ("next", "reward"))``.
        temperature: ``None`` (default) for the paper's deterministic top-K; a float ``τ > 0``
            draws ``batch_size`` distinct instances with probability ∝ ``softmax(rank / τ)``
            (Gumbel top-k, using the replay buffer's generator when it has one).
        candidate_pool: ``None`` (default) ranks every stored instance; an integer ``M`` ranks
            only ``M`` uniformly drawn instances (frequency and recency still count the whole
            buffer), for very large buffers. ``benchmarks/bench_sampler.py`` measures both
            options against the exact top-K.
        threads: workers of the read of the stored features; ``None`` (default) follows
            ``torch.get_num_threads()`` at each draw.

    Exactness. A draw reads the stored features once, computing every rank in float32 from the
    direct distance ``Σ (x − q)²``, whose error is relative to the distance itself: at most
    about 4e-6 on a rank (76-float instances, activations below 5), whatever the data's shape
    (:mod:`cogrun.replay.topk`). The leading
    candidates are ranked again in float64 and an error bound certifies that no other instance
    can enter the top-K; the returned indices are then the exact top-K (ties broken
    arbitrarily). Where near-ties make that impossible within ``8·(K + 16)`` candidates
    (duplicates, or more instances than that within 4e-6 of the boundary), the batch is the
    top-K up to ``last_slack``: no instance left out has an exact rank above the K-th returned
    one plus ``last_slack`` (at most twice the rank error, about 9e-6; 0 when certified). So a draw
    costs one read of the features plus a bounded amount, for any data. The family activations
    are kept current by :class:`~cogrun.replay.activation.ActivationTracker` rather than a pass
    per write.

    Threads. The read runs on ``threads`` workers (default: ``torch.get_num_threads()`` at the
    time of the draw) that each take the next chunk of rows when they are free, so a core taken
    by another process slows a draw to the other workers' pace instead of stalling it. The rest
    of a draw runs its torch ops on one intra-op thread (set for the calling thread and
    restored after): OpenMP's statically split loops wait at a barrier for their slowest
    thread, and on a machine shared with a busy process that is one scheduler slice per op.

    Contract with the replay buffer. The sampler keeps 12 bytes of state per slot (write step,
    family id) in step with the storage, ring-buffer overwrite included; new
    items are featurised lazily, at the next :meth:`sample`. Data that TorchRL writes without
    telling the sampler (``storage.set``) needs ``rb.mark_update(index)``. Requests for more
    items than are stored return all of them. Do not use the buffer's ``prefetch``: the batch
    depends on the query at sampling time. Instances with non-finite values are excluded from
    sampling and reported by a ``ValueError`` naming their storage indices; validate before
    writing with :meth:`check_instances` (``DualReplayBuffer`` does).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from cogrun.replay import CognitiveSampler
        >>> _ = torch.manual_seed(0)
        >>> sampler = CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5)
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), sampler=sampler)
        >>> n = 100
        >>> data = TensorDict({
        ...     "observation": torch.randn(n, 4), "action": torch.randn(n, 1),
        ...     "next": {"observation": torch.randn(n, 4), "reward": torch.randn(n, 1)},
        ... }, [n])
        >>> _ = rb.extend(data)
        >>> batch = rb.sample(8)
        >>> batch["rank"].shape, bool((batch["rank"].diff() <= 0).all())
        (torch.Size([8]), True)
        >>> bool(torch.allclose(batch["rank"], batch["similarity"] + batch["activation"]))
        True
    """

    def __init__(
        self,
        num_families: int = 10,
        family_criterion: float = 1.0,
        decay: float = 0.5,
        *,
        instance_keys: Sequence[NestedKey] = DEFAULT_INSTANCE_KEYS,
        infusion_keys: Sequence[NestedKey] = DEFAULT_INFUSION_KEYS,
        temperature: float | None = None,
        candidate_pool: int | None = None,
        threads: int | None = None,
    ) -> None:
        _check_family_args(num_families, family_criterion)
        _check_decay(decay)
        if temperature is not None and not (0 < temperature < math.inf):
            raise ValueError(f"temperature (τ) must be a finite number > 0, got {temperature!r}")
        check_integer(candidate_pool, "candidate_pool", 1, optional=True)
        check_integer(threads, "threads", 1, optional=True)
        self.instance_keys = tuple(as_key(k) for k in instance_keys)
        if not self.instance_keys:
            raise ValueError("instance_keys must name at least one key")
        self.infusion_keys = tuple(as_key(k) for k in infusion_keys)
        if len(self.infusion_keys) != 3:
            raise ValueError(
                f"infusion_keys must be (observation, action, reward), got {infusion_keys!r}"
            )
        self.num_families = num_families
        self.family_criterion = float(family_criterion)
        self.decay = float(decay)
        self.temperature = temperature
        self.candidate_pool = candidate_pool
        self.threads = threads
        self._excluded = num_families + 1  # family id of slots kept out of sampling
        self._keys = tuple(dict.fromkeys(self.instance_keys + self.infusion_keys))
        self._tracker = ActivationTracker(num_families, self.decay)
        self._query: TensorDictBase | None = None
        self._empty()

    # ------------------------------------------------------------------ bookkeeping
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
        self.last_slack = 0.0  # 0: the last top-K was certified exact; see the class docstring
        self._n_excluded = 0
        self._table_cache: tuple[tuple[int, int], torch.Tensor] | None = None
        self._widths: dict[NestedKey, int] | None = None  # per instance key, seen at a draw
        self._query_checked = False  # the query's widths against self._widths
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

    def extend(self, index: torch.Tensor) -> None:
        index = torch.as_tensor(index).reshape(-1).to(torch.int64)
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

    def add(self, index: int) -> None:
        self.extend(torch.tensor([index]))

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        """Re-featurises slots whose content changed (TorchRL's writers call it on every write)."""
        index = torch.as_tensor(index).reshape(-1).to(torch.int64).to(self._family.device)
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

    # ------------------------------------------------------------------ public helpers
    def set_query(self, instance: TensorDictBase | None) -> None:
        """Ranks against ``instance`` (a single transition) instead of the newest one written.

        The query stays until replaced; ``set_query(None)`` goes back to the newest instance.
        ``instance`` needs every instance key, with batch size ``[]`` or ``[1]``.
        """
        if instance is None:
            self._query = None
            return
        inst = query_instance(instance, self.instance_keys)
        if self._widths is not None:
            check_widths(instance_widths(inst, self.instance_keys), self._widths)
        self._query, self._query_checked = inst.clone(), self._widths is not None

    def check_instances(self, data: TensorDictBase) -> None:
        """Raises ``KeyError``/``ValueError`` naming what is wrong with ``data`` before writing it.

        Checks that every instance and infusion key is present and every value finite, and
        names the batch indices (and key) of non-finite values.
        """
        check_finite(data, self._keys)

    def _sampleable_count(self, storage: Storage, batch_size: int) -> int:
        """What a draw can return: the stored instances not excluded for non-finite values
        (TorchRL's ``can_sample`` reads it). Items written since the last draw count; their
        values are checked at the next one."""
        return max(0, len(storage) - self._n_excluded)

    def state_bytes(self) -> int:
        """Bytes of per-slot state this sampler holds (12 per slot)."""
        return sum(t.numel() * t.element_size() for t in (self._write_step, self._family))

    # ------------------------------------------------------------------ sampling
    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        workers = torch.get_num_threads() if self.threads is None else self.threads
        with single_intra_op_thread():
            return self._sample(storage, batch_size, workers)

    def _sample(self, storage: Storage, batch_size: int, threads: int):
        n, tensors = self._prepare(storage)
        n_valid = n - self._n_excluded
        if n_valid <= 0:
            raise RuntimeError(
                "CognitiveSampler: every stored instance is excluded (non-finite values); "
                "overwrite them with valid data"
            )
        k = min(int(batch_size), n_valid)
        if k <= 0:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        parts = [tensors[key] for key in self.instance_keys]
        if self._widths is None:
            self._widths = {key: part.shape[1] for key, part in zip(self.instance_keys, parts,
                                                                     strict=True)}
        if self._query is not None and not self._query_checked:  # set before a first draw
            check_widths(instance_widths(self._query, self.instance_keys), self._widths)
            self._query_checked = True
        q = self._query_features(parts, n)
        fam = self._family[:n]
        table64 = self._table(n)
        if self.candidate_pool is not None and self.candidate_pool < n_valid:
            idx, rank, sim = pool_topk(parts, q, fam, table64, k, self.candidate_pool,
                                       excluded=self._excluded, temperature=self.temperature,
                                       generator=generator_on(self._rng, fam.device))
        elif self.temperature is not None:
            idx, rank, sim = softmax_topk(parts, q, fam, table64, k, self.temperature,
                                          excluded=self._excluded, threads=threads,
                                          generator=generator_on(self._rng, fam.device))
        else:
            found = self._anchor.topk(parts, q, fam, table64, k, n_valid=n_valid,
                                      excluded=self._excluded)
            if found is not None:
                self.last_pass = "anchored"
            else:
                found = self._anchor.full_topk(parts, q, fam, table64, k,
                                               slots=self._family.numel(), n_valid=n_valid,
                                               excluded=self._excluded, threads=threads)
                self.last_pass = "full"
            idx, rank, sim = found.index, found.rank, found.similarity
            self.last_candidates, self.last_slack = found.candidates, found.slack
        activation = table64[fam[idx].long()]
        info = {
            "rank": rank.to(torch.float32),
            "similarity": sim.to(torch.float32),
            "activation": activation.to(torch.float32),
        }
        return idx, info

    def _prepare(self, storage: Storage) -> tuple[int, dict[NestedKey, torch.Tensor]]:
        if not isinstance(storage, TensorStorage):
            raise TypeError(
                f"CognitiveSampler needs a TensorStorage (LazyTensorStorage, LazyMemmapStorage), "
                f"got {type(storage).__name__}"
            )
        n = len(storage)
        if n == 0:
            raise RuntimeError("CognitiveSampler: cannot sample from an empty replay buffer")
        if storage.ndim != 1:
            raise ValueError(f"CognitiveSampler needs a 1-d storage, got ndim={storage.ndim}")
        if n > self._high:
            raise RuntimeError(
                f"CognitiveSampler is out of step with its storage: the storage holds {n} items "
                f"but the sampler saw writes to {self._high} slots. Attach the sampler before "
                f"writing, or load its state together with the storage (rb.loads)."
            )
        device = storage_device(storage)
        if self._write_step.device != device:
            self._write_step = self._write_step.to(device)
            self._family = self._family.to(device)
            self._pending = [p.to(device) for p in self._pending]
            self._table_cache = None
            self._anchor.drop()
            self._tracker.reset()
        if self._write_step.numel() != storage.max_size:
            self._grow(storage.max_size, exact=True)
        tensors = key_tensors(storage, self._keys, n, self.infusion_keys[2])
        self._featurise_pending(tensors, n)
        return n, tensors

    def _featurise_pending(self, tensors: dict[NestedKey, torch.Tensor], n: int) -> None:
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
        bad = torch.cat([self._featurise_rows(rows, sel)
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

    def _featurise_rows(self, rows: dict[NestedKey, torch.Tensor], sel: torch.Tensor):
        """Featurises ``rows`` (``[P, d]`` per key, stored at slots ``sel``); returns the
        slots that hold non-finite values."""
        self._anchor.add_rows([rows[key] for key in self.instance_keys], sel)
        bad = []
        for start in range(0, sel.numel(), _FEATURE_CHUNK):
            part = {k: v[start:start + _FEATURE_CHUNK] for k, v in rows.items()}
            bad.append(self._featurise_chunk(part, sel[start:start + _FEATURE_CHUNK]))
        return bad[0] if len(bad) == 1 else torch.cat(bad)

    def _featurise_chunk(self, rows: dict[NestedKey, torch.Tensor], sel: torch.Tensor):
        fam, ok = instance_families(rows, self.instance_keys, self.infusion_keys,
                                    self.num_families, self.family_criterion)
        if bool(ok.all()):
            self._family[sel] = fam
            return sel[:0]
        good = sel[ok]
        if good.numel():
            self._family[good] = fam[ok]
        return sel[~ok]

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

    def _query_features(self, parts: list[torch.Tensor], n: int) -> torch.Tensor:
        if self._query is not None:
            query = self._query.to(parts[0].device)
            return instance_features(query, self.instance_keys).reshape(-1).double()
        last = self._last_index
        if last < 0 or last >= n or int(self._family[last]) == self._excluded:
            # The newest write is unusable (excluded): fall back on the newest valid instance.
            ws = self._write_step[:n].clone()
            ws[self._family[:n] == self._excluded] = -1
            last = int(ws.argmax())
        return torch.cat([p[last] for p in parts]).double()

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """The sampler's state (:class:`~cogrun.replay.sampler_state.SamplerState`): the
        per-slot arrays up to the last slot ever touched, with ``size`` their length, and
        ``version``, the layout's schema version (:meth:`load_state_dict` reads this one and
        the unversioned first one)."""
        pending = torch.cat(self._pending) if self._pending else torch.empty(0, dtype=torch.int64)
        return SamplerState(
            self._config(), self._write_step, self._family, pending, self._count, self._high,
            self._last_index, self._n_excluded, self._query, self._tracker.state_dict(),
        ).to_dict()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        device = self._write_step.device
        state = SamplerState.from_dict(state_dict, self._config(), device)
        self._write_step, self._family = state.write_step, state.family
        self._pending = [state.pending] if state.pending.numel() else []
        self._pending_count = state.pending.numel()
        self._count, self._high = state.count, state.high
        self._last_index, self._n_excluded = state.last_index, state.n_excluded
        self._query, self._query_checked = state.query, False
        self._table_cache = None
        self._anchor.drop()
        self._tracker.load_state_dict(state.tracker, device)

    def dumps(self, path: str | Path) -> None:
        save_state(self.state_dict(), path)

    def loads(self, path: str | Path) -> None:
        self.load_state_dict(load_state(path))

    def _config(self) -> dict[str, Any]:
        return {
            "num_families": self.num_families,
            "family_criterion": self.family_criterion,
            "decay": self.decay,
            "instance_keys": [list(k) if isinstance(k, tuple) else k for k in self.instance_keys],
            "infusion_keys": [list(k) if isinstance(k, tuple) else k for k in self.infusion_keys],
        }

    def __repr__(self) -> str:
        extra = ""
        if self.temperature is not None:
            extra += f", temperature={self.temperature}"
        if self.candidate_pool is not None:
            extra += f", candidate_pool={self.candidate_pool}"
        return (
            f"{type(self).__name__}(num_families={self.num_families}, "
            f"family_criterion={self.family_criterion}, decay={self.decay}{extra})"
        )
