"""The passes of :mod:`cogrun.replay.topk` over every stored row: compiled on the CPU, torch ops
elsewhere.

Each function takes its inputs and returns its result as a new tensor. The one argument
written is ``distances``, an optional float32 ``[n]`` output buffer (torch's ``out=`` idiom)
that receives each row's float32 distance to the query (what
:func:`~cogrun.replay.topk.anchored_topk` reads). A pass takes the query as *pieces*: one
``(x, q)`` pair per instance key, the stored ``[n, d]`` features and the query's ``[d]`` slice
in the pass's working precision.

On the CPU, float32 data go through numba kernels over row chunks that ``threads`` workers pull
when they are free (a core taken by another process slows the pass to the remaining workers'
pace instead of stalling a barrier). CUDA tensors, half or float64 data and a missing numba
take the same formulas in torch ops, in chunks. The compiled kernels compute eq. 5 in float32
inline (numba cannot call torch); the torch form calls :mod:`cogrun.replay.memory`, and the
two are tested against each other within :func:`~cogrun.replay.topk.rank_error`.

Module-level caches: the compiled kernels (:mod:`cogrun.replay.topk_numba`, imported on first
use; numba caches them on disk) and the worker pool (rebuilt when the worker count changes).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from types import ModuleType

import torch

from cogrun.replay.memory import rank, similarity_from_distance

__all__ = ["at_least", "compiled_pass", "pass_ranks", "torch_pass", "upper_ranks"]

_TORCH_CHUNK = 1 << 14  # rows per chunk of the torch pass (its temporaries stay in cache)
_KERNEL_CHUNK = 1 << 15  # rows per task of the compiled pass
_GROUP = 4  # parts per call of the compiled kernel

Pieces = Sequence[tuple[torch.Tensor, torch.Tensor]]


def pass_ranks(
    pieces: Pieces,
    family: torch.Tensor,
    table: torch.Tensor,
    excluded: int | None = None,
    threads: int = 1,
    distances: torch.Tensor | None = None,
) -> torch.Tensor:
    """The float32 ranks ``1/(1 + √Σ(x − q)²) + table[family]`` (eq. 5) of all rows: the
    compiled pass where it applies (CPU, float32 data, numba present), else the torch one.

    Rows of family ``excluded`` get ``-inf``; ``table`` is float32, indexed by family.

    Examples:
        >>> x = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
        >>> fam = torch.tensor([0, 1], dtype=torch.int32)
        >>> pass_ranks([(x, torch.zeros(2))], fam, torch.tensor([0.0, 1.0])).tolist()
        [1.0, 1.1666666269302368]
    """
    on_cpu = family.device.type == "cpu"
    if on_cpu and _kernels() is not None and all(p.dtype == torch.float32 for p, _ in pieces):
        return compiled_pass(pieces, family, table, excluded, threads, distances)
    return torch_pass(pieces, family, table, excluded, distances)


def torch_pass(
    pieces: Pieces,
    family: torch.Tensor,
    table: torch.Tensor,
    excluded: int | None = None,
    distances: torch.Tensor | None = None,
) -> torch.Tensor:
    """:func:`pass_ranks` in torch ops, in chunks (CUDA, float64 or half data, or no numba).

    Examples:
        >>> x = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
        >>> fam = torch.tensor([0, 1], dtype=torch.int32)
        >>> torch_pass([(x, torch.zeros(2))], fam, torch.tensor([0.0, 1.0]), excluded=0).tolist()
        [-inf, 1.1666666269302368]
    """
    n = family.numel()
    out = torch.empty(n, dtype=torch.float32, device=family.device)
    for a in range(0, n, _TORCH_CHUNK):
        b = min(n, a + _TORCH_CHUNK)
        d2 = None
        for p, q in pieces:
            diff = p[a:b].to(q.dtype) - q  # half -> float32 is exact
            term = diff.mul_(diff).sum(1).to(torch.float32)
            d2 = term if d2 is None else d2.add_(term)
        d = d2.sqrt_()
        if distances is not None:
            distances[a:b] = d
        out[a:b] = rank(similarity_from_distance(d), table.index_select(0, family[a:b].long()))
    if excluded is not None:
        out.masked_fill_(family == excluded, -math.inf)
    return out


def compiled_pass(
    pieces: Pieces,
    family: torch.Tensor,
    table: torch.Tensor,
    excluded: int | None = None,
    threads: int = 1,
    distances: torch.Tensor | None = None,
) -> torch.Tensor:
    """:func:`pass_ranks` as numba kernels over row chunks (CPU, float32); ``threads`` workers
    pull the chunks, and the result is the same for any number of them.

    Examples:
        >>> x = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
        >>> fam = torch.tensor([0, 1], dtype=torch.int32)
        >>> compiled_pass([(x, torch.zeros(2))], fam, torch.tensor([0.0, 1.0])).tolist()
        [1.0, 1.1666666269302368]
    """
    kernel = _kernels()
    if kernel is None:  # pragma: no cover - numba is a dependency
        raise RuntimeError("the compiled pass needs numba; use torch_pass")
    n = family.numel()
    out = torch.empty(n, dtype=torch.float32, device=family.device)
    np_parts = [(p.detach().numpy(), q.numpy()) for p, q in pieces]
    fam = family.numpy()
    tab = table.numpy()
    excl = -1 if excluded is None else int(excluded)
    out_np = out.numpy()
    groups = [np_parts[i:i + _GROUP] for i in range(0, len(np_parts), _GROUP)]
    acc = None if len(groups) == 1 else torch.zeros(n, dtype=torch.float32).numpy()
    empty = kernel.empty
    dist = empty[1] if distances is None else distances.numpy()

    def run(a: int, b: int) -> None:
        for g, group in enumerate(groups):
            args = []
            for x, q in group + [empty] * (_GROUP - len(group)):
                args += [x, q]
            if g < len(groups) - 1:
                kernel.sq_rows(acc, a, b, *args)
            else:
                base = acc if acc is not None else empty[1]
                kernel.rank_rows(out_np, a, b, base, acc is not None, *args, fam, tab, excl,
                                 dist, distances is not None)

    threads = max(1, int(threads))
    if threads == 1 or n < 2 * _KERNEL_CHUNK:
        run(0, n)
        return out
    pool = _pool(threads)
    tasks = [pool.submit(run, a, min(n, a + _KERNEL_CHUNK)) for a in range(0, n, _KERNEL_CHUNK)]
    for t in tasks:
        t.result()
    return out


def upper_ranks(
    distances: torch.Tensor,
    family: torch.Tensor,
    table: torch.Tensor,
    scale: float,
    shift: float,
    excluded: int | None = None,
) -> torch.Tensor:
    """Float32 ``1/(1 + max(0, scale·d − shift)) + table[family]`` (eq. 5) of every row from its
    distance ``d`` to an earlier query: with ``scale`` and ``shift`` from the triangle
    inequality, an upper bound on its rank (:func:`~cogrun.replay.topk.anchored_topk`). Rows
    of family ``excluded`` get ``-inf``.

    Examples:
        >>> fam = torch.zeros(2, dtype=torch.int32)
        >>> upper_ranks(torch.tensor([1.0, 5.0]), fam, torch.zeros(1), 1.0, 2.0).tolist()
        [1.0, 0.25]
    """
    kernel = _kernels() if family.device.type == "cpu" else None
    if kernel is not None:
        bound = torch.empty(family.numel(), dtype=torch.float32)
        kernel.upper_ranks(bound.numpy(), distances.numpy(), family.numpy(), table.numpy(),
                           scale, shift, -1 if excluded is None else int(excluded))
        return bound
    low = distances.mul(scale).sub_(shift).clamp_min_(0)
    bound = rank(similarity_from_distance(low), table.index_select(0, family.long()))
    if excluded is not None:
        bound.masked_fill_(family == excluded, -math.inf)
    return bound


def at_least(x: torch.Tensor, threshold: torch.Tensor) -> torch.Tensor:
    """The ascending indices of the elements of a 1-d ``x`` at or above ``threshold`` (one
    compiled scan for float32 on the CPU: no intra-op threads to stall).

    Examples:
        >>> at_least(torch.tensor([3.0, 1.0, 2.0, 5.0]), torch.tensor(2.0)).tolist()
        [0, 2, 3]
    """
    kernel = _kernels() if x.device.type == "cpu" and x.dtype == torch.float32 else None
    if kernel is None:
        return (x >= threshold).nonzero().reshape(-1)
    out = torch.empty(x.numel(), dtype=torch.int64)
    return out[:kernel.at_least(x.numpy(), float(threshold), out.numpy())]


_POOL: tuple[int, ThreadPoolExecutor] | None = None
_POOL_LOCK = threading.Lock()


def _pool(threads: int) -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL[0] != threads:
            if _POOL is not None:
                _POOL[1].shutdown(wait=False)
            _POOL = (threads, ThreadPoolExecutor(threads, thread_name_prefix="cogrun-topk"))
        return _POOL[1]


_KERNELS: ModuleType | bool | None = False  # False: not built yet; None: numba unavailable
_KERNELS_LOCK = threading.Lock()


def _kernels() -> ModuleType | None:
    global _KERNELS
    if _KERNELS is False:
        with _KERNELS_LOCK:
            if _KERNELS is False:
                try:
                    from cogrun.replay import topk_numba
                except ImportError:  # pragma: no cover - numba is a dependency
                    _KERNELS = None
                else:
                    _KERNELS = topk_numba
    return _KERNELS
