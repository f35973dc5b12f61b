"""The compiled kernels of :mod:`cogrun.replay.topk_kernels` (numba, float32, CPU).

Imported on first use (importing numba costs about 0.3 s). The kernels are module-level
functions, so numba's on-disk cache (``cache=True``) finds them again in the next process: a
kernel defined inside a function (a closure over other kernels) got a new cache key in every
process, was compiled again each time (about 1 s) and added a file to ``__pycache__``.
``tests/replay/test_topk_kernels.py`` checks that a second process loads every kernel from
the cache.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["at_least", "empty", "rank_rows", "sq_rows", "upper_ranks"]

_FAST = {"reassoc", "contract", "nsz"}  # any summation order: the bound allows it
_jit = numba.njit(fastmath=_FAST, boundscheck=False, nogil=True, cache=True)
_inline = numba.njit(fastmath=_FAST, boundscheck=False, nogil=True, cache=True, inline="always")

# a zero-width part that pads a group to four (its loops never run)
empty = (np.empty((0, 0), np.float32), np.empty(0, np.float32))


@_inline
def _part_sq(i, x, q):  # pragma: no cover - compiled
    """``Σ_j (x[i, j] − q[j])²`` of one part (vectorised over ``j``)."""
    s = np.float32(0.0)
    for j in range(x.shape[1]):
        t = x[i, j] - q[j]
        s += t * t
    return s


@_inline
def _row_sq(i, x0, q0, x1, q1, x2, q2, x3, q3):  # pragma: no cover - compiled
    """``Σ (x − q)²`` of row ``i`` over four parts (each summed on its own)."""
    return (_part_sq(i, x0, q0) + _part_sq(i, x1, q1)) + (
        _part_sq(i, x2, q2) + _part_sq(i, x3, q3))


@_jit
def sq_rows(acc, a, b, x0, q0, x1, q1, x2, q2, x3, q3):  # pragma: no cover - compiled
    """Adds each row's ``Σ (x − q)²`` over four parts to ``acc[a:b]``."""
    for i in range(a, b):
        acc[i] += _row_sq(i, x0, q0, x1, q1, x2, q2, x3, q3)


@_jit
def rank_rows(out, a, b, base, use_base, x0, q0, x1, q1, x2, q2, x3, q3,
              family, table, excluded, dist, keep_dist):  # pragma: no cover - compiled
    """``out[a:b]``: each row's rank ``1/(1 + d) + table[family]`` (eq. 5), ``-inf`` for the
    family ``excluded``; ``d`` over four parts plus ``base`` (the parts summed before)."""
    for i in range(a, b):
        f = family[i]
        if f == excluded:
            out[i] = -np.inf
            continue
        s = _row_sq(i, x0, q0, x1, q1, x2, q2, x3, q3)
        if use_base:
            s += base[i]
        d = np.sqrt(s)
        if keep_dist:
            dist[i] = d
        out[i] = np.float32(1.0) / (np.float32(1.0) + d) + table[f]


@_jit
def upper_ranks(out, dist, family, table, scale, shift, excluded):  # pragma: no cover
    """``out``: each row's rank bound ``1/(1 + max(0, scale·d − shift)) + table[family]``."""
    for i in range(out.shape[0]):
        f = family[i]
        if f == excluded:
            out[i] = -np.inf
            continue
        low = dist[i] * scale - shift
        if low < 0:
            low = np.float32(0.0)
        out[i] = np.float32(1.0) / (np.float32(1.0) + low) + table[f]


@_jit
def at_least(x, threshold, out):  # pragma: no cover - compiled
    """Writes the indices of ``x``'s elements at or above ``threshold`` to ``out``; returns
    how many."""
    count = 0
    for i in range(x.shape[0]):
        if x[i] >= threshold:
            out[count] = i
            count += 1
    return count
