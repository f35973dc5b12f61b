"""``DualReplayBuffer``: the dedicated learning and rational buffers of eq. 3."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler, Sampler
from torchrl.data.replay_buffers.storages import TensorStorage

from cogrun.checks import check_integer, renamed_keys
from cogrun.replay.checkpointer import CompactStorageCheckpointer
from cogrun.replay.split import ROUTING_RULES, DualKeys, EnergySplit, SplitRule, routing_flags
from cogrun.replay.storages import BufferStorage, storage_factory

__all__ = ["DualReplayBuffer", "EnergySplit"]

LEARNING, RATIONAL = 0, 1
_META_FILE = "dual_replay_buffer.pt"


class DualReplayBuffer:
    """Two dedicated TorchRL replay buffers, B_L and B_R, feeding one batch (eq. 3).

    Transitions are routed per item by the boolean ``routing_key`` that ``SafetyCoordinator``
    writes (``("next", "rational")``: ``True`` → the rational buffer B_R, else the learning
    buffer B_L). A batch is ``K_L`` items from B_L followed by ``K_R`` items from B_R;
    ``batch["source"]`` is 0 (learning) or 1 (rational) and ``batch["index"]`` the index in that
    buffer's own storage.

    Args:
        capacity: capacity of *each* buffer (the paper's buffer size).
        k_learning: ``K_L``, the learning sub-batch size.
        k_rational: ``K_R``, the rational sub-batch size.

    Keyword Args:
        sampler: a zero-argument factory returning a fresh TorchRL ``Sampler`` for each buffer
            (``lambda: CognitiveSampler(...)``, ``RandomSampler``, ``lambda:
            PrioritizedSampler(capacity, 0.6, 0.4)``, ...). Defaults to ``RandomSampler``.
        storage: where the two buffers keep their items (:class:`BufferStorage`: in memory on
            a device, or memory-mapped under a scratch folder, or a factory of the caller's;
            B_R's capacity if it differs), or just its kind (``"memory"``, ``"memmap"``, a factory).
        routing_rule: for a routing key that is a share (:class:`DualKeys`): ``"any"`` (> 0:
            every step the Rational-Agent touched, which mixes the Learning-Agent's sub-steps
            into B_R), ``"majority"`` (> 1/2) or ``"all"`` (= 1: B_R holds only what the
            Rational-Agent did; a partly rational step goes to B_L with its applied action). A
            boolean key takes ``"any"`` only.
        draw_rational: ``False`` keeps the rational transitions in B_R but never draws them
            (Simplex: the learner learns from its own actions only); ``K_R`` is then 0.
        split: a rule ``(batch_size, newest_transition) -> K_R`` replacing the fixed split,
            e.g. :class:`EnergySplit` (Real-DRL). The newest transition is ``None`` before the
            first write.
        keys: the keys stored, after the applied-action swap, of those the data has
            (``None``, the default: every key written). A life's transitions carry some 60
            leaves (events, metrics, reward terms…) that learning never reads; storing only
            what the loss and the samplers read makes a write and a draw several times
            cheaper. The newest transition (the query, what ``split`` reads) keeps every key.

    Batch composition. ``sample()`` draws ``K_L + K_R`` items; ``sample(n)`` with another ``n``
    keeps the ratio ``K_R / (K_L + K_R)`` (or asks ``split``). When one buffer holds fewer
    items than its share, the batch takes the rest from the other buffer; when both together
    hold fewer than ``n``, the batch is everything there is. So a batch never draws more items
    from a buffer than that buffer holds.

    Query. Both buffers are ranked against the same real-time instance ``I_t`` (eq. 4): the
    newest transition written to either buffer, unless :meth:`set_query` gave another. Samplers
    with a ``set_query`` method (``CognitiveSampler``) get it before each draw, so the buffer
    manages their queries: a draw from ``rb.learning`` alone ranks against the last query set.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from cogrun.replay import CognitiveSampler, DualReplayBuffer
        >>> rb = DualReplayBuffer(capacity=1000, k_learning=6, k_rational=2,
        ...     sampler=lambda: CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5))
        >>> n = 50
        >>> data = TensorDict({
        ...     "observation": torch.randn(n, 4), "action": torch.randn(n, 1),
        ...     "next": {"observation": torch.randn(n, 4), "reward": torch.randn(n, 1),
        ...              "rational": torch.arange(n).reshape(n, 1) % 5 == 0},
        ... }, [n])
        >>> _ = rb.extend(data)
        >>> len(rb.learning), len(rb.rational)
        (40, 10)
        >>> batch = rb.sample()
        >>> batch["source"].tolist()
        [0, 0, 0, 0, 0, 0, 1, 1]
    """

    def __init__(
        self,
        capacity: int = 1_000_000,
        k_learning: int = 192,
        k_rational: int = 64,
        *,
        sampler: Callable[[], Sampler] | None = None,
        storage: BufferStorage | str | Callable = "memory",
        routing_rule: str = "any",
        split: SplitRule | None = None,
        draw_rational: bool = True,
        keys: Sequence[NestedKey] | None = None,
    ) -> None:
        if not isinstance(storage, BufferStorage):  # its kind, or a factory: checked there
            storage = BufferStorage(storage)
        rational_capacity = storage.rational_capacity
        if rational_capacity is None:
            rational_capacity = capacity
        for name, value, low in (("capacity", capacity, 1), ("k_learning", k_learning, 0),
                                 ("k_rational", k_rational, 0),
                                 ("rational_capacity", rational_capacity, 1)):
            check_integer(value, name, low)
        if k_learning + k_rational < 1:
            raise ValueError("k_learning + k_rational must be >= 1")
        if sampler is not None and not callable(sampler):
            raise TypeError(
                "sampler must be a factory (e.g. `lambda: CognitiveSampler(...)`): each buffer "
                f"needs its own sampler instance, got {type(sampler).__name__}"
            )
        if split is not None and not callable(split):
            raise TypeError(f"split must be callable (batch_size, newest) -> K_R, got {split!r}")
        if not draw_rational and (k_rational or split is not None):
            raise ValueError("draw_rational=False draws no rational items: k_rational must be 0 "
                             "and no split rule given")
        self.k_learning = k_learning
        self.k_rational = k_rational
        self.draw_rational = bool(draw_rational)
        if routing_rule not in ROUTING_RULES:
            raise ValueError(f"routing_rule must be one of {list(ROUTING_RULES)}, got "
                             f"{routing_rule!r}")
        self.routing_rule = routing_rule
        self._keys = DualKeys()
        self.split = split
        self.keys = None if keys is None else tuple(
            tuple(k) if isinstance(k, list) else k for k in keys)
        if self.keys is not None and not self.keys:
            raise ValueError("keys must name at least one key to store (or be None: all)")
        make_sampler = sampler if sampler is not None else RandomSampler
        make_storage = storage_factory(storage.kind, storage.scratch_dir, storage.device)
        buffers = []
        for name, cap in (("learning", capacity), ("rational", rational_capacity)):
            smp = make_sampler()
            if not isinstance(smp, Sampler):
                raise TypeError(f"the sampler factory returned {type(smp).__name__}, not a Sampler")
            store = make_storage(name, cap)
            # a TensorStorage's checkpoint holds its filled rows only (not the whole capacity)
            compact = CompactStorageCheckpointer() if isinstance(store, TensorStorage) else None
            buffers.append(TensorDictReplayBuffer(storage=store, sampler=smp, checkpointer=compact))
        if buffers[0].sampler is buffers[1].sampler:
            raise ValueError("the sampler factory returned the same instance twice")
        self.learning, self.rational = buffers
        self._latest: TensorDictBase | None = None
        self._query: TensorDictBase | None = None
        self._lock = threading.RLock()

    # ------------------------------------------------------------------ keys
    @property
    def tensor_keys(self) -> DualKeys:
        """The keys read in each transition, by name (:meth:`set_keys` renames them)."""
        return self._keys

    def set_keys(self, **keys: NestedKey | None) -> DualReplayBuffer:
        """Renames the keys it reads (:class:`DualKeys`), as TorchRL's losses do:
        ``set_keys(routing=("next", "rational_fraction"))``, ``set_keys(routing=None)`` (one
        buffer). Returns the buffer.

        Examples:
            >>> rb = DualReplayBuffer(10, 2, 2).set_keys(routing="teacher")
            >>> rb.tensor_keys.routing, rb.tensor_keys.applied_action
            ('teacher', ('next', 'action_applied'))
        """
        self._keys = renamed_keys(self._keys, "DualReplayBuffer", optional=True, **keys)
        return self

    # ------------------------------------------------------------------ writing
    def extend(self, data: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Routes each transition of ``data`` to B_L or B_R; returns both index tensors.

        Nothing is written when ``data`` fails validation (missing or non-boolean routing key,
        or — with cognitive samplers — missing instance keys and non-finite values, named by
        batch index), so no experience is half-stored.
        """
        if not isinstance(data, TensorDictBase):
            raise TypeError(f"DualReplayBuffer.extend expects a TensorDict, got {type(data)}")
        data = data.reshape(-1)
        n = data.shape[0]
        flag = routing_flags(data, self._keys.routing, self.routing_rule)
        data = self.as_stored(data)
        newest = data[-1] if n else None
        if self.keys is not None:  # (keys the data lacks are not stored; the samplers and
            data = data.select(*self.keys, strict=False)  # the loss name their own)
        if n == 0:
            empty = torch.empty(0, dtype=torch.long)
            return empty, empty
        # one buffer takes everything (a robot's step: one transition): no split to index
        rational = int(flag.sum())
        parts = ((data, None) if rational == 0 else (None, data) if rational == n
                 else (data[~flag], data[flag]))
        with self._lock:
            checked = []  # (two samplers checking the same keys check the batch once)
            for rb in (self.learning, self.rational):
                check = getattr(rb.sampler, "check_instances", None)
                keys = (type(rb.sampler), getattr(rb.sampler, "instance_keys", None),
                        getattr(rb.sampler, "infusion_keys", None))
                if check is not None and (keys[1] is None or keys not in checked):
                    check(data)  # the whole batch before any write: nothing half-stored
                    checked.append(keys)
            written = [torch.empty(0, dtype=torch.long)] * 2
            for i, (rb, part) in enumerate(zip((self.learning, self.rational), parts,
                                               strict=True)):
                if part is not None:
                    written[i] = rb.extend(part)
            self._latest = newest.clone()  # every key, stored or not (a split rule reads it)
        return written[0], written[1]

    def as_stored(self, data: TensorDictBase) -> TensorDictBase:
        """``data`` as the buffers store it: with ``applied_action_key`` present, the applied
        action as ``action`` and the proposal as ``action_learning`` (a shallow copy), else
        ``data`` itself (every key kept: the buffers select theirs)."""
        key = self._keys.applied_action
        applied = None if key is None else data.get(key, None)
        if applied is None:
            return data
        data = data.clone(recurse=False)
        data.set("action_learning", data.get("action"))
        data.set("action", applied)
        return data

    # ------------------------------------------------------------------ sampling
    def set_query(self, instance: TensorDictBase | None) -> None:
        """Ranks both buffers against ``instance``, taken as stored (:meth:`as_stored`: an
        env step's output ranks with the action it applied); ``None`` returns to the newest
        transition."""
        with self._lock:
            self._query = None if instance is None else self.as_stored(instance).clone()

    @property
    def lock(self) -> threading.RLock:
        """The buffer's re-entrant lock: every write and draw holds it. Hold it across a
        ``set_query`` on one buffer's sampler and the draw that uses it (``BlendedActor``
        does), so a draw in another thread (a learner thread) never ranks against that query
        and never moves it in between."""
        return self._lock

    @property
    def latest(self) -> TensorDictBase | None:
        """The newest transition written to either buffer (the default query ``I_t``)."""
        return self._latest

    @property
    def query(self) -> TensorDictBase | None:
        """The instance both buffers are ranked against: the :meth:`set_query` one, else the
        newest transition written."""
        return self._query if self._query is not None else self._latest

    def split_sizes(self, batch_size: int | None = None) -> tuple[int, int]:
        """``(K_L, K_R)`` for a batch of ``batch_size`` before filling from the other buffer."""
        default = self.k_learning + self.k_rational
        size = default if batch_size is None else int(batch_size)
        if size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not self.draw_rational:
            k_r = 0
        elif self.split is not None:
            k_r = self.split(size, self._latest)
            if isinstance(k_r, bool) or not isinstance(k_r, int) or not 0 <= k_r <= size:
                raise ValueError(f"split rule returned {k_r!r}, expected an int in [0, {size}]")
        elif size == default:
            k_r = self.k_rational
        else:
            k_r = round(size * self.k_rational / default)
        return size - k_r, k_r

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """``K_L`` items of B_L then ``K_R`` of B_R, with ``"source"`` (see the class notes)."""
        with self._lock:
            n_l = len(self.learning)
            n_r = len(self.rational) if self.draw_rational else 0
            if n_l + n_r == 0:
                raise RuntimeError("cannot sample from an empty DualReplayBuffer" + (
                    "" if self.draw_rational else
                    " (draw_rational=False: B_R is never drawn from, B_L is empty)"))
            k_l, k_r = self.split_sizes(batch_size)
            size = k_l + k_r
            take_r = min(k_r, n_r)
            take_l = min(size - take_r, n_l)
            take_r = min(size - take_l, n_r)
            query = self.query
            parts = []
            for rb, take, source in ((self.learning, take_l, LEARNING),
                                     (self.rational, take_r, RATIONAL)):
                if take == 0:
                    continue
                set_query = getattr(rb.sampler, "set_query", None)
                if set_query is not None:
                    set_query(query)
                part = rb.sample(take)
                part.set("source", torch.full((part.shape[0],), source, dtype=torch.long,
                                              device=part.device))
                parts.append(part)
            if len(parts) == 1:
                return parts[0]
            keys = [set(p.keys(include_nested=True, leaves_only=True)) for p in parts]
            if keys[0] != keys[1]:
                raise ValueError(
                    "the two buffers' batches have different keys (different sampler kinds?): "
                    f"only in learning {sorted(map(str, keys[0] - keys[1]))}, only in rational "
                    f"{sorted(map(str, keys[1] - keys[0]))}"
                )
            return torch.cat(parts, 0)

    def update_tensordict_priority(self, batch: TensorDictBase) -> None:
        """Routes the priorities of a sampled ``batch`` back to the buffer each item came from."""
        source = batch.get("source", None)
        if source is None:
            raise KeyError("the batch has no 'source' key: was it sampled from this buffer?")
        with self._lock:
            for rb, s in ((self.learning, LEARNING), (self.rational, RATIONAL)):
                mask = source == s
                if bool(mask.any()):
                    rb.update_tensordict_priority(batch[mask])

    # ------------------------------------------------------------------ persistence
    def __len__(self) -> int:
        return len(self.learning) + len(self.rational)

    def state_dict(self) -> dict[str, Any]:
        with self._lock:
            return {
                "learning": self.learning.state_dict(),
                "rational": self.rational.state_dict(),
                **self._meta(),
            }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        with self._lock:
            self._check_meta(state_dict)
            self.learning.load_state_dict(state_dict["learning"])
            self.rational.load_state_dict(state_dict["rational"])
            self._set_meta(state_dict)

    def dumps(self, path: str | Path) -> None:
        """Saves both buffers (storage, sampler and writer state) under ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        with self._lock:
            for name, buffer in (("learning", self.learning), ("rational", self.rational)):
                if len(buffer) == 0:  # TorchRL cannot save a storage never written to
                    (path / f"{name}.empty").touch()
                else:
                    buffer.dumps(path / name)
            torch.save(self._meta(), path / _META_FILE)

    def loads(self, path: str | Path) -> None:
        """Restores what :meth:`dumps` saved; the next batch is the one the saved buffer drew."""
        path = Path(path)
        meta_file = path / _META_FILE
        if not meta_file.exists():
            raise FileNotFoundError(f"no DualReplayBuffer saved at {path} ({meta_file} missing)")
        meta = torch.load(meta_file, weights_only=False)
        with self._lock:
            self._check_meta(meta)
            for name, buffer in (("learning", self.learning), ("rational", self.rational)):
                if (path / f"{name}.empty").exists():
                    buffer.empty()
                else:
                    buffer.loads(path / name)
            self._set_meta(meta)

    def _meta(self) -> dict[str, Any]:
        return {
            "config": {"k_learning": self.k_learning, "k_rational": self.k_rational,
                       "routing_key": self._keys.routing,
                       "samplers": [type(self.learning.sampler).__name__,
                                    type(self.rational.sampler).__name__]},
            "latest": None if self._latest is None else self._latest.cpu(),
            "query": None if self._query is None else self._query.cpu(),
        }

    def _check_meta(self, meta: dict[str, Any]) -> None:
        saved = meta.get("config", {}).get("samplers")
        mine = self._meta()["config"]["samplers"]
        if saved != mine:
            raise ValueError(f"saved buffers use samplers {saved}, this buffer uses {mine}")

    def _set_meta(self, meta: dict[str, Any]) -> None:
        self._latest = meta["latest"]
        self._query = meta["query"]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(learning={len(self.learning)}, rational={len(self.rational)},"
            f" k_learning={self.k_learning}, k_rational={self.k_rational},"
            f" sampler={type(self.learning.sampler).__name__})"
        )
