"""``CognitiveSampler``: cognition-driven batch sampling (eq. rank, Algorithm 1) for TorchRL."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage, TensorStorage

from cogrun.replay.activation import ActivationTracker
from cogrun.replay.memory import (
    _check_decay,
    _check_family_args,
    family_id,
    infusion_from_norms,
    instance_features,
)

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

_PENDING = -1  # family id of a slot written but not yet featurised (queued in _pending)
_UNWRITTEN = -2  # family id of a slot never written
_STATE_FILE = "cognitive_sampler.pt"
_EXACT_CHUNK = 1 << 16  # rows per chunk when ranks are computed exactly on many rows
_FEATURE_CHUNK = 1 << 14  # rows per chunk when new items are featurised
_SMALL_BATCH = 64  # up to this many new rows, featurise them concatenated
_DIRECT_DRAWS = 256  # after the centred pass could not certify: direct passes before retrying
_DIRECT_CHUNK = 1 << 12  # rows per chunk of the direct pass (its temporaries stay in cache)


class CognitiveSampler(Sampler):
    """Retrieves the top-K stored instances by ``rank = S + (F + R)`` (eq. rank, Algorithm 1).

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
        infusion_keys: ``(o, a, r)`` keys of the infusion ``(‖o‖ + ‖a‖)·e^r`` (eq. exinfuse).
            Defaults to ``("observation", "action", ("next", "reward"))``.
        temperature: ``None`` (default) for the paper's deterministic top-K; a float ``τ > 0``
            draws ``batch_size`` distinct instances with probability ∝ ``softmax(rank / τ)``
            (Gumbel top-k, using the replay buffer's generator when it has one).
        candidate_pool: ``None`` (default) ranks every stored instance; an integer ``M`` ranks
            only ``M`` uniformly drawn instances (frequency and recency still count the whole
            buffer), for very large buffers. ``benchmarks/bench_sampler.py`` measures both
            options against the exact top-K.

    Exactness. The full pass evaluates ``‖I_i − I_t‖²`` from the stored centred norms
    ``‖I_i − μ‖²`` and one matrix-vector product per key (one read of the stored features),
    then recomputes the distances of the leading candidates directly in float64 and widens the
    candidate set until a floating-point error bound certifies that no other instance can enter
    the top-K. The returned indices are the exact top-K; ties are broken arbitrarily. The
    centre ``μ`` (the mean of the first instances, moved to the query when queries drift far
    from it) keeps the bound tight for data far from the origin. That bound grows with the
    features' spread, so where the nearest neighbours are far closer than the spread (a robot's
    recent experience in a buffer of everything it has seen: spread ~50, neighbours ~0.3 in the
    comparison's buffers) it cannot certify a top-K without ranking much of the buffer exactly.
    The sampler then switches to a direct pass, float32 ``Σ (x − q)²`` in chunks, whose error is
    relative to each distance, for that draw and the next 256 (then it tries the centred pass
    again): on the comparison's 23,659-item learning buffer a 192-item draw takes 2.7 ms
    instead of 7.1 ms (ranking 216 instances exactly instead of 13,824), with the same top-K.
    The family activations are kept current by
    :class:`~cogrun.replay.activation.ActivationTracker` rather than a pass per write.

    Contract with the replay buffer. The sampler keeps 16 bytes of state per slot (write step,
    family id, centred squared norm) in step with the storage, ring-buffer overwrite included; new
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

    _direct_fallback = True  # False: the centred pass alone (benchmarks/bench_sampler.py)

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
    ) -> None:
        _check_family_args(num_families, family_criterion)
        _check_decay(decay)
        if temperature is not None and not (0 < temperature < math.inf):
            raise ValueError(f"temperature (τ) must be a finite number > 0, got {temperature!r}")
        if candidate_pool is not None and (
            isinstance(candidate_pool, bool) or not isinstance(candidate_pool, int)
            or candidate_pool < 1
        ):
            raise ValueError(f"candidate_pool must be an integer >= 1, got {candidate_pool!r}")
        self.instance_keys = tuple(_as_key(k) for k in instance_keys)
        if not self.instance_keys:
            raise ValueError("instance_keys must name at least one key")
        self.infusion_keys = tuple(_as_key(k) for k in infusion_keys)
        if len(self.infusion_keys) != 3:
            raise ValueError(
                f"infusion_keys must be (observation, action, reward), got {infusion_keys!r}"
            )
        self.num_families = num_families
        self.family_criterion = float(family_criterion)
        self.decay = float(decay)
        self.temperature = temperature
        self.candidate_pool = candidate_pool
        self._excluded = num_families + 1  # family id of slots kept out of sampling
        self._keys = tuple(dict.fromkeys(self.instance_keys + self.infusion_keys))
        self._tracker = ActivationTracker(num_families, self.decay)
        self._query: TensorDictBase | None = None
        self._empty()

    # ------------------------------------------------------------------ bookkeeping
    def _empty(self) -> None:
        self._write_step = torch.empty(0, dtype=torch.int64)
        self._family = torch.empty(0, dtype=torch.int32)
        self._sqnorm = torch.empty(0, dtype=torch.float32)
        self._count = 0  # writes so far; the newest write has step count - 1
        self._high = 0  # one past the largest slot ever written
        self._last_index = -1
        self._pending: list[torch.Tensor] = []
        self._pending_count = 0
        self._sqnorm_max = 0.0  # max over slots of ‖I_i − μ‖² (the stored centred norms)
        self._norm_max = 0.0  # max over slots of ‖I_i‖
        self._center: torch.Tensor | None = None  # μ, float32 [D]: distances are centred on it
        self._wide = False  # the last certificate needed many candidates
        self._direct_left = 0  # draws left that go straight to the direct pass
        self.last_pass = ""  # "centred" or "direct": the approximate pass of the last draw
        self._centered_at = 0  # write count when μ was set
        self._n_excluded = 0
        self._table_cache: tuple[tuple[int, int], torch.Tensor, torch.Tensor] | None = None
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
        self._family = resized(self._family, _UNWRITTEN)
        self._sqnorm = resized(self._sqnorm, 0.0)

    def extend(self, index: torch.Tensor) -> None:
        index = torch.as_tensor(index).reshape(-1).to(torch.int64)
        n = index.numel()
        if n == 0:
            return
        index = index.to(self._write_step.device)
        top = int(index.max()) + 1
        self._grow(top)
        if not bool((self._family[index] == _PENDING).all()):  # else mark_update queued them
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
            if not bool((self._family[index] == _PENDING).all()):  # else already queued
                self._queue(index)
            self._table_cache = None

    def _queue(self, index: torch.Tensor) -> None:
        """Queues slots for featurisation; tells the activation tracker what they held."""
        family = self._family[index]
        self._tracker.touch(index, self._write_step[index], family)
        if self._n_excluded:
            self._n_excluded -= int((family == self._excluded).sum())
        self._family[index] = _PENDING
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
        if not isinstance(instance, TensorDictBase):
            raise TypeError(f"set_query expects a TensorDict, got {type(instance).__name__}")
        if instance.batch_size.numel() != 1:
            raise ValueError(
                f"set_query expects a single instance (batch size [] or [1]), "
                f"got batch size {list(instance.batch_size)}"
            )
        inst = instance.reshape(1).select(*self.instance_keys, strict=False)
        rows = {key: _get_key(inst, key).reshape(1, -1) for key in self.instance_keys}
        if not all(bool(torch.isfinite(v).all()) for v in rows.values()):
            raise ValueError(
                f"non-finite values in the query instance: "
                f"{_non_finite_detail(rows, torch.zeros(1, dtype=torch.long))}"
            )
        self._query = inst.clone()

    def check_instances(self, data: TensorDictBase) -> None:
        """Raises ``KeyError``/``ValueError`` naming what is wrong with ``data`` before writing it.

        Checks that every instance and infusion key is present and every value finite, and
        names the batch indices (and key) of non-finite values.
        """
        flat = data.reshape(-1)
        rows = {key: _get_key(flat, key).reshape(flat.shape[0], -1) for key in self._keys}
        bad = ~torch.stack([torch.isfinite(v).all(1) for v in rows.values()]).all(0)
        if bool(bad.any()):
            index = torch.arange(flat.shape[0])
            raise ValueError(f"non-finite values in the data: {_non_finite_detail(rows, index)}")

    def state_bytes(self) -> int:
        """Bytes of per-slot state this sampler holds (16 per slot)."""
        return sum(t.numel() * t.element_size() for t in
                   (self._write_step, self._family, self._sqnorm))

    # ------------------------------------------------------------------ sampling
    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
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
        q = self._query_features(parts, n)
        fam = self._family[:n]
        table64, table32 = self._tables(n)
        if self.candidate_pool is not None and self.candidate_pool < n_valid:
            idx, rank, sim = self._sample_pool(parts, n, k, q, table64)
        else:
            approx = None if self._direct_left > 0 and self.temperature is None else \
                self._approx_rank(parts, n, q, table32)
            if self.temperature is not None:
                keys = approx / self.temperature + self._gumbel(n, approx.device)
                idx = keys.topk(k).indices
                rank, sim = self._exact_rank(parts, idx, q, table64)
                order = rank.argsort(descending=True)
                idx, rank, sim = idx[order], rank[order], sim[order]
            else:
                idx, rank, sim = self._certified(parts, n, n_valid, k, q, approx, table64,
                                                 table32)
                self._maybe_recentre(tensors, n, q)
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
        device = _storage_device(storage)
        if self._write_step.device != device:
            self._write_step = self._write_step.to(device)
            self._family = self._family.to(device)
            self._sqnorm = self._sqnorm.to(device)
            if self._center is not None:
                self._center = self._center.to(device)
            self._pending = [p.to(device) for p in self._pending]
            self._table_cache = None
            self._tracker.reset()
        if self._write_step.numel() != storage.max_size:
            self._grow(storage.max_size, exact=True)
        tensors = self._key_tensors(storage, n)
        self._featurise_pending(tensors, n)
        return n, tensors

    def _featurise_pending(self, tensors: dict[NestedKey, torch.Tensor], n: int) -> None:
        """Computes family id and squared norm of every slot written since the last draw."""
        if not self._pending:
            return
        if self._pending_count > n // 8:  # many: one scan beats sorting the queue
            idx = (self._family[:n] == _PENDING).nonzero().reshape(-1)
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
        bad = torch.cat([self._featurise_rows(rows, sel) for sel, rows in _runs(tensors, idx)])
        if bad.numel():
            self._family[bad] = self._excluded
            self._n_excluded += bad.numel()
            detail = _non_finite_detail({k: t.index_select(0, bad) for k, t in tensors.items()},
                                        bad)
            raise ValueError(
                f"CognitiveSampler: non-finite values in stored instances ({detail}). These "
                f"storage slots are excluded from sampling until overwritten; validate data "
                f"before writing with CognitiveSampler.check_instances()."
            )

    def _featurise_rows(self, rows: dict[NestedKey, torch.Tensor], sel: torch.Tensor):
        """Featurises ``rows`` (``[P, d]`` per key, stored at slots ``sel``); returns the
        slots that hold non-finite values."""
        bad = []
        for start in range(0, sel.numel(), _FEATURE_CHUNK):
            part = {k: v[start:start + _FEATURE_CHUNK] for k, v in rows.items()}
            bad.append(self._featurise_chunk(part, sel[start:start + _FEATURE_CHUNK]))
        return bad[0] if len(bad) == 1 else torch.cat(bad)

    def _featurise_chunk(self, rows: dict[NestedKey, torch.Tensor], sel: torch.Tensor):
        o_key, a_key, r_key = self.infusion_keys
        if sel.numel() <= _SMALL_BATCH and len(self.instance_keys) > 1:
            # few rows (the usual write of one transition): fewer, larger ops
            x = torch.cat([rows[k] for k in self.instance_keys], 1)
            raw = x.square().sum(1)
            norms = {k: torch.linalg.vector_norm(rows[k], dim=1) for k in (o_key, a_key)}
        else:
            x = None
            norms = {k: torch.linalg.vector_norm(v, dim=1) for k, v in rows.items()}
            raw = torch.stack([norms[k] for k in self.instance_keys]).square_().sum(0)
        if self._center is None:  # the first (finite) instances written fix the centre μ
            finite = torch.isfinite(raw)
            if not bool(finite.any()):
                return sel
            self._center = torch.cat(
                [rows[k][finite].double().mean(0) for k in self.instance_keys]
            ).to(torch.float32)
            self._centered_at = self._count
        if x is not None:
            sq = (x - self._center.to(x.dtype)).square_().sum(1).to(torch.float32)
        else:
            sq = self._centred_sqnorm(rows)
        o_norm, a_norm = norms[o_key], norms[a_key]
        reward = rows[r_key].reshape(-1)
        # A non-finite value anywhere makes the norm non-finite (a finite row whose norm
        # overflows float32 is refused the same way: its distances could not be computed).
        ok = torch.isfinite(sq) & torch.isfinite(raw)
        if not set(self.infusion_keys) <= set(self.instance_keys):
            ok &= torch.isfinite(o_norm + a_norm + reward)
        inf = infusion_from_norms(o_norm.double(), a_norm.double(), reward.double())
        fam = family_id(inf, self.num_families, self.family_criterion).to(torch.int32)
        if bool(ok.all()):
            self._family[sel] = fam
            self._sqnorm[sel] = sq
            self._note_norms(sq, raw)
            return sel[:0]
        good = sel[ok]
        if good.numel():
            self._family[good] = fam[ok]
            self._sqnorm[good] = sq[ok]
            self._note_norms(sq[ok], raw[ok])
        return sel[~ok]

    def _centred_sqnorm(self, rows: dict[NestedKey, torch.Tensor]) -> torch.Tensor:
        """``‖I_i − μ‖²`` per row: the stored norm of the centred distance formula."""
        sq, start = None, 0
        for key in self.instance_keys:
            v = rows[key]
            mu = self._center[start:start + v.shape[1]].to(v.dtype)
            start += v.shape[1]
            term = torch.linalg.vector_norm(v - mu, dim=1).square_().to(torch.float32)
            sq = term if sq is None else sq.add_(term)
        return sq

    def _note_norms(self, sq: torch.Tensor, raw: torch.Tensor) -> None:
        if sq.numel():
            self._sqnorm_max = max(self._sqnorm_max, float(sq.max()))
            self._norm_max = max(self._norm_max, math.sqrt(float(raw.max())))

    def _maybe_recentre(self, tensors: dict[NestedKey, torch.Tensor], n: int, q: torch.Tensor):
        """When the certificate needed many candidates (the round-off grows with ‖q − μ‖, so
        queries that moved away from μ widen it), centres on the query: one pass over the stored
        features, at most once every n/16 writes."""
        if self._wide and self._count - self._centered_at >= max(1, n // 16):
            self._recentre(tensors, n, q)

    def _recentre(self, tensors: dict[NestedKey, torch.Tensor], n: int, center: torch.Tensor):
        """Moves μ to ``center`` and recomputes every stored centred norm (one pass)."""
        self._center = center.to(torch.float32)
        self._centered_at = self._count
        self._sqnorm_max = 0.0
        for start in range(0, n, _FEATURE_CHUNK):
            stop = min(n, start + _FEATURE_CHUNK)
            sq = self._centred_sqnorm({k: t[start:stop] for k, t in tensors.items()})
            self._sqnorm[start:stop] = sq
            valid = self._family[start:stop] >= 0
            if bool(valid.any()):
                self._sqnorm_max = max(self._sqnorm_max, float(sq[valid].max()))

    def _tables(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The per-family activation table (float64) and its float32 copy with the
        excluded-family slot at ``-inf``; cached until the next write."""
        key = (self._count, n)
        if self._table_cache is not None and self._table_cache[0] == key:
            return self._table_cache[1], self._table_cache[2]
        table = self._tracker.table(self._family[:n], self._write_step[:n], self._count - 1,
                                    all_valid=not self._n_excluded)
        table64 = torch.cat([table, table.new_full((1,), -math.inf)])
        table32 = table64.to(torch.float32)
        self._table_cache = (key, table64, table32)
        self._table_values = table32[: self.num_families + 1].tolist()  # for the bound
        return table64, table32

    def _key_tensors(self, storage: Storage, n: int) -> dict[NestedKey, torch.Tensor]:
        """``[n, d]`` views of the stored tensors of every instance and infusion key."""
        td = getattr(storage, "_storage", None)  # TensorStorage's TensorDict of all slots
        if not isinstance(td, TensorDictBase):
            td = storage.get(slice(0, n))
        out = {}
        for key in self._keys:
            value = _get_key(td, key)[:n].reshape(n, -1)  # memmap -> plain tensor view
            if not value.is_floating_point():
                value = value.to(torch.get_default_dtype())
            out[key] = value
        r_key = self.infusion_keys[2]
        if out[r_key].shape[1] != 1:
            raise ValueError(
                f"the reward {r_key!r} must hold one value per transition, got "
                f"{out[r_key].shape[1]} per transition"
            )
        return out

    def _features(self, td: TensorDictBase, keys: Sequence[NestedKey] | None = None):
        return instance_features(td, self.instance_keys if keys is None else keys)

    def _query_features(self, parts: list[torch.Tensor], n: int) -> torch.Tensor:
        if self._query is not None:
            return self._features(self._query.to(parts[0].device)).reshape(-1).double()
        last = self._last_index
        if last < 0 or last >= n or int(self._family[last]) == self._excluded:
            # The newest write is unusable (excluded): fall back on the newest valid instance.
            ws = self._write_step[:n].clone()
            ws[self._family[:n] == self._excluded] = -1
            last = int(ws.argmax())
        return torch.cat([p[last] for p in parts]).double()

    def _approx_rank(
        self, parts: list[torch.Tensor], n: int, q: torch.Tensor, table32: torch.Tensor
    ) -> torch.Tensor:
        """Ranks of all stored instances from one matrix-vector pass (fp32 round-off)."""
        # Centred on μ, with w = q − μ: ‖x − q‖² = ‖x − μ‖² + ‖w‖² + 2μ·w − 2 Σ_k x_k·w_k,
        # accumulated in place: one read of each key tensor. Centring keeps the round-off
        # proportional to ‖w‖ rather than ‖q‖ (data far from the origin).
        mu = self._center.double()
        w = q - mu
        ww, mw = (float(v) for v in torch.stack([w @ w, mu @ w]))
        self._w_norm = math.sqrt(ww)  # ‖q − μ‖, for the error bound
        d2 = torch.add(self._sqnorm[:n], ww + 2 * mw)
        start = 0
        for p in parts:
            d = p.shape[1]
            qk = w[start:start + d].to(p.dtype)
            start += d
            if p.dtype == d2.dtype:
                d2.addmv_(p, qk, alpha=-2.0)
            else:
                d2.add_((p @ qk).to(d2.dtype), alpha=-2.0)
        sim = d2.clamp_min_(0).sqrt_().add_(1).reciprocal_()
        approx = sim.add_(table32.index_select(0, self._family[:n]))
        if self._n_excluded:  # their stored values may be NaN: -inf must win over NaN
            approx.masked_fill_(self._family[:n] == self._excluded, -math.inf)
        return approx

    def _exact_rank(
        self,
        parts: list[torch.Tensor],
        idx: torch.Tensor,
        q: torch.Tensor,
        table64: torch.Tensor,
        dtype: torch.dtype = torch.float64,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Ranks of ``idx`` from directly computed distances (no cancellation)."""
        ranks, sims = [], []
        qd = q.to(dtype)
        for chunk in idx.split(_EXACT_CHUNK):
            f = torch.cat([p.index_select(0, chunk) for p in parts], 1).to(dtype)
            sim = torch.linalg.vector_norm(f.sub_(qd), dim=-1).add_(1).reciprocal_().double()
            sims.append(sim)
            ranks.append(sim + table64.index_select(0, self._family.index_select(0, chunk)))
        if len(ranks) == 1:
            return ranks[0], sims[0]
        return torch.cat(ranks), torch.cat(sims)

    def _certified(self, parts, n, n_valid, k, q, approx, table64, table32):
        """The exact top-``k``. The centred pass (``approx``) is tried first; where its
        round-off bound cannot certify a top-``k`` without ranking an eighth of the buffer
        exactly (stored features spread far wider than the distances between neighbours), the
        direct pass takes over, for this draw and the next ``_DIRECT_DRAWS``."""
        if approx is not None:
            dim = q.numel()
            w_norm = self._w_norm  # from the approximate pass
            mu_norm = float(torch.linalg.vector_norm(self._center.double()))
            # Bound on |fl(d²) − d²| in float32 for the centred formula of _approx_rank:
            # Higham's γ_D for x·w (≤ ‖x‖‖w‖), the additions of terms up to
            # 2(‖x‖ + ‖μ‖)‖w‖, and (2D + 12)u for the stored centred norms and ‖w‖²; doubled
            # for safety.
            u = 2.0**-24
            err_d2 = 2.0 * (2 * (dim + 4) * u * (self._norm_max + mu_norm) * w_norm
                            + (2 * dim + 12) * u * (self._sqnorm_max + w_norm**2))
            found = self._certified_topk(
                parts, n_valid, k, q, approx, table64,
                lambda b: self._excluded_bound(b, table32, err_d2),
                give_up=max(4 * (k + 16), n_valid // 8) if self._direct_fallback else None)
            if found is not None:
                self.last_pass = "centred"
                return found
            self._wide = True  # (recentring may make the centred pass work again)
            self._direct_left = _DIRECT_DRAWS
        self._direct_left -= 1
        approx, rel, dq = self._direct_rank(parts, n, q, table32)
        self.last_pass = "direct"
        found = self._certified_topk(parts, n_valid, k, q, approx, table64,
                                     lambda b: self._excluded_bound_direct(b, table32, rel, dq))
        self._wide = True  # the centred pass needs recentring (at most every n/16 writes)
        return found

    def _certified_topk(self, parts, n_valid, k, q, approx, table64, excluded_bound,
                        give_up: int | None = None):
        """Widens the candidates (the top of ``approx``) until ``excluded_bound(boundary)``,
        an upper bound on the exact rank of any instance left out, certifies the top-``k``;
        ``None`` when that would take more than ``give_up`` candidates."""
        m = min(n_valid, k + max(16, k // 8))
        while True:
            top_approx, cand = _topk(approx, m)
            rank, sim = self._exact_rank(parts, cand, q, table64)
            top = rank.topk(k)
            if m >= n_valid:
                break
            kth = float(top.values[-1])
            if kth >= excluded_bound(float(top_approx[-1])):
                break
            m = min(n_valid, 4 * m)
            if give_up is not None and m > give_up:
                return None
        self.last_candidates = m  # instances ranked exactly in the last draw (diagnostics)
        self._wide = m > 8 * k + 64
        sel = top.indices
        return cand[sel], top.values, sim[sel]

    def _direct_rank(self, parts: list[torch.Tensor], n: int, q: torch.Tensor,
                     table32: torch.Tensor) -> tuple[torch.Tensor, float, float]:
        """Ranks of all stored instances from float32 distances computed directly,
        ``Σ (x − q₃₂)²`` (one read of the stored features, in chunks), with the two numbers
        that bound their error: the relative error of ``d²`` and ``δ = ‖q − q₃₂‖``.

        Each term is one rounded subtraction and one rounded square, and any order of summing
        D + P non-negative terms (P parts) errs by at most γ_{D+P}: so
        ``|fl(d²) − d²₃₂| ≤ γ_{D+P+2} · d²₃₂``, doubled for safety, relative to the distance
        itself. Neighbours closer than the features' spread keep their order, unlike the
        centred pass, whose error grows with the spread."""
        dim = q.numel()
        q32 = q.to(torch.float32)
        dq = float(torch.linalg.vector_norm(q - q32.double()))
        d2 = torch.zeros(n, dtype=torch.float32, device=parts[0].device)
        start = 0
        pieces = []
        for p in parts:
            d = p.shape[1]
            pieces.append((p, q32[start:start + d].to(p.device)))
            start += d
        for a in range(0, n, _DIRECT_CHUNK):
            b = min(n, a + _DIRECT_CHUNK)
            for p, qk in pieces:
                diff = p[a:b].to(torch.float32) - qk
                d2[a:b] += diff.mul_(diff).sum(1)
        u = 2.0**-24
        g = (dim + len(parts) + 2) * u
        rel = 2.0 * g / (1 - g)
        sim = d2.sqrt_().add_(1).reciprocal_()
        approx = sim.add_(table32.index_select(0, self._family[:n]))
        if self._n_excluded:  # their stored values may be NaN: -inf must win over NaN
            approx.masked_fill_(self._family[:n] == self._excluded, -math.inf)
        return approx, rel, dq

    def _excluded_bound_direct(self, boundary: float, table32: torch.Tensor, rel: float,
                               dq: float) -> float:
        """Upper bound on the exact rank of any instance whose direct-pass rank is at most
        ``boundary``. In family f its approximate distance is at least ``D_f = 1 / (boundary
        − FR_f) − 1`` (or 0); its exact distance is then at least ``D_f / √(1 + rel)``, less
        the roundings of the square root and less ``δ``, and its similarity at most
        ``1 / (1 + that)``."""
        u = 2.0**-24
        worst = -math.inf
        for f in self._table_values:
            if not math.isfinite(f):
                continue
            slack = 16 * u * (abs(boundary) + abs(f) + 2.0)
            gap = boundary - f
            if gap <= 0:  # only S̃ = 0 fits: an infinitely distant instance
                worst = max(worst, boundary + slack)
                continue
            d_approx = 1.0 / gap - 1.0 if gap < 1 else 0.0
            d_exact = max(0.0, d_approx / math.sqrt(1.0 + rel) * (1.0 - 4 * u) - dq)
            worst = max(worst, f + 1.0 / (1.0 + d_exact) + slack)
        return worst

    def _excluded_bound(self, boundary: float, table32: torch.Tensor, err_d2: float) -> float:
        """Upper bound on the exact rank of any instance whose approximate rank is at most
        ``boundary``. In family f such an instance has ``S̃ ≤ min(boundary − FR_f, 1)``, so
        its approximate distance is at least ``D_f = 1 / (boundary − FR_f) − 1`` (or 0); the
        rank and its error bound both fall with the distance, so the worst case is at ``D_f``."""
        sqrt_e = math.sqrt(err_d2)
        worst = -math.inf
        for f in self._table_values:
            if not math.isfinite(f):
                continue
            gap = boundary - f
            if gap <= 0:  # only S̃ = 0 fits: an infinitely distant instance
                worst = max(worst, boundary + 16 * 2.0**-24 * (abs(boundary) + abs(f) + 2.0))
                continue
            dmin = 1.0 / gap - 1.0 if gap < 1 else 0.0
            dd = sqrt_e if dmin <= 0 else min(sqrt_e, err_d2 / dmin)
            delta = dd / (1.0 + max(dmin - dd, 0.0)) ** 2  # |dS/dd| = (1 + d)⁻²
            # round-off of S̃, of the float32 table entry and of their sum
            slack = 16 * 2.0**-24 * (abs(boundary) + abs(f) + 2.0)
            worst = max(worst, min(boundary, f + 1.0) + delta + slack)
        return worst

    def _sample_pool(self, parts, n, k, q, table64):
        device = self._family.device
        draw = torch.randint(0, n, (self.candidate_pool,), generator=self._rng_for(device),
                             device=device)
        pool = draw.unique()
        pool = pool[self._family[pool] != self._excluded]
        # float32 direct distances: accurate to round-off, and fast on a large pool
        rank, sim = self._exact_rank(parts, pool, q, table64, dtype=torch.float32)
        if self.temperature is not None:
            keys = rank / self.temperature + self._gumbel(pool.numel(), device).double()
        else:
            keys = rank
        k = min(k, pool.numel())
        sel = keys.topk(k).indices
        sel = sel[rank[sel].argsort(descending=True)]
        return pool[sel], rank[sel], sim[sel]

    def _rng_for(self, device: torch.device) -> torch.Generator | None:
        rng = self._rng
        if rng is not None and rng.device != device:
            return None
        return rng

    def _gumbel(self, n: int, device: torch.device) -> torch.Tensor:
        u = torch.rand(n, generator=self._rng_for(device), device=device)
        return -torch.log(-torch.log(u.clamp_(1e-12, 1 - 1e-7)))

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """The sampler's state. The per-slot arrays are saved up to the last slot ever touched
        (written, or queued by ``mark_update``), with ``size`` their length: the slots above
        hold the unwritten fills, and the arrays are sized to the storage's capacity, so a
        buffer a few % full saves a few % of them."""
        pending = torch.cat(self._pending) if self._pending else torch.empty(0, dtype=torch.int64)
        touched = (self._family != _UNWRITTEN).nonzero()
        high = max(self._high, int(touched.max()) + 1 if touched.numel() else 0)
        return {
            "config": self._config(),
            "size": self._write_step.numel(),
            "write_step": self._write_step[:high].cpu().clone(),
            "family": self._family[:high].cpu().clone(),
            "sqnorm": self._sqnorm[:high].cpu().clone(),
            "pending": pending.cpu(),
            "count": self._count,
            "high": self._high,
            "last_index": self._last_index,
            "sqnorm_max": self._sqnorm_max,
            "norm_max": self._norm_max,
            "center": None if self._center is None else self._center.cpu().clone(),
            "centered_at": self._centered_at,
            "n_excluded": self._n_excluded,
            "query": None if self._query is None else self._query.cpu().clone(),
            "tracker": {k: _to_cpu(v) for k, v in self._tracker.state_dict().items()},
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        config = state_dict.get("config")
        if config != self._config():
            raise ValueError(
                f"CognitiveSampler state was saved with another configuration: saved "
                f"{config}, this sampler {self._config()}"
            )
        device = self._write_step.device
        high = int(state_dict["high"])
        rows = {name: state_dict[name] for name in ("write_step", "family", "sqnorm")}
        saved = {t.numel() for t in rows.values()}
        # "size": the compact state (rows [0, high)); without it, an older full-length one
        size = int(state_dict.get("size", next(iter(saved))))
        if len(saved) != 1 or not high <= saved.pop() <= size:
            raise ValueError(
                f"CognitiveSampler state is inconsistent: per-slot arrays of "
                f"{[t.numel() for t in rows.values()]} rows for {high} slots written and a "
                f"length of {size}"
            )
        fills = {"write_step": -1, "family": _UNWRITTEN, "sqnorm": 0.0}
        full = {}
        for name, saved_rows in rows.items():
            full[name] = torch.full((size,), fills[name], dtype=saved_rows.dtype, device=device)
            full[name][: saved_rows.numel()] = saved_rows.to(device)
        self._write_step, self._family, self._sqnorm = (
            full["write_step"], full["family"], full["sqnorm"])
        pending = state_dict["pending"].to(device)
        self._pending = [pending] if pending.numel() else []
        self._pending_count = pending.numel()
        self._count = int(state_dict["count"])
        self._high = int(state_dict["high"])
        self._last_index = int(state_dict["last_index"])
        self._sqnorm_max = float(state_dict["sqnorm_max"])
        self._norm_max = float(state_dict["norm_max"])
        center = state_dict["center"]
        self._center = None if center is None else center.to(device)
        self._centered_at = int(state_dict["centered_at"])
        self._n_excluded = int(state_dict["n_excluded"])
        query = state_dict["query"]
        self._query = None if query is None else query.clone()
        self._table_cache = None
        self._tracker.load_state_dict(state_dict["tracker"], device)

    def dumps(self, path: str | Path) -> None:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path / _STATE_FILE)

    def loads(self, path: str | Path) -> None:
        file = Path(path) / _STATE_FILE
        if not file.exists():
            raise FileNotFoundError(f"no CognitiveSampler state at {file}")
        self.load_state_dict(torch.load(file, weights_only=False))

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


def _topk(x: torch.Tensor, k: int, stride: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    """``x.topk(k)`` for a long 1-d ``x``, faster: the k-th largest value of every
    ``stride``-th element is a lower bound of the k-th largest overall, so only the elements
    at or above it (about ``stride · k``) go through the full selection."""
    n = x.numel()
    if n < 8 * stride * k:
        return x.topk(k)
    threshold = x[::stride].topk(k).values[-1]
    keep = (x >= threshold).nonzero().reshape(-1)
    values, sel = x[keep].topk(k)
    return values, keep[sel]


def _get_key(td: TensorDictBase, key: NestedKey) -> torch.Tensor:
    value = td.get(key, None)
    if value is None:
        raise KeyError(
            f"instance key {key!r} is missing from the stored data; present keys: "
            f"{sorted(map(str, td.keys(include_nested=True, leaves_only=True)))}"
        )
    return value.as_subclass(torch.Tensor)


def _runs(tensors: dict[NestedKey, torch.Tensor], idx: torch.Tensor, max_runs: int = 8):
    """Yields ``(slots, rows)`` over sorted slots ``idx``: slices (views, no copy) for
    contiguous runs, as ring-buffer writes are, or one gathered copy otherwise."""
    breaks = (idx[1:] - idx[:-1] != 1).nonzero().reshape(-1) + 1
    if breaks.numel() >= max_runs:
        yield idx, {k: t.index_select(0, idx) for k, t in tensors.items()}
        return
    bounds = [0, *breaks.tolist(), idx.numel()]
    for a, b in itertools.pairwise(bounds):
        lo, hi = int(idx[a]), int(idx[b - 1]) + 1
        yield idx[a:b], {k: t[lo:hi] for k, t in tensors.items()}


def _to_cpu(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, (list, tuple)):
        return type(value)(_to_cpu(v) for v in value)
    return value


def _as_key(key: NestedKey) -> NestedKey:
    if isinstance(key, list):
        key = tuple(key)
    if isinstance(key, tuple) and len(key) == 1:
        key = key[0]
    return key


def _storage_device(storage: Storage) -> torch.device:
    device = getattr(storage, "device", None)
    if device is None or device == "auto":
        return torch.device("cpu")
    return torch.device(device)


def _non_finite_detail(rows: dict[NestedKey, torch.Tensor], index: torch.Tensor) -> str:
    parts = []
    for key, value in rows.items():
        bad = ~torch.isfinite(value.reshape(value.shape[0], -1)).all(-1)
        if bool(bad.any()):
            parts.append(f"{key!r} at index {index[bad].tolist()}")
    return "; ".join(parts) or "a norm overflows float32"
