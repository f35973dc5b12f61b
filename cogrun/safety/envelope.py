"""The ellipsoidal envelope ``P`` of a safety set (eq. 14) and the convex programs that give it.

The envelope is the largest ellipsoid ``{y : (y − y₀)ᵀP(y − y₀) ≤ 1}`` inside the set, from the
convex program of the paper in its log-det form: maximise ``log det X`` subject to
``C̄ X C̄ᵀ ⪯ I`` with ``X = P⁻¹`` and ``C̄ = diag(half-widths)⁻¹ C`` (centred, normalised rows).
With the linear model ``y⁺ = A y + B u`` it adds the Phy-DRL / Real-DRL conditions that make
the ellipsoid invariant under ``u = F y`` (Lyapunov decrease by ``α`` and the input bound
``β``), and returns ``F``. Examples are in :mod:`cogrun.safety`.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from cogrun.safety import solved
from cogrun.safety.sets import ArrayLike, SafetySet, _as_float64

__all__ = ["EnvelopeError", "SafetyEnvelope", "safety_envelope"]

_LOG = logging.getLogger(__name__)


class EnvelopeError(RuntimeError):
    """The envelope program is infeasible, unbounded, or the solver failed.

    ``status`` carries the solver's status string.
    """

    def __init__(self, message: str, status: str | None = None) -> None:
        super().__init__(message if status is None else f"{message} (solver status: {status})")
        self.status = status


@dataclass
class SafetyEnvelope:
    """The ellipsoid ``{y : (y − center)ᵀ P (y − center) ≤ 1}`` inside a safety set.

    ``F`` (``[m, n]``) is the gain that keeps it invariant when the envelope was solved with
    dynamics; ``None`` otherwise. ``P`` is positive semi-definite: directions the safety set does
    not constrain get ``P = 0`` there.

    ``one_sided`` (a boolean ``[n]`` mask, optional) marks coordinates bounded on one side only
    (a distance ``d_min ≥ d₀``): beyond the centre they count as the centre, so moving farther
    from the bound never raises the energy (see ``ForestNav.blending_envelope``).
    """

    P: torch.Tensor
    center: torch.Tensor
    F: torch.Tensor | None = None
    alpha: float | None = None
    beta: float | None = None
    solver: str = ""
    status: str = ""
    solve_time_s: float = 0.0
    info: dict = field(default_factory=dict)
    one_sided: torch.Tensor | None = None

    def energy(self, y: torch.Tensor) -> torch.Tensor:
        """``(y − center)ᵀ P (y − center)`` for a batch ``[..., n]`` (``one_sided``
        coordinates above the centre taken at the centre)."""
        y = torch.as_tensor(y)
        d = y.to(torch.float64) - self.center.to(y.device)
        if self.one_sided is not None:
            mask = self.one_sided.to(y.device)
            d = torch.where(mask, d.clamp(max=0.0), d)
        return ((d @ self.P.to(y.device)) * d).sum(-1)

    def eta(self, y: torch.Tensor) -> torch.Tensor:
        """The safety-aware blending weight ``η = min(energy, 1)`` (eq. 13)."""
        return self.energy(y).clamp(max=1.0)

    def contains(self, y: torch.Tensor) -> torch.Tensor:
        return self.energy(y) <= 1.0


def _solve(problem, solvers: Sequence[str]) -> tuple[str, str]:
    """Solves with the first solver that reports an optimum; an inaccurate optimum is kept
    only when no later solver does better (the caller's checks then decide)."""
    import cvxpy as cp

    installed = set(cp.installed_solvers())
    tried, inaccurate = [], None
    for name in solvers:
        if name not in installed:
            tried.append(f"{name}: not installed")
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # cvxpy's "may be inaccurate": judged below
                problem.solve(solver=name)
        except cp.error.SolverError as err:
            tried.append(f"{name}: {err}")
            continue
        tried.append(f"{name}: {problem.status}")
        if problem.status == cp.OPTIMAL:
            return name, problem.status
        if problem.status == cp.OPTIMAL_INACCURATE and inaccurate is None:
            inaccurate = name
    if inaccurate is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem.solve(solver=inaccurate)
        return inaccurate, problem.status
    raise EnvelopeError("the envelope program was not solved", status="; ".join(tried))


# The dynamic programs solved in this process, by their data: an env built again with the same
# model (every cart-pole of a test suite or an experiment) reuses the solution instead of
# solving the same LMIs again (seconds with SCS for a robust, several-vertex gain).
_SOLVED: dict[tuple, tuple] = {}
_SOLVED_MAX = 64


def safety_envelope(
    safety_set: SafetySet,
    *,
    A: ArrayLike | None = None,
    B: ArrayLike | None = None,
    alpha: float = 0.849,
    beta: float = 0.002,
    rows: Sequence[int] | None = None,
    solvers: Sequence[str] = ("CLARABEL", "SCS"),
    tol: float = 1e-6,
    closed_form: bool = True,
    inscribed: str = "lmi",
) -> SafetyEnvelope:
    """The largest ellipsoid inside ``safety_set`` (eq. 14), optionally invariant under the
    linear model ``y⁺ = A y + B u`` with the returned gain ``u = F (y − center)``.

    Args:
        safety_set: the set; the rows the envelope uses need finite bounds on both sides.
        A, B: optional ``[n, n]`` and ``[n, m]`` model, both or neither; or sequences of them,
            the vertices of a polytope of models, for one gain robust to all of them.
        alpha: Lyapunov decrease rate, ``(A + BF)ᵀP(A + BF) ⪯ αP`` (with dynamics).
        beta: input bound, ``[[X, Rᵀ], [R, I/β]] ⪰ 0`` with ``R = F X`` (with dynamics).
        rows: the conditions the envelope is written on (default: all).
        solvers: cvxpy solvers, tried in order (Clarabel, then SCS).
        tol: tolerance of the post-solve checks of the constraints.
        closed_form: without dynamics and with as many independent rows as constrained
            directions, the optimum is ``P = C̄ᵀC̄`` exactly; ``False`` solves the program anyway.
        inscribed: ``"lmi"`` (the paper's ``C̄ X C̄ᵀ ⪯ I``) or ``"rows"`` (each row separately,
            ``c̄ᵢ X c̄ᵢᵀ ≤ 1``: the largest ellipsoid inside the polytope). They agree when the
            rows are independent; with more rows than directions the paper's LMI is more
            conservative.

    Clarabel reports the cart-pole's robust program (four model vertices) solved to
    ``optimal_inaccurate``. Such an optimum is kept only when the post-solve checks pass (the
    ellipsoid inside the set, the Lyapunov decrease at every vertex, to ``tol``): those checks,
    not the solver's status, are what the envelope guarantees. It is logged at INFO on the
    ``cogrun.safety`` logger, never warned; ``envelope.status`` records it.

    With dynamics, the same program (the same rows, models, ``alpha``, ``beta``, solvers and
    tolerance) is solved once per process: a later call returns a copy of that solution, with
    ``info["cached"]`` True (a failed program is never kept, so it fails again).

    Raises:
        ValueError: infinite bounds on a used row, shape mismatches, bad ``alpha``/``beta``.
        EnvelopeError: infeasible or failed solves (with the solver status), or a solution
            that fails the post-solve checks.
    """
    idx = list(range(safety_set.num_conditions)) if rows is None else list(rows)
    C = safety_set.C[idx]
    lo, up = safety_set.lower[idx], safety_set.upper[idx]
    infinite = [safety_set.names[i] for i, a, b in zip(idx, lo.tolist(), up.tolist(),
                                                       strict=True)
                if not (math.isfinite(a) and math.isfinite(b))]
    if infinite:
        raise ValueError(
            f"the envelope needs finite bounds on both sides of every row it uses; "
            f"{infinite} are one-sided (pick rows= or bound them)"
        )
    half = (up - lo) / 2
    if (half <= 0).any():
        raise ValueError("a row with lower == upper leaves no room for an envelope")
    mid = (up + lo) / 2
    n = C.shape[1]
    # The centre y0 solves C·y0 = mid (least squares when C is not square).
    center = torch.linalg.lstsq(C, mid.reshape(-1, 1)).solution.reshape(-1)
    if not torch.allclose(C @ center, mid, atol=1e-9 * (1 + float(mid.abs().max()))):
        raise ValueError("the row centres are inconsistent: no state sits at the middle of "
                         "every used row (the rows' bounds conflict)")
    Cbar = (C / half.reshape(-1, 1)).numpy()
    if inscribed not in ("lmi", "rows"):
        raise ValueError(f"inscribed must be 'lmi' or 'rows', got {inscribed!r}")
    with_dynamics = A is not None or B is not None
    if with_dynamics and (A is None or B is None):
        raise ValueError("pass both A and B, or neither")
    start = time.perf_counter()
    if not with_dynamics:
        P, info, solver, status = _envelope_static(Cbar, solvers, closed_form, inscribed)
        F = None
    else:
        As, Bs = _vertices(A, B, n)
        key = (Cbar.tobytes(), Cbar.shape, tuple(a.tobytes() for a in As),
               tuple(b.tobytes() for b in Bs), Bs[0].shape, float(alpha), float(beta),
               tuple(solvers), float(tol), inscribed)
        if not (0 < alpha <= 1):
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        if not beta > 0:
            raise ValueError(f"beta must be > 0, got {beta}")
        if np.linalg.matrix_rank(Cbar) < n:
            raise ValueError(
                "with dynamics the safety rows must constrain every state direction "
                f"(rank {np.linalg.matrix_rank(Cbar)} < {n})"
            )
        cached = key in _SOLVED
        if not cached:
            stored = solved.load(key)
            if stored is not None and _stored_ok(stored[0], stored[1], Cbar, As, Bs, alpha, tol):
                cached = True
            else:
                stored = _envelope_dynamic(Cbar, As, Bs, alpha, beta, solvers, tol, inscribed)
                solved.store(key, stored)
            if len(_SOLVED) >= _SOLVED_MAX:
                _SOLVED.pop(next(iter(_SOLVED)))
            _SOLVED[key] = stored
        P, F, info, solver, status = _SOLVED[key]
        P, F, info = P.copy(), F.copy(), {**info, "cached": cached}
    elapsed = time.perf_counter() - start
    env = SafetyEnvelope(
        P=torch.as_tensor(P, dtype=torch.float64),
        center=center,
        F=None if F is None else torch.as_tensor(F, dtype=torch.float64),
        alpha=alpha if with_dynamics else None,
        beta=beta if with_dynamics else None,
        solver=solver,
        status=status,
        solve_time_s=elapsed,
        info=info,
    )
    _check_inside(env, torch.as_tensor(Cbar), tol)
    return env


def _inside(Cbar: np.ndarray, X, inscribed: str) -> list:
    """The constraints that keep the ellipsoid of ``X = P⁻¹`` inside the normalised rows."""
    if inscribed == "rows":
        return [Cbar[i] @ X @ Cbar[i] <= 1 for i in range(Cbar.shape[0])]
    sym = Cbar @ X @ Cbar.T
    return [(sym + sym.T) / 2 << np.eye(Cbar.shape[0])]


def _envelope_static(Cbar: np.ndarray, solvers, closed_form: bool, inscribed: str):
    """max log det X s.t. C̄ X C̄ᵀ ⪯ I, on the subspace the rows constrain."""
    import cvxpy as cp

    n = Cbar.shape[1]
    _, sing, vt = np.linalg.svd(Cbar)
    rank = int((sing > 1e-12 * max(1.0, sing.max())).sum())
    V = vt[:rank].T  # [n, r]: the constrained directions; the others get P = 0
    M = Cbar @ V  # [p, r]
    info = {"rank": rank, "free_directions": n - rank}
    if closed_form and M.shape[0] == rank:
        # Y = M X Mᵀ ⪯ I and det X = det Y / det(M)²: the optimum is Y = I, X = (MᵀM)⁻¹.
        return _symmetric(Cbar.T @ Cbar), info, "closed form", "optimal"
    X = cp.Variable((rank, rank), PSD=True)
    cons = _inside(M, X, inscribed)
    problem = cp.Problem(cp.Maximize(cp.log_det(X)), cons)
    solver, status = _solve(problem, solvers)
    Xr = _symmetric(X.value)
    P = V @ np.linalg.inv(Xr) @ V.T
    return _symmetric(P), info, solver, status


def _vertices(A, B, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """One model ``(A, B)`` or the vertices of a polytope of models (sequences of both)."""
    many = isinstance(A, (list, tuple)) and len(A) > 0 and np.ndim(A[0]) == 2
    As = list(A) if many else [A]
    Bs = list(B) if many else [B]
    if len(As) != len(Bs):
        raise ValueError(f"{len(As)} A matrices but {len(Bs)} B matrices")
    out_a, out_b = [], []
    for i, (a, b) in enumerate(zip(As, Bs, strict=True)):
        a = _as_float64(a, f"A[{i}]").numpy()
        b = _as_float64(b, f"B[{i}]").numpy()
        if b.ndim == 1:
            b = b.reshape(-1, 1)
        if a.shape != (n, n):
            raise ValueError(f"A must be [{n}, {n}], got {list(a.shape)}")
        if b.shape[0] != n:
            raise ValueError(f"B must have {n} rows, got shape {list(b.shape)}")
        if out_b and b.shape != out_b[0].shape:
            raise ValueError("every B must have the same shape")
        out_a.append(a)
        out_b.append(b)
    return out_a, out_b


def _envelope_dynamic(Cbar, As, Bs, alpha, beta, solvers, tol, inscribed):
    """Phy-DRL / Real-DRL LMIs: max log det X s.t. C̄XC̄ᵀ ⪯ I,
    [[αX, (AX + BR)ᵀ], [AX + BR, X]] ⪰ 0 for every model vertex (A, B) (one for a nominal model,
    several for a robust gain), [[X, Rᵀ], [R, I/β]] ⪰ 0; P = X⁻¹, F = R P."""
    import cvxpy as cp

    n, m = Bs[0].shape
    X = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((m, n))
    cons = [X >> 0, *_inside(Cbar, X, inscribed)]
    for A, B in zip(As, Bs, strict=True):
        AXBR = A @ X + B @ R
        lyap = cp.bmat([[alpha * X, AXBR.T], [AXBR, X]])
        cons.append((lyap + lyap.T) / 2 >> 0)
    inp = cp.bmat([[X, R.T], [R, np.eye(m) / beta]])
    cons.append((inp + inp.T) / 2 >> 0)
    problem = cp.Problem(cp.Maximize(cp.log_det(X)), cons)
    solver, status = _solve(problem, solvers)
    Xv = _symmetric(X.value)
    P = _symmetric(np.linalg.inv(Xv))
    F = R.value @ P
    decrease = _lyapunov_decrease(P, F, As, Bs, alpha)
    if decrease > _lyapunov_tol(P, tol):
        raise EnvelopeError(
            f"the solution fails the Lyapunov check: max eig of (A+BF)ᵀP(A+BF) − αP is "
            f"{decrease:.3g}", status=status)
    info = {"lyapunov_max_eig": float(decrease), "vertices": len(As)}
    if status != cp.OPTIMAL:  # kept: the checks above are the guarantee, not the status
        _LOG.info("envelope solved inaccurately by %s (%s); the post-solve checks passed",
                  solver, status)
    return P, F, info, solver, status


def _lyapunov_decrease(P, F, As, Bs, alpha) -> float:
    """The largest eigenvalue of ``(A+BF)ᵀP(A+BF) − αP`` over the model vertices (≤ 0: the
    ellipsoid decreases by ``α`` under ``u = F y``, eq. 11)."""
    return max(
        float(np.linalg.eigvalsh((A + B @ F).T @ P @ (A + B @ F) - alpha * P).max())
        for A, B in zip(As, Bs, strict=True)
    )


def _lyapunov_tol(P: np.ndarray, tol: float) -> float:
    return tol * max(1.0, float(np.abs(P).max())) * 10


def _stored_ok(P, F, Cbar, As, Bs, alpha, tol) -> bool:
    """A stored solution passes every check a fresh one passes: the shapes, ``P`` symmetric and
    positive definite (a fresh one is ``X⁻¹`` with ``X ≻ 0``), the Lyapunov decrease (eq. 11)
    and the ellipsoid inside the set (:func:`_check_inside`'s bound), so a file that fails any
    of them is solved again instead of raising."""
    n, m = Bs[0].shape
    if P.shape != (n, n) or F.shape != (m, n) or not (np.isfinite(P).all() and
                                                      np.isfinite(F).all()):
        return False
    if not np.array_equal(P, P.T) or np.linalg.eigvalsh(P).min() <= 0:
        return False
    reach = np.sqrt(np.einsum("ij,ji->i", Cbar, np.linalg.solve(P, Cbar.T)).clip(min=0))
    if reach.max() > 1 + 1e3 * tol:
        return False
    return _lyapunov_decrease(P, F, As, Bs, alpha) <= _lyapunov_tol(P, tol)


def _symmetric(M: np.ndarray) -> np.ndarray:
    return (M + M.T) / 2


def _check_inside(env: SafetyEnvelope, Cbar: torch.Tensor, tol: float) -> None:
    """The ellipsoid lies inside the set: max over it of each normalised row, sqrt(c̄ X c̄ᵀ), ≤ 1,
    with X the pseudo-inverse of P on its range."""
    X = torch.linalg.pinv(env.P, hermitian=True)
    reach = torch.sqrt(torch.clamp(((Cbar @ X) * Cbar).sum(-1), min=0))
    worst = float(reach.max())
    env.info["max_normalised_row"] = worst
    if worst > 1 + 1e3 * tol:
        raise EnvelopeError(f"the ellipsoid leaves the safety set (max normalised row {worst:.6g})",
                            status=env.status)
