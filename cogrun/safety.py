"""The safety set (eq. 1) and its ellipsoidal envelope ``P`` (eq. 14).

``SafetySet`` is ``lower ≤ C·y ≤ upper`` on a safety state ``y`` (±inf allowed). The envelope is
the largest ellipsoid ``{y : (y − y₀)ᵀP(y − y₀) ≤ 1}`` inside the set, from the convex program of
the paper in its log-det form: maximise ``log det X`` subject to ``C̄ X C̄ᵀ ⪯ I`` with
``X = P⁻¹`` and ``C̄ = diag(half-widths)⁻¹ C`` (centred, normalised rows). With the linear model
``y⁺ = A y + B u`` it adds the Phy-DRL / Real-DRL conditions that make the ellipsoid invariant
under ``u = F y`` (Lyapunov decrease by ``α`` and the input bound ``β``), and returns ``F``.

Examples:
    >>> import torch
    >>> from cogrun.safety import SafetySet, safety_envelope
    >>> S = SafetySet(torch.eye(2), [-1.0, -2.0], [1.0, 2.0], names=["x", "v"])
    >>> bool(S.contains(torch.tensor([0.5, 1.0]))), bool(S.contains(torch.tensor([1.5, 0.0])))
    (True, False)
    >>> env = safety_envelope(S)
    >>> env.P.diagonal().tolist()   # a box gives P = C̄ᵀC̄ = diag(1/1², 1/2²)
    [1.0, 0.25]
    >>> solved = safety_envelope(S, closed_form=False)   # the same from the convex program
    >>> [round(v, 6) for v in solved.P.diagonal().tolist()]
    [1.0, 0.25]
    >>> float(env.eta(torch.tensor([2.0, 0.0])))   # η = min(yᵀPy, 1)
    1.0
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

__all__ = ["EnvelopeError", "SafetyEnvelope", "SafetySet", "safety_envelope"]

ArrayLike = np.ndarray | torch.Tensor | Sequence


class EnvelopeError(RuntimeError):
    """The envelope program is infeasible, unbounded, or the solver failed.

    ``status`` carries the solver's status string.
    """

    def __init__(self, message: str, status: str | None = None) -> None:
        super().__init__(message if status is None else f"{message} (solver status: {status})")
        self.status = status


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
            if len(_SOLVED) >= _SOLVED_MAX:
                _SOLVED.pop(next(iter(_SOLVED)))
            _SOLVED[key] = _envelope_dynamic(Cbar, As, Bs, alpha, beta, solvers, tol,
                                             inscribed)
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
    scale = np.abs(P).max()
    decrease = max(
        np.linalg.eigvalsh((A + B @ F).T @ P @ (A + B @ F) - alpha * P).max()
        for A, B in zip(As, Bs, strict=True)
    )
    if decrease > tol * max(1.0, scale) * 10:
        raise EnvelopeError(
            f"the solution fails the Lyapunov check: max eig of (A+BF)ᵀP(A+BF) − αP is "
            f"{decrease:.3g}", status=status)
    info = {"lyapunov_max_eig": float(decrease), "vertices": len(As)}
    if status != cp.OPTIMAL:
        warnings.warn(f"envelope solved inaccurately by {solver}; the checks passed",
                      stacklevel=3)
    return P, F, info, solver, status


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
