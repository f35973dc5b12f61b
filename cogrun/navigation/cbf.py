"""The CBF-QP of the forest's navigator: the barrier rows ``A u ≥ b`` of a single integrator
kept clear of obstacle points (``cbf_constraints``) and the exact 2-D QP over them
(``cbf_qp_2d``, Seidel's incremental method)."""

from __future__ import annotations

import numpy as np

__all__ = ["cbf_constraints", "cbf_qp_2d"]


def cbf_constraints(position, points, clearance: float, gamma: float):
    """The CBF rows ``A u ≥ b`` of a single-integrator ``ṗ = u`` kept ``clearance`` away from
    each obstacle point: ``h_i = ‖p − o_i‖² − d²``, ``ḣ_i + γ h_i ≥ 0`` ⇔
    ``2 (p − o_i)ᵀ u ≥ −γ h_i`` (the barrier condition of the navigator's CBF-QP).

    Examples:
        >>> A, b = cbf_constraints(np.zeros(2), np.array([[2.0, 0.0]]), 1.0, 1.0)
        >>> A.tolist(), b.tolist()
        ([[-4.0, 0.0]], [-3.0])
    """
    diff = np.asarray(position, dtype=np.float64)[None, :2] - np.asarray(points, np.float64)
    h = (diff * diff).sum(1) - clearance * clearance
    return 2.0 * diff, -gamma * h


def cbf_qp_2d(u_nom, A, b, tol: float = 1e-9):
    """The exact minimiser of ``‖u − u_nom‖²`` subject to ``A u ≥ b`` for ``u ∈ R²``.

    Seidel's incremental method for this LP-type problem: the rows are taken one at a time
    (the ones ``u_nom`` violates most first) and the optimum of the rows so far is kept. When
    a row cuts the current optimum off, the new optimum lies on that row's line (the cost is
    strictly convex and the set convex), where it is the unconstrained minimiser clamped to
    the interval the earlier rows leave: a one-dimensional problem in closed form. Most rows
    leave the optimum where it is, so a scan of a hundred points costs a few vector
    operations. No solver set-up. Rows hold within ``tol·(1 + max|b|)``. Returns ``None``
    when the constraints have no common point.

    Examples:
        >>> u = cbf_qp_2d(np.array([1.0, 0.0]), np.array([[-1.0, 0.0]]), np.array([-0.5]))
        >>> u.tolist()
        [0.5, 0.0]
    """
    u_nom = np.asarray(u_nom, dtype=np.float64)
    A, b = np.asarray(A, np.float64).reshape(-1, 2), np.asarray(b, np.float64).reshape(-1)
    if len(b) == 0:
        return u_nom
    slack_nom = A @ u_nom - b
    if bool((slack_nom >= -tol).all()):
        return u_nom
    norm2 = (A * A).sum(1)
    ok = norm2 > 1e-18
    if not ok.all():  # a point at the robot's own position gives no direction: dropped
        A, b, norm2, slack_nom = A[ok], b[ok], norm2[ok], slack_nom[ok]
        if not len(b):
            return u_nom
    scale = tol * (1.0 + np.abs(b).max())
    order = np.argsort(slack_nom, kind="stable")
    A, b, norm2 = A[order], b[order], norm2[order]
    norms = np.sqrt(norm2)
    u = u_nom
    for i in range(len(b)):
        if A[i] @ u - b[i] >= -scale:
            continue  # the optimum so far keeps row i
        # on row i's line u = p0 + t·d, the earlier rows j give (A_j·d) t >= b_j − A_j·p0
        p0 = A[i] * (b[i] / norm2[i])
        d = np.array([-A[i, 1], A[i, 0]]) / norms[i]
        t = float((u_nom - p0) @ d)
        if i:
            slope = A[:i] @ d
            rhs = b[:i] - A[:i] @ p0
            flat = np.abs(slope) <= 1e-12 * norms[:i]
            if bool((rhs[flat] > scale).any()):
                return None  # a parallel earlier row excludes the whole line
            up, down = (slope > 0.0) & ~flat, (slope < 0.0) & ~flat
            lo = float((rhs[up] / slope[up]).max()) if up.any() else -np.inf
            hi = float((rhs[down] / slope[down]).min()) if down.any() else np.inf
            if lo > hi:
                # an empty interval, or one rounding closed: a point where the two rows that
                # bound it hold within the tolerance, or none
                t = 0.5 * (lo + hi)
                if (A[:i] @ (p0 + t * d) - b[:i]).min() < -scale:
                    return None
            else:
                t = min(max(t, lo), hi)
        u = p0 + t * d
    return u + 0.0  # (no negative zeros)
