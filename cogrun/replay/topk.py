"""The top-K of eq. 5 over stored features: one direct pass, then a certificate.

Pure functions; :class:`~cogrun.replay.CognitiveSampler` orchestrates them. Instances are
split into *parts* (one ``[n, d_p]`` tensor per instance key, as TorchRL stores them), the
query is one float64 vector, and ``family`` / ``table`` give each stored instance its
frequency+recency activation ``table[family[i]]`` (eq. 10).

How the top-K is found (:func:`certified_topk`):

1. :func:`approx_ranks` reads the stored features once and computes every rank in float32
   from the direct distance ``Σ (x − q)²`` (never the expansion ``‖x‖² − 2x·q + ‖q‖²``,
   whose cancellation grows with the data's spread). Its error is relative to each distance,
   so the rank error is at most :func:`rank_error` (about ``4·10⁻⁶``) whatever the data's
   shape: far from the origin, isotropic, or a tight cluster in a wide buffer. The error
   bounds (:func:`rank_error`, :func:`left_out_bound`) are in :mod:`cogrun.replay.topk_bounds`
   and importable from here.
2. The leading candidates are ranked again in float64 (:func:`exact_ranks`), and
   :func:`left_out_bound` bounds the exact rank of every instance left out. When the
   ``k``-th float64 rank clears that bound, the top-K is certified exact.
3. Otherwise the candidates are widened once, to ``max_candidates``. If the bound is still
   not cleared (near-ties: duplicates, or more instances than ``max_candidates`` within the
   float32 error of the boundary), the result is the top-K *up to* ``slack``: no instance left
   out has an exact rank above the ``k``-th returned rank plus ``slack``, and ``slack`` is at
   most twice :func:`rank_error`.

The cost is therefore one read of the features, at most two selections and at most
``max_candidates`` float64 ranks, for any data. Between full passes, :func:`anchored_topk`
answers a query that moved a little (a robot's next step) from each row's float32 distance to
the previous pass's query, by the triangle inequality: 8 bytes a row instead of its features,
and only certified results. The passes over every row are in :mod:`cogrun.replay.topk_kernels`:
on the CPU a compiled kernel (numba) that runs over row chunks on a few threads that pull the
next chunk when they are free (a core taken by another process slows it to the remaining
threads' pace instead of stalling a barrier); elsewhere (CUDA, or numba missing) plain torch,
in chunks. The float64 ranks use :func:`~cogrun.replay.memory.similarity` and
:func:`~cogrun.replay.memory.rank` (eq. 5).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import torch

from cogrun.replay.memory import rank, similarity
from cogrun.replay.topk_bounds import _U32, left_out_bound, rank_error, relative_sqdist_error
from cogrun.replay.topk_kernels import at_least, pass_ranks, upper_ranks

__all__ = [
    "TopK",
    "anchored_topk",
    "approx_ranks",
    "certified_topk",
    "exact_ranks",
    "left_out_bound",
    "rank_error",
    "relative_sqdist_error",
    "row_distances",
    "single_intra_op_thread",
    "top_candidates",
]

_EXACT_CHUNK = 1 << 16  # rows per chunk of the float64 ranks


@dataclass(frozen=True)
class TopK:
    """The result of :func:`certified_topk`.

    Attributes:
        index: ``[k]`` int64 row indices, highest rank first.
        rank: ``[k]`` float64 ranks ``S + FR`` of those rows.
        similarity: ``[k]`` float64 similarities ``S``.
        candidates: rows ranked in float64.
        slack: ``0.0`` when the top-K is certified exact; else no row left out has a rank
            above ``rank[-1] + slack``.
    """

    index: torch.Tensor
    rank: torch.Tensor
    similarity: torch.Tensor
    candidates: int
    slack: float


def top_candidates(x: torch.Tensor, k: int, stride: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    """``x.topk(k)`` for a long 1-d ``x``, faster: a threshold from every ``stride``-th element
    (its ``2⌈k/stride⌉ + 8``-th largest) keeps about ``2k`` elements for the full selection; if
    fewer than ``k`` pass it, the sample's ``k``-th largest (a lower bound of the ``k``-th
    largest overall) is used instead.

    Examples:
        >>> x = torch.arange(100_000.0)
        >>> top_candidates(x, 3)[1].tolist()
        [99999, 99998, 99997]
    """
    n = x.numel()
    if n < 64 * stride or 4 * k > n:
        return x.topk(k)
    sample = x[::stride]
    order = min(k, 2 * -(-k // stride) + 8)
    keep = None
    for j in dict.fromkeys((order, k)):  # the guaranteed threshold second
        keep = at_least(x, sample.topk(j).values[-1])
        if keep.numel() >= k:
            break
    values, sel = x[keep].topk(k)
    return values, keep[sel]


def exact_ranks(
    parts: Sequence[torch.Tensor],
    idx: torch.Tensor,
    query: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    dtype: torch.dtype = torch.float64,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ranks and similarities (float64) of rows ``idx``, from distances computed directly in
    ``dtype`` (float64 by default: exact to about 1e-16), by
    :func:`~cogrun.replay.memory.similarity` and :func:`~cogrun.replay.memory.rank` (eq. 5).

    Examples:
        >>> parts = [torch.tensor([[0.0, 0.0], [3.0, 4.0]])]
        >>> q, fam = torch.zeros(2, dtype=torch.float64), torch.zeros(2, dtype=torch.int32)
        >>> rank, sim = exact_ranks(parts, torch.tensor([1]), q, fam, torch.tensor([1.0]).double())
        >>> sim.item(), rank.item()
        (0.16666666666666666, 1.1666666666666667)
    """
    ranks, sims = [], []
    qd = query.to(dtype)
    table = table.to(torch.float64)
    for chunk in idx.split(_EXACT_CHUNK):
        f = torch.cat([p.index_select(0, chunk) for p in parts], 1).to(dtype)
        sim = similarity(f, qd).double()
        sims.append(sim)
        ranks.append(rank(sim, table.index_select(0, family.index_select(0, chunk).long())))
    if len(ranks) == 1:
        return ranks[0], sims[0]
    return torch.cat(ranks), torch.cat(sims)


def approx_ranks(
    parts: Sequence[torch.Tensor],
    query: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    excluded: int | None = None,
    threads: int = 1,
    distances: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float]:
    """Float32 ranks ``1/(1 + √Σ(x − q)²) + table[family]`` of all ``n`` rows, in one read of
    ``parts``, and ``dq``, the distance between ``query`` and the query the pass used
    (``query`` rounded to each part's working precision; 0 for a query taken from the data).

    Rows of family ``excluded`` get ``-inf`` (their stored values may be NaN). ``table`` is
    float32, indexed by family. Every row's error is at most :func:`rank_error` (plus the
    effect of ``dq``); :func:`left_out_bound` is the per-boundary form of that bound.
    ``threads`` workers pull row chunks of the compiled CPU pass. ``distances``, a float32
    ``[n]`` tensor, receives each row's float32 distance (what :func:`anchored_topk` reads);
    it is the only argument written. The pass is :func:`~cogrun.replay.topk_kernels.pass_ranks`.

    Examples:
        >>> parts = [torch.tensor([[0.0, 0.0], [3.0, 4.0]])]
        >>> q, fam = torch.zeros(2, dtype=torch.float64), torch.tensor([0, 1], dtype=torch.int32)
        >>> approx, dq = approx_ranks(parts, q, fam, torch.tensor([0.0, 1.0]))
        >>> approx.tolist(), dq
        ([1.0, 1.1666666269302368], 0.0)
    """
    table = table.to(torch.float32)
    pieces, start, dq2 = [], 0, 0.0
    for p in parts:
        d = p.shape[1]
        work = torch.float64 if p.dtype == torch.float64 else torch.float32
        q = query[start:start + d]
        qw = q.to(work)
        dq2 += float(torch.linalg.vector_norm(q.double() - qw.double())) ** 2
        pieces.append((p, qw.to(p.device)))
        start += d
    return pass_ranks(pieces, family, table, excluded, threads, distances), math.sqrt(dq2)


def row_distances(parts: Sequence[torch.Tensor], query: torch.Tensor) -> torch.Tensor:
    """The float32 distance of every row to ``query``, as :func:`approx_ranks` computes it
    (its ``distances``): the rows that :func:`anchored_topk` needs for items written after
    the pass.

    Examples:
        >>> row_distances([torch.tensor([[0.0, 0.0], [3.0, 4.0]])], torch.zeros(2).double())
        tensor([0., 5.])
    """
    n, device = parts[0].shape[0], parts[0].device
    out = torch.empty(n, dtype=torch.float32, device=device)
    approx_ranks(parts, query, torch.zeros(n, dtype=torch.int32, device=device),
                 torch.zeros(1, device=device), distances=out)
    return out


def certified_topk(
    parts: Sequence[torch.Tensor],
    query: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    k: int,
    *,
    n_valid: int | None = None,
    excluded: int | None = None,
    max_candidates: int | None = None,
    threads: int = 1,
    approx: tuple[torch.Tensor, float] | None = None,
    distances: torch.Tensor | None = None,
) -> TopK:
    """The top-``k`` rows by ``rank = 1/(1 + ‖x − q‖) + table[family]`` (eq. 5).

    Args:
        parts: ``[n, d_p]`` features per instance key.
        query: the ``[Σ d_p]`` query, float64.
        family: ``[n]`` int32 family per row.
        table: float64 activation per family (``-inf`` for ``excluded``).
        k: how many rows to return (``≤ n_valid``).

    Keyword Args:
        n_valid: rows not in family ``excluded`` (default: all).
        excluded: a family id whose rows are never returned.
        max_candidates: the most rows ranked in float64 (default ``8·(k + 16)``).
        threads: workers of the compiled pass.
        approx: the result of :func:`approx_ranks`, when the caller already has it.
        distances: receives the pass's float32 distances (see :func:`anchored_topk`).

    Returns:
        :class:`TopK`; see the module docstring for what ``slack`` guarantees.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> parts = [torch.randn(5000, 6, generator=g), torch.randn(5000, 1, generator=g)]
        >>> fam = torch.zeros(5000, dtype=torch.int32)
        >>> q = torch.cat([p[0] for p in parts]).double()
        >>> top = certified_topk(parts, q, fam, torch.zeros(1, dtype=torch.float64), 10)
        >>> top.index[0].item(), top.slack, top.candidates < 5000
        (0, 0.0, True)
    """
    n = family.numel()
    n_valid = n if n_valid is None else n_valid
    dim = sum(p.shape[1] for p in parts)
    rho = relative_sqdist_error(dim, len(parts))
    table32 = table.to(torch.float32)
    values = table32.tolist()
    scores, dq = approx if approx is not None else approx_ranks(
        parts, query, family, table32, excluded, threads, distances)
    cap = max(k, 8 * (k + 16) if max_candidates is None else max_candidates)
    m = min(n_valid, k + max(16, k // 8))
    while True:
        top_approx, cand = top_candidates(scores, m)
        rank, sim = exact_ranks(parts, cand, query, family, table)
        top = rank.topk(k)
        slack = 0.0
        if m < n_valid:
            bound = left_out_bound(float(top_approx[-1]), values, rho, dq)
            slack = max(0.0, bound - float(top.values[-1]))
        if slack == 0.0 or m >= min(n_valid, cap):
            break
        m = min(n_valid, cap)
    sel = top.indices
    return TopK(cand[sel], top.values, sim[sel], m, slack)


def anchored_topk(
    parts: Sequence[torch.Tensor],
    query: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    k: int,
    anchor: torch.Tensor,
    anchor_query: torch.Tensor,
    *,
    anchor_dq: float = 0.0,
    n_valid: int | None = None,
    excluded: int | None = None,
    max_candidates: int | None = None,
) -> TopK | None:
    """The top-``k`` of :func:`certified_topk` from the float32 distances ``anchor`` of every
    row to an earlier query ``anchor_query`` (:func:`approx_ranks`'s ``distances``), without
    reading the features of most rows; ``None`` when that cannot certify a top-K within
    ``max_candidates`` rows (then run the full pass).

    By the triangle inequality a row's distance to ``query`` is at least its distance to the
    anchor less ``δ = ‖query − anchor_query‖``; with the float32 error of ``anchor`` (relative,
    :func:`relative_sqdist_error`) and ``anchor_dq`` (the anchor query's rounding) that gives
    an upper bound on every row's rank from 8 bytes a row (its anchor distance and family)
    instead of the 4·D of its features. The rows of highest bound are ranked in float64; the
    top-K is certified when its ``k``-th rank clears the bound of every row left out; if not,
    the rows whose bound reaches the ``k``-th rank found so far are ranked, when they are at
    most ``max_candidates``. A robot's query moves little from one draw to the next, so this is
    the usual case; it returns only certified results (``slack == 0``).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> walk = torch.randn(20_000, 4, generator=g).mul_(0.05).cumsum(0)  # a slow drive
        >>> parts, fam = [walk], torch.zeros(20_000, dtype=torch.int32)
        >>> table = torch.zeros(1, dtype=torch.float64)
        >>> old_q, new_q = walk[-2].double(), walk[-1].double()
        >>> anchor = torch.empty(20_000)
        >>> _ = approx_ranks(parts, old_q, fam, table.float(), distances=anchor)
        >>> fast = anchored_topk(parts, new_q, fam, table, 16, anchor, old_q)
        >>> full = certified_topk(parts, new_q, fam, table, 16)
        >>> torch.equal(fast.index.sort().values, full.index.sort().values), fast.candidates < 500
        (True, True)
    """
    n = family.numel()
    n_valid = n if n_valid is None else n_valid
    dim = sum(p.shape[1] for p in parts)
    rho = relative_sqdist_error(dim, len(parts))
    table32 = table.to(torch.float32)
    values = [v for v in table32.tolist() if math.isfinite(v)]
    table_max = max((abs(v) for v in values), default=0.0)
    # d_exact ≥ d̃_a·(1 − ρ) − dq_a − δ; the float32 product, difference, sum and reciprocal
    # each round once (u relative): the margin below covers them and the table's rounding.
    delta = float(torch.linalg.vector_norm(query.double() - anchor_query.double()))
    scale = 1.0 - rho - 4 * _U32
    shift = (anchor_dq + delta) * (1 + 4 * _U32) + 1e-30
    bound = upper_ranks(anchor[:n], family, table32, scale, shift, excluded)
    cap = min(n_valid, max(k, 8 * (k + 16) if max_candidates is None else max_candidates))
    m = min(n_valid, k + max(16, k // 8))
    threshold = None
    while True:
        top_bound, cand = top_candidates(bound, m)
        rank, sim = exact_ranks(parts, cand, query, family, table)
        top = rank.topk(k)
        kth = float(top.values[-1])
        if m >= n_valid:
            break
        if threshold is not None:  # every row left out has a bound below the first k-th rank
            if kth >= threshold:
                break
            return None  # (cannot happen: the candidates grew)
        margin = 8 * _U32 * (abs(kth) + table_max + 2.0)
        if kth >= float(top_bound[-1]) + margin:
            break
        # every row that could still beat the k-th rank found so far; if they fit, rank them
        threshold = kth - margin
        m = int((bound >= threshold).sum())
        if m > cap:
            return None
    sel = top.indices
    return TopK(cand[sel], top.values, sim[sel], m, 0.0)


@contextlib.contextmanager
def single_intra_op_thread() -> Iterator[None]:
    """Runs the block's torch ops on one intra-op thread, then restores the setting.

    ``torch.set_num_threads`` sets OpenMP's thread count for the calling thread (the one that
    opens the parallel regions), so other threads keep theirs.

    Examples:
        >>> before = torch.get_num_threads()
        >>> with single_intra_op_thread():
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == before
        True
    """
    before = torch.get_num_threads()
    if before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
