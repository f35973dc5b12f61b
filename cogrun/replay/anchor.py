"""``AnchorCache``: each slot's distance to the query of the last full pass, for the next draws.

:func:`~cogrun.replay.topk.anchored_topk` answers a query that moved a little (a robot's next
step) from these distances, by the triangle inequality, reading 8 bytes a slot instead of its
features; :class:`~cogrun.replay.CognitiveSampler` keeps one ``AnchorCache`` and asks it for
every deterministic top-K.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from cogrun.replay.topk import TopK, anchored_topk, approx_ranks, certified_topk, row_distances

__all__ = ["AnchorCache"]

# Below this many stored items a full pass (about 35 ns an item) costs about what the anchored
# draw's fixed work does (the bound pass, two selections, the float64 ranks). On a vehicle
# life's buffers (29k learning, 12k rational items, the query moving along its last steps) the
# anchored dual draw took 5.3 ms against 6.1 ms for full passes, interleaved.
_MIN_ITEMS = 1 << 13
_MAX_BACKOFF = 64


class AnchorCache:
    """A cache: the float32 distance of every slot to the query of the last full pass (the
    anchor), 4 bytes a slot, kept from ``2¹³`` stored items. Rebuilt by the next full pass,
    never saved; :meth:`drop` it when the slots change (their number, their device, or a
    loaded state). Its top-K results are the same as a full pass's certified ones.

    After a failed anchored attempt (queries that jump, as in isotropic data) the next
    1, 2, 4, … 64 draws go straight to the full pass, so failures cost a bounded share.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> walk = torch.randn(10_000, 4, generator=g).mul_(0.05).cumsum(0)  # a slow drive
        >>> parts, fam = [walk], torch.zeros(10_000, dtype=torch.int32)
        >>> table = torch.zeros(1, dtype=torch.float64)
        >>> cache = AnchorCache()
        >>> first = cache.full_topk(parts, walk[-2].double(), fam, table, 16, slots=10_000)
        >>> found = cache.topk(parts, walk[-1].double(), fam, table, 16)  # None: declined
        >>> found.slack, found.candidates < 1000
        (0.0, True)
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forgets the anchor and the backoff."""
        self.drop()
        self.query: torch.Tensor | None = None
        self.dq = 0.0  # the anchor query's float32 rounding (approx_ranks' dq)
        self._skip = 0  # draws left that go straight to the full pass
        self._backoff = 0  # doubles after each failed anchored draw, 0 after a success

    def drop(self) -> None:
        """Forgets the distances: the next full pass rebuilds them."""
        self.distances: torch.Tensor | None = None

    def topk(
        self,
        parts: Sequence[torch.Tensor],
        query: torch.Tensor,
        family: torch.Tensor,
        table: torch.Tensor,
        k: int,
        *,
        n_valid: int | None = None,
        excluded: int | None = None,
    ) -> TopK | None:
        """The certified top-``k`` from the anchor (:func:`~cogrun.replay.topk.anchored_topk`
        over the ``n = family.numel()`` stored rows), or ``None``: no anchor, too few items,
        backing off, or not certifiable within ``max(8·(k + 16), n/64)`` rows."""
        n = family.numel()
        if self.distances is None or n < _MIN_ITEMS:
            return None
        if self._skip:
            self._skip -= 1
            return None
        found = anchored_topk(parts, query, family, table, k, self.distances, self.query,
                              anchor_dq=self.dq, n_valid=n_valid, excluded=excluded,
                              max_candidates=max(8 * (k + 16), n // 64))
        if found is None:
            self._backoff = min(_MAX_BACKOFF, 2 * self._backoff + 1)
            self._skip = self._backoff
        else:
            self._backoff = 0
        return found

    def full_topk(
        self,
        parts: Sequence[torch.Tensor],
        query: torch.Tensor,
        family: torch.Tensor,
        table: torch.Tensor,
        k: int,
        *,
        slots: int,
        n_valid: int | None = None,
        excluded: int | None = None,
        threads: int = 1,
    ) -> TopK:
        """:func:`~cogrun.replay.topk.certified_topk` in one read of the features, whose
        distances to ``query`` become the new anchor (from ``2¹³`` items; ``slots`` is the
        storage's capacity, so that rows written later get theirs too, by :meth:`add_rows`)."""
        n = family.numel()
        if n < _MIN_ITEMS:
            self.drop()
        elif self.distances is None or self.distances.device != family.device:
            self.distances = torch.zeros(slots, dtype=torch.float32, device=family.device)
        approx = approx_ranks(parts, query, family, table.to(torch.float32), excluded, threads,
                              distances=None if self.distances is None else self.distances[:n])
        found = certified_topk(parts, query, family, table, k, n_valid=n_valid,
                               excluded=excluded, approx=approx)
        self.query, self.dq = query.clone(), approx[1]
        return found

    def add_rows(self, parts: Sequence[torch.Tensor], slots: torch.Tensor) -> None:
        """Stores the distances of rows ``parts`` (new content of slots ``slots``) to the
        anchor query, as the full pass would have them."""
        if self.distances is not None:
            self.distances[slots] = row_distances(parts, self.query)
