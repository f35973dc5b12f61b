"""Keeps the per-family activation table ``log Σ Δ^(−λ)`` (eq. 10) current without a full pass.

Every write ages every stored instance by one step, so the table of
:func:`cogrun.replay.memory.family_activation` changes at each write and costs a pass over the
whole buffer. :class:`ActivationTracker` splits a family's members at a reference time ``t0``:

* the *recent* ones (age ``≤ R`` at ``t0``, and everything written since) are summed exactly at
  each draw: a few thousand items;
* the *old* ones (age ``a > R`` at ``t0``) are summed through ``J`` moments
  ``M_j = Σ a^(−λ−j)`` and the binomial series
  ``Σ (a + d)^(−λ) = Σ_j C(−λ, j) d^j M_j``, exact to ``tol`` relative while the shift ``d``
  since ``t0`` stays below ``d_max = R · (tol / |C(−λ, J)|)^(1/J)``.

Overwritten old members are subtracted from the moments when they are overwritten. When ``d``
exceeds ``d_max`` (or anything unusual happens) the next draw recomputes everything; the
amortised cost per draw is ``O(R + N / d_max)`` instead of ``O(N)``.

The ages, the exact sums and the full tables are :func:`~cogrun.replay.memory.age`,
:func:`~cogrun.replay.memory.family_decay_sums` and
:func:`~cogrun.replay.memory.family_activation`; the moments and their series are this
module's own.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from cogrun.replay.memory import _POW_SAFE, age, family_activation, family_decay_sums

__all__ = ["ActivationTracker", "binomial_coefficients"]


def binomial_coefficients(decay: float, terms: int) -> list[float]:
    """``C(−λ, j)`` for ``j = 0 .. terms − 1``: ``(1 + x)^(−λ) = Σ_j C(−λ, j) x^j``.

    Examples:
        >>> binomial_coefficients(1.0, 4)
        [1.0, -1.0, 1.0, -1.0]
    """
    out, c = [], 1.0
    for j in range(terms):
        out.append(c)
        c *= (-decay - j) / (j + 1)
    return out


class ActivationTracker:
    """Per-family ``log Σ_k Δ_k^(−λ)`` for a buffer that is written one step at a time.

    Args:
        num_families: ``F``; tables have ``F + 1`` entries.
        decay: ``λ > 0``.
        window: ``R``, the age beyond which members are summed through moments.
        terms: ``J``, the number of moments.
        tol: relative truncation error allowed for the series.
        min_items: below this many stored items every table is computed in full.

    Examples:
        >>> import torch
        >>> from cogrun.replay.memory import age, family_activation
        >>> tr = ActivationTracker(3, 0.5, window=8, min_items=0)
        >>> fam = torch.randint(0, 4, (100,), generator=torch.Generator().manual_seed(0))
        >>> steps = torch.arange(100)
        >>> t0 = tr.table(fam, steps, now=99)          # full pass: the base
        >>> t1 = tr.table(fam, steps, now=100)         # one write later (to another buffer)
        >>> full = family_activation(fam, age(steps, 100), 3, 0.5)
        >>> bool(torch.allclose(t1, full, rtol=1e-12))
        True
    """

    def __init__(
        self,
        num_families: int,
        decay: float,
        *,
        window: int = 4096,
        terms: int = 8,
        tol: float = 1e-12,
        min_items: int = 1 << 16,
    ) -> None:
        self.num_families = num_families
        self.decay = decay
        self.window = window
        self.terms = terms
        self.min_items = min_items
        self._coef = binomial_coefficients(decay, terms + 1)
        self.max_shift = int(window * (tol / abs(self._coef[terms])) ** (1.0 / terms))
        self.full_passes = 0  # diagnostics
        self.reset()

    def reset(self) -> None:
        """Forgets the base: the next table is computed in full."""
        self._now0: int | None = None
        self._moments: torch.Tensor | None = None  # [J, F + 1] float64
        self._old_count: torch.Tensor | None = None  # [F + 1] int64
        self._recent0: torch.Tensor | None = None  # slots of age <= R at t0
        self._touched: list[torch.Tensor] = []
        self._removed: list[tuple[torch.Tensor, torch.Tensor]] = []

    @property
    def base_step(self) -> int | None:
        """The step ``t0`` of the last full pass (``None`` before it)."""
        return self._now0

    def touch(self, index: torch.Tensor, write_step: torch.Tensor, family: torch.Tensor) -> None:
        """Records slots about to be rewritten, with their write step and family before.

        Slots whose family is not a family id (never written, or already touched since the
        last featurisation) are summed exactly and need no correction of the moments."""
        if self._now0 is None:
            return
        self._touched.append(index)
        self._removed.append((write_step, family))

    def table(
        self, family: torch.Tensor, write_step: torch.Tensor, now: int, all_valid: bool = False
    ) -> torch.Tensor:
        """The float64 ``[F + 1]`` table at time ``now`` over the slots of ``family`` whose id
        is a family (``0 .. F``); other ids are ignored (``all_valid`` says there are none).
        ``-inf`` for an empty family."""
        n = family.numel()
        if (
            n < self.min_items
            or self.max_shift < 1
            or self.decay * math.log(max(now + 1, 2)) >= _POW_SAFE / 2
        ):
            self.reset()
            return self._full_table(family, write_step, now, all_valid)
        if self._now0 is None or not 0 <= now - self._now0 <= self.max_shift:
            self._rebase(family, write_step, now)
        return self._incremental(family, write_step, now)

    # ------------------------------------------------------------------ internals
    def _valid(self, family: torch.Tensor) -> torch.Tensor:
        return (family >= 0) & (family <= self.num_families)

    def _full_table(self, family, write_step, now, all_valid=False):
        fam, ws = family, write_step
        if not all_valid:
            valid = self._valid(family)
            if not bool(valid.all()):
                fam, ws = fam[valid], ws[valid]
        # ages are at most now + 1: no reduction needed to pick the summation route
        return family_activation(fam, age(ws, now), self.num_families, self.decay,
                                 max_age=now + 1)

    def _rebase(self, family, write_step, now):
        self.full_passes += 1
        size = self.num_families + 1
        ages = age(write_step, now)
        valid = self._valid(family)
        old = valid & (ages > self.window)
        fam_old = family[old]
        x = ages[old].to(torch.float64)
        inv = x.reciprocal()
        term = x.pow_(-self.decay)
        moments = torch.zeros(self.terms, size, dtype=torch.float64, device=family.device)
        for j in range(self.terms):
            moments[j].index_add_(0, fam_old, term)
            if j + 1 < self.terms:
                term = term * inv
        self._moments = moments
        self._old_count = torch.bincount(fam_old.long(), minlength=size)[:size]
        self._recent0 = (valid & ~old).nonzero().reshape(-1)
        self._now0 = now
        self._touched, self._removed = [], []

    def _incremental(self, family, write_step, now):
        self._apply_removals()
        d = float(now - self._now0)
        weights = torch.tensor([c * d**j for j, c in enumerate(self._coef[: self.terms])],
                               dtype=torch.float64, device=family.device)
        old = weights @ self._moments
        old = torch.where(self._old_count > 0, old.clamp_min(0), torch.zeros_like(old))
        idx = torch.cat([self._recent0, *self._touched]).unique() if self._touched \
            else self._recent0
        fam = family[idx]
        ws = write_step[idx]
        valid = self._valid(fam)
        fam, ws = fam[valid], ws[valid]
        recent = family_decay_sums(fam, age(ws, now), self.num_families, self.decay)
        return (old + recent).log_()

    def _apply_removals(self):
        if not self._removed:
            return
        ws = torch.cat([w for w, _ in self._removed])
        fam = torch.cat([f for _, f in self._removed])
        self._removed = []
        ages = age(ws, self._now0)
        gone = self._valid(fam) & (ws >= 0) & (ages > self.window)
        if not bool(gone.any()):
            return
        fam = fam[gone]
        x = ages[gone].to(torch.float64)
        inv = x.reciprocal()
        term = x.pow_(-self.decay)
        for j in range(self.terms):
            self._moments[j].index_add_(0, fam, term, alpha=-1.0)
            if j + 1 < self.terms:
                term = term * inv
        self._old_count -= torch.bincount(fam.long(), minlength=self.num_families + 1)[
            : self.num_families + 1
        ]

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        return {
            "now0": self._now0,
            "moments": self._moments,
            "old_count": self._old_count,
            "recent0": self._recent0,
            "touched": list(self._touched),
            "removed": list(self._removed),
            "full_passes": self.full_passes,
        }

    def load_state_dict(self, state: dict[str, Any], device: torch.device) -> None:
        def to(t):
            return None if t is None else t.to(device)

        self._now0 = state["now0"]
        self._moments = to(state["moments"])
        self._old_count = to(state["old_count"])
        self._recent0 = to(state["recent0"])
        self._touched = [to(t) for t in state["touched"]]
        self._removed = [(to(w), to(f)) for w, f in state["removed"]]
        self.full_passes = state["full_passes"]
