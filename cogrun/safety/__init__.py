"""Safety: the safety set (eq. 1) and its ellipsoidal envelope ``P`` (eq. 14). Layer 1 of 8
(**safety** → replay → modules → navigation → envs → runtime → experiments → cli): it imports
nothing of the package. :mod:`.sets` holds :class:`SafetySet`, :mod:`.envelope` the envelope
and its convex programs, :mod:`.solved` the solved programs kept on disk.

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

from cogrun.safety.envelope import EnvelopeError, SafetyEnvelope, safety_envelope
from cogrun.safety.sets import SafetySet

__all__ = ["EnvelopeError", "SafetyEnvelope", "SafetySet", "safety_envelope"]
