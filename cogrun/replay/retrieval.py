"""The retrieval options of :class:`~cogrun.replay.CognitiveSampler` besides the paper's exact
top-K (:func:`~cogrun.replay.topk.certified_topk`): stochastic retrieval, ``k`` distinct rows
drawn with probability ∝ ``softmax(rank / τ)`` (Gumbel top-k), and a bounded candidate pool
for very large buffers. ``benchmarks/bench_sampler.py`` measures both against the exact top-K.

Pure functions: the random draws use ``generator`` (the replay buffer's, when it has one on
the rows' device) and each returns ``(index, rank, similarity)``, highest rank first.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from cogrun.replay.topk import approx_ranks, exact_ranks

__all__ = ["generator_on", "gumbel_noise", "pool_topk", "softmax_topk"]


def generator_on(
    generator: torch.Generator | None, device: torch.device
) -> torch.Generator | None:
    """``generator`` if it draws on ``device``, else ``None`` (torch's default one there).

    Examples:
        >>> g = torch.Generator()
        >>> generator_on(g, torch.device("cpu")) is g, generator_on(None, torch.device("cpu"))
        (True, None)
    """
    if generator is not None and generator.device != device:
        return None
    return generator


def gumbel_noise(n: int, device: torch.device, generator: torch.Generator | None = None):
    """``n`` standard Gumbel draws ``−log(−log U)`` (float32; ``U`` kept off 0 and 1).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> gumbel_noise(3, torch.device("cpu"), g).shape
        torch.Size([3])
    """
    u = torch.rand(n, generator=generator, device=device)
    return -torch.log(-torch.log(u.clamp_(1e-12, 1 - 1e-7)))


def softmax_topk(
    parts: Sequence[torch.Tensor],
    query: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    k: int,
    temperature: float,
    *,
    excluded: int | None = None,
    threads: int = 1,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``k`` distinct rows drawn with probability ∝ ``softmax(rank / τ)``: the top-``k`` of the
    float32 ranks over ``τ`` plus Gumbel noise, then ranked exactly (float64, eq. 5).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> parts, fam = [torch.randn(100, 3, generator=g)], torch.zeros(100, dtype=torch.int32)
        >>> idx, rank, sim = softmax_topk(parts, parts[0][0].double(), fam,
        ...                               torch.zeros(1, dtype=torch.float64), 5, 0.1, generator=g)
        >>> len(set(idx.tolist())), bool((rank.diff() <= 0).all())
        (5, True)
    """
    approx, _ = approx_ranks(parts, query, family, table.to(torch.float32), excluded, threads)
    keys = approx / temperature + gumbel_noise(family.numel(), approx.device, generator)
    idx = keys.topk(k).indices
    rank, sim = exact_ranks(parts, idx, query, family, table)
    order = rank.argsort(descending=True)
    return idx[order], rank[order], sim[order]


def pool_topk(
    parts: Sequence[torch.Tensor],
    query: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    k: int,
    pool_size: int,
    *,
    excluded: int | None = None,
    temperature: float | None = None,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The top-``k`` (or, with ``temperature``, the Gumbel top-``k``) of ``pool_size`` rows
    drawn uniformly with replacement (repeats and rows of family ``excluded`` dropped), ranked
    from float32 direct distances: accurate to round-off, and fast on a large pool. At most
    ``k`` rows, fewer when the pool holds fewer.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> parts, fam = [torch.randn(1000, 3, generator=g)], torch.zeros(1000, dtype=torch.int32)
        >>> idx, rank, sim = pool_topk(parts, parts[0][0].double(), fam,
        ...                            torch.zeros(1, dtype=torch.float64), 5, 64, generator=g)
        >>> idx.numel(), bool((rank.diff() <= 0).all())
        (5, True)
    """
    device = family.device
    draw = torch.randint(0, family.numel(), (pool_size,), generator=generator, device=device)
    pool = draw.unique()
    if excluded is not None:
        pool = pool[family[pool] != excluded]
    rank, sim = exact_ranks(parts, pool, query, family, table, dtype=torch.float32)
    if temperature is not None:
        keys = rank / temperature + gumbel_noise(pool.numel(), device, generator).double()
    else:
        keys = rank
    k = min(k, pool.numel())
    sel = keys.topk(k).indices
    sel = sel[rank[sel].argsort(descending=True)]
    return pool[sel], rank[sel], sim[sel]
