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
from torchrl.data.replay_buffers.storages import Storage

from cogrun.checks import check_integer
from cogrun.replay.instances import (
    as_key,
    check_finite,
    check_widths,
    instance_widths,
    key_tensors,
    query_instance,
    storage_device,
    stored_items,
)
from cogrun.replay.layout import (
    DEFAULT_INFUSION_KEYS,
    DEFAULT_INSTANCE_KEYS,
    InstanceLayout,
    check_storage,
    resolve_layout,
)
from cogrun.replay.memory import _check_decay, _check_family_args, instance_features
from cogrun.replay.retrieval import generator_on, pool_topk, softmax_topk
from cogrun.replay.sampler_state import SamplerState, load_state, save_state
from cogrun.replay.slots import SlotBook
from cogrun.replay.topk import single_intra_op_thread

__all__ = ["DEFAULT_INFUSION_KEYS", "DEFAULT_INSTANCE_KEYS", "CognitiveSampler"]


class CognitiveSampler(SlotBook, Sampler):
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
        instance_keys: the keys concatenated into an instance, in order. ``None`` (default):
            ``("observation", "action", ("next", "observation"), ("next", "reward"))`` where
            the data has them, else every floating-point leaf of the stored data, or a plain
            tensor itself (see "What it reads" and :mod:`cogrun.replay.layout`).
        infusion_keys: ``(o, a, r)`` keys of the infusion ``(‖o‖ + ‖a‖)·e^r`` (eq. 7).
            ``None`` (default): ``("observation", "action", ("next", "reward"))`` where the
            data has them, else the instance's norm ``‖I_i‖``.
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

    What it reads. Any 1-d TensorStorage (``LazyTensorStorage``, ``LazyMemmapStorage``) of
    TensorDicts, tensorclasses, plain tensors or pytrees (dicts, lists, tuples of tensors), in
    a ``ReplayBuffer`` or ``TensorDictReplayBuffer``, with any of TorchRL's writers
    (``RoundRobinWriter``, ``TensorDictRoundRobinWriter``, ``TensorDictMaxValueWriter``). The
    instance is fixed by the first data checked or drawn: the keys given, else the RL keys,
    else every floating-point leaf in sorted key order, else the tensor itself
    (:attr:`instance_keys` says which). A ``ListStorage`` is refused at the first draw with a
    ``TypeError``; ``PrioritizedReplayBuffer`` owns a ``PrioritizedSampler`` (with
    ``sync=False`` it does not tell another sampler of its writes: refused at the first draw).

    Contract with the replay buffer. The sampler keeps 12 bytes of state per slot (write step,
    family id) in step with the storage, ring-buffer overwrite included
    (:class:`~cogrun.replay.slots.SlotBook`; an item a writer did not keep, index -1, is
    skipped); new items are featurised lazily, at the next :meth:`sample`. Data that TorchRL
    writes without telling the sampler (``storage.set``) needs ``rb.mark_update(index)``.
    Requests for more items than are stored return all of them. Do not use the buffer's
    ``prefetch``: the batch depends on the query at sampling time. Instances with non-finite
    values are excluded from sampling and reported by a ``ValueError`` naming their storage
    indices; validate before writing with :meth:`check_instances` (``DualReplayBuffer`` does).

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

        Plain tensors, in a ``ReplayBuffer``: each item is its own instance.

        >>> from torchrl.data import ReplayBuffer
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(100), sampler=CognitiveSampler())
        >>> _ = rb.extend(torch.randn(50, 3))
        >>> items, info = rb.sample(4, return_info=True)
        >>> items.shape, rb.sampler.instance_keys
        (torch.Size([4, 3]), ((),))
    """

    def __init__(
        self,
        num_families: int = 10,
        family_criterion: float = 1.0,
        decay: float = 0.5,
        *,
        instance_keys: Sequence[NestedKey] | None = None,
        infusion_keys: Sequence[NestedKey] | None = None,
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
        self._given_keys = None if instance_keys is None else tuple(
            as_key(k) for k in instance_keys)
        if self._given_keys == ():
            raise ValueError("instance_keys must name at least one key")
        self._given_infusion = None if infusion_keys is None else tuple(
            as_key(k) for k in infusion_keys)
        if self._given_infusion is not None and len(self._given_infusion) != 3:
            raise ValueError(
                f"infusion_keys must be (observation, action, reward), got {infusion_keys!r}"
            )
        self.temperature = temperature
        self.candidate_pool = candidate_pool
        self.threads = threads
        self._query: TensorDictBase | dict[NestedKey, torch.Tensor] | None = None
        super().__init__(num_families, family_criterion, decay)

    def _empty(self) -> None:
        super()._empty()
        self._layout: InstanceLayout | None = None  # fixed by the first data checked or drawn
        self._widths: dict[NestedKey, int] | None = None  # per instance key, seen at a draw
        self._query_checked = False  # the query's widths against self._widths

    @property
    def instance_keys(self) -> tuple[NestedKey, ...]:
        """The keys concatenated into an instance: those given; else the RL keys, until the
        first data checked or drawn lacks them (then its floating-point leaves, or ``()``: a
        plain tensor itself)."""
        if self._layout is not None:
            return self._layout.keys
        return self._given_keys if self._given_keys is not None else DEFAULT_INSTANCE_KEYS

    @property
    def infusion_keys(self) -> tuple[NestedKey, NestedKey, NestedKey] | None:
        """The ``(o, a, r)`` keys of the infusion, as :attr:`instance_keys`; ``None``: the
        instance's norm."""
        if self._layout is not None:
            return self._layout.infusion
        return self._given_infusion if self._given_infusion is not None else DEFAULT_INFUSION_KEYS

    def _layout_of(self, data: Any) -> InstanceLayout:
        """The fixed layout, else the one ``data`` (stored, checked or a query) has."""
        if self._layout is not None:
            return self._layout
        return resolve_layout(data, self._given_keys, self._given_infusion)

    # ------------------------------------------------------------------ public helpers
    def set_query(self, instance: Any) -> None:
        """Ranks against ``instance`` (a single item) instead of the newest one written.

        The query stays until replaced; ``set_query(None)`` goes back to the newest instance.
        ``instance`` is one item as stored: a TensorDict (batch size ``[]`` or ``[1]``) with
        every instance key, or a tensor or pytree of tensors for a storage of those.
        """
        if instance is None:
            self._query = None
            return
        keys = self._layout_of(instance).keys
        inst = query_instance(instance, keys)
        if self._widths is not None:
            check_widths(instance_widths(inst, keys), self._widths)
        inst = inst.clone() if isinstance(inst, TensorDictBase) else {
            k: v.clone() for k, v in inst.items()}
        self._query, self._query_checked = inst, self._widths is not None

    def check_instances(self, data: Any) -> None:
        """Raises ``KeyError``/``ValueError`` naming what is wrong with ``data`` before writing it.

        Checks that every instance and infusion key is present and every value finite, and
        names the batch indices (and key) of non-finite values. The first data checked fixes
        the instance's keys (:attr:`instance_keys`) when none were given.
        """
        if self._layout is None:
            self._layout = self._layout_of(data)
        check_finite(data, self._layout.read_keys)

    def _sampleable_count(self, storage: Storage, batch_size: int) -> int:
        """What a draw can return: the stored instances not excluded for non-finite values
        (TorchRL's ``can_sample`` reads it). Items written since the last draw count; their
        values are checked at the next one."""
        return max(0, len(storage) - self._n_excluded)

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
        keys = self._layout.keys
        parts = [tensors[key] for key in keys]
        if self._widths is None:
            self._widths = {key: part.shape[1] for key, part in zip(keys, parts, strict=True)}
        if self._query is not None and not self._query_checked:  # set before a first draw
            check_widths(instance_widths(self._query, keys), self._widths)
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
        n = check_storage(storage, self._high)
        self._to_device(storage_device(storage))
        if self._write_step.numel() != storage.max_size:
            self._grow(storage.max_size, exact=True)
        if self._layout is None:
            self._layout = self._layout_of(stored_items(storage, n))
        layout = self._layout
        tensors = key_tensors(storage, layout.read_keys, n, layout.reward_key)
        self._featurise_pending(tensors, n, layout)
        return n, tensors

    def _query_features(self, parts: list[torch.Tensor], n: int) -> torch.Tensor:
        keys = self._layout.keys
        query = self._query
        if isinstance(query, TensorDictBase):
            return instance_features(query.to(parts[0].device), keys).reshape(-1).double()
        if query is not None:
            return torch.cat([query[k].to(parts[0].device).reshape(-1).double() for k in keys])
        last = self._newest_valid(n)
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
        self._layout, self._widths = None, None  # read again from the storage at the next draw
        self._table_cache = None
        self._anchor.drop()
        self._tracker.load_state_dict(state.tracker, device)

    def dumps(self, path: str | Path) -> None:
        save_state(self.state_dict(), path)

    def loads(self, path: str | Path) -> None:
        self.load_state_dict(load_state(path))

    def _config(self) -> dict[str, Any]:
        """What a saved state must match (the keys as given: ``None`` reads as the RL keys)."""
        keys = {"instance_keys": self._given_keys or DEFAULT_INSTANCE_KEYS,
                "infusion_keys": self._given_infusion or DEFAULT_INFUSION_KEYS}
        return {
            "num_families": self.num_families,
            "family_criterion": self.family_criterion,
            "decay": self.decay,
            **{name: [list(k) if isinstance(k, tuple) else k for k in value]
               for name, value in keys.items()},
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
