"""The safety set of eq. 1: ``lower ≤ C·y ≤ upper`` on a safety state ``y`` (±inf allowed).

Examples:
    >>> import torch
    >>> S = SafetySet(torch.eye(2), [-1.0, -2.0], [1.0, 2.0], names=["x", "v"])
    >>> S.violated(torch.tensor([1.5, 0.0]))
    ['x']
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["ArrayLike", "SafetySet"]

ArrayLike = np.ndarray | torch.Tensor | Sequence


def _as_float64(value: ArrayLike, name: str) -> torch.Tensor:
    try:
        t = torch.as_tensor(np.asarray(value, dtype=np.float64) if not isinstance(
            value, torch.Tensor) else value, dtype=torch.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be numeric (array, tensor or list): {err}") from err
    if torch.isnan(t).any():
        raise ValueError(f"{name} contains NaN")
    return t


class SafetySet:
    """``S = {y : lower ≤ C·y ≤ upper}`` (eq. 1, with asymmetric bounds).

    Args:
        C: ``[p, n]`` matrix of the ``p`` safety conditions on the ``n``-dim safety state.
        lower, upper: ``[p]`` bounds; ``-inf`` / ``inf`` for one-sided conditions.
        names: optional names of the ``p`` conditions (used in messages and reports).

    ``C``, ``lower`` and ``upper`` may be numpy arrays, torch tensors or lists; they are kept as
    float64 tensors. Every method takes a batch ``y`` of shape ``[..., n]``. The bounds may be
    infinite, the safety state may not: a non-finite entry makes ``C·y`` undefined and the
    state counts as outside (report a sensor's maximum range, not inf).

    Examples:
        >>> S = SafetySet([[1.0, 0.0]], [1.2], [float("inf")], names=["d_min"])
        >>> S.margin(torch.tensor([[2.0, 0.0], [1.0, 0.0]])).tolist()
        [0.8, -0.19999999999999996]
    """

    def __init__(
        self,
        C: ArrayLike,
        lower: ArrayLike,
        upper: ArrayLike,
        names: Sequence[str] | None = None,
    ) -> None:
        C = _as_float64(C, "C")
        if C.ndim == 1:
            C = C.reshape(1, -1)
        if C.ndim != 2 or C.shape[0] == 0 or C.shape[1] == 0:
            raise ValueError(f"C must be a non-empty [p, n] matrix, got shape {list(C.shape)}")
        if not torch.isfinite(C).all():
            raise ValueError("C must be finite")
        p = C.shape[0]
        lower = _as_float64(lower, "lower").reshape(-1)
        upper = _as_float64(upper, "upper").reshape(-1)
        for name, b in (("lower", lower), ("upper", upper)):
            if b.numel() != p:
                raise ValueError(f"{name} has {b.numel()} entries but C has {p} rows")
        bad = (lower > upper).nonzero().reshape(-1).tolist()
        if bad:
            raise ValueError(f"lower > upper for rows {bad}")
        if (lower == math.inf).any() or (upper == -math.inf).any():
            raise ValueError("a lower bound of +inf or an upper bound of -inf makes S empty")
        if names is not None:
            names = list(names)
            if len(names) != p:
                raise ValueError(f"{len(names)} names for {p} conditions")
        self.C, self.lower, self.upper = C, lower, upper
        two = torch.isfinite(lower) & torch.isfinite(upper)
        half = torch.where(two, (upper - lower) / 2, torch.ones_like(lower))
        self._half = torch.where(half > 0, half, torch.ones_like(half))  # normalisers
        self.names = names or [f"row{i}" for i in range(p)]
        # plain-float rows for margin_single (one robot per call, no array dispatch): each
        # condition's nonzero (index, coefficient) pairs, its bounds and its normaliser
        self._rows_single = tuple(
            (tuple((j, float(c)) for j, c in enumerate(row.tolist()) if c != 0.0), float(lo),
             float(up), float(h))
            for row, lo, up, h in zip(C, lower.tolist(), upper.tolist(), self._half.tolist(),
                                      strict=True))

    @property
    def state_dim(self) -> int:
        return self.C.shape[1]

    @property
    def num_conditions(self) -> int:
        return self.C.shape[0]

    def _rows(self, y: torch.Tensor) -> torch.Tensor:
        y = torch.as_tensor(y)
        if y.shape[-1] != self.state_dim:
            raise ValueError(
                f"the safety state has {y.shape[-1]} entries, the safety set expects "
                f"{self.state_dim}"
            )
        cy = y.to(torch.float64) @ self.C.to(y.device).T
        # a non-finite entry leaves C·y undefined: NaN on every row (never inside), also where
        # C's column has no zero to turn an inf into NaN
        return torch.where(torch.isfinite(y).all(-1, keepdim=True), cy, torch.nan)

    def contains(self, y: torch.Tensor) -> torch.Tensor:
        """``True`` where ``lower ≤ C·y ≤ upper`` holds for every condition; shape ``[...]``.

        A NaN safety state is never inside.
        """
        cy = self._rows(y)
        lo, up = self.lower.to(cy.device), self.upper.to(cy.device)
        return ((cy >= lo) & (cy <= up)).all(-1)

    def row_margins(self, y: torch.Tensor) -> torch.Tensor:
        """Per condition, the signed distance to its nearest violated-or-not bound, normalised by
        the half-width for two-sided rows (1 at the centre, 0 on the boundary) and in the
        condition's own units for one-sided rows; negative outside. Shape ``[..., p]``."""
        cy = self._rows(y)
        lo, up, half = (t.to(cy.device) for t in (self.lower, self.upper, self._half))
        # An infinite bound gives an infinite distance to it; fmin keeps that when the state is
        # infinite too (inf − inf is NaN), and NaN only where the state itself is NaN.
        return torch.fmin(cy - lo, up - cy) / half

    def margin(self, y: torch.Tensor) -> torch.Tensor:
        """The smallest :meth:`row_margins` entry: ``> 0`` strictly inside, ``< 0`` outside."""
        return self.row_margins(y).min(-1).values

    def margin_single(self, y: np.ndarray | Sequence[float]) -> float:
        """:meth:`margin` of one safety state given as a numpy vector or a sequence (a Python
        float; NaN for a NaN state): the coordinator's per-sub-step check for a single robot,
        in plain floats (a handful of numpy calls on a 4-vector cost several times more)."""
        values = y.tolist() if isinstance(y, np.ndarray) else [float(v) for v in y]
        if len(values) != self.state_dim:
            raise ValueError(f"the safety state has {len(values)} entries, the safety set "
                             f"expects {self.state_dim}")
        if not all(map(math.isfinite, values)):  # C·y undefined: never inside
            return math.nan
        margin = math.inf
        for terms, lo, up, half in self._rows_single:
            cy = 0.0
            for j, c in terms:
                cy += c * values[j]
            if cy != cy:  # NaN: never inside
                return math.nan
            # as torch.fmin in row_margins: a NaN side (inf − inf) gives way to the other
            below, above = cy - lo, up - cy
            row = above if below != below else below if above != above else min(below, above)
            margin = min(margin, row / half)
        return margin

    def violated(self, y: torch.Tensor) -> list[str]:
        """Names of the conditions a single safety state violates."""
        m = self.row_margins(torch.as_tensor(y).reshape(-1))
        return [self.names[i] for i in (m < 0).nonzero().reshape(-1).tolist()]

    def __repr__(self) -> str:
        rows = ", ".join(
            f"{lo:g} <= {name} <= {up:g}"
            for name, lo, up in zip(self.names, self.lower.tolist(), self.upper.tolist(),
                                    strict=True)
        )
        return f"SafetySet({rows})"
