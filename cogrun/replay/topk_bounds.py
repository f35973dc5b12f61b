"""The error bounds of the float32 pass of :mod:`cogrun.replay.topk` (eq. 5 in float32).

:func:`relative_sqdist_error` bounds the float32 direct distance ``Σ (x − q)²`` relative to
itself (Higham, Thm 3.1); :func:`rank_error` turns it into a bound on every rank of
:func:`~cogrun.replay.topk.approx_ranks`, and :func:`left_out_bound` into a bound on the exact
rank of any row left below a float32 boundary: the certificate of
:func:`~cogrun.replay.topk.certified_topk`. Pure functions of floats; :mod:`cogrun.replay.topk`
re-exports them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["left_out_bound", "rank_error", "relative_sqdist_error"]

_U32 = 2.0**-24  # unit round-off of float32


def relative_sqdist_error(dim: int, parts: int) -> float:
    """``ρ`` with ``|fl(d²) − d²| ≤ ρ·d²`` for the float32 direct pass over ``dim`` features in
    ``parts`` parts: each term is one rounded subtraction and one rounded square (or fused
    multiply-add), and any order of summing ``dim + parts`` non-negative terms errs by at most
    ``γ_{dim+parts}`` (Higham, Thm 3.1), so ``ρ = γ_{dim+parts+2}``, doubled for safety.

    Examples:
        >>> round(relative_sqdist_error(76, 4) * 1e6, 2)
        9.78
    """
    g = (dim + parts + 2) * _U32
    return 2.0 * g / (1.0 - g)


def rank_error(dim: int, parts: int, table_max: float = 0.0) -> float:
    """An upper bound on ``|approx − rank|`` for every row of :func:`approx_ranks` (from a
    float32 query), whatever the data, and on ``left_out_bound(b) − b``: ``S = 1/(1 + d)``
    moves by at most ``|Δd|/(1 + d)² ≤ (ρ/2)·d/(1 + d)² ≤ ρ/8``, plus the float32 roundings
    of the square root, the sum ``1 + d``, the reciprocal, the activation entry
    (``|FR| ≤ table_max``) and the rank, each allowed twice over.

    Examples:
        >>> round(rank_error(76, 4, table_max=5.0) * 1e6, 1)
        4.3
    """
    rho = relative_sqdist_error(dim, parts)
    return rho / 8 * (1 + 8 * _U32) + 4 * _U32 * (2 * table_max + 3) + 1e-12


def left_out_bound(boundary: float, table: Sequence[float], rho: float, dq: float = 0.0) -> float:
    """An upper bound on the exact rank of any row whose :func:`approx_ranks` value is at most
    ``boundary``. In family ``f`` (activation ``FR_f = table[f]``) such a row's float32
    distance is at least ``D_f = 1/(boundary − FR_f) − 1`` (or 0); its exact distance is at
    least ``D_f / √(1 + ρ)``, less the square root's rounding and ``dq`` (the distance between
    the float64 query and the float32 one the pass used), so its similarity is at most
    ``1/(1 + that)``. Non-finite entries (empty families) are skipped.

    Examples:
        >>> b = left_out_bound(0.5, [0.0, -1.0], rho=1e-5)
        >>> 0.5 < b < 0.5 + 1e-5
        True
    """
    worst = -math.inf
    for f in table:
        if not math.isfinite(f):
            continue
        slack = 4 * _U32 * (abs(boundary) + abs(f) + 1.0)  # S̃'s, FR's and the sum's roundings
        gap = boundary - f
        if gap <= 0:  # only S̃ = 0 fits: an infinitely distant row
            worst = max(worst, boundary + slack)
            continue
        d_approx = 1.0 / gap - 1.0 if gap < 1 else 0.0
        d_exact = max(0.0, d_approx / math.sqrt(1.0 + rho) * (1.0 - 4 * _U32) - dq)
        worst = max(worst, f + 1.0 / (1.0 + d_exact) + slack)
    return worst
