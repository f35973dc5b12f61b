"""Linear-feedback Rational-Agents of the cart-pole: ``LQRPolicy``, ``PHYTeacher`` (Real-DRL's
physics-model teacher) and ``dlqr_gain``, the discrete LQR gain.

They read a state key and write an action key; a non-finite action raises
:class:`~cogrun.modules.errors.RationalPolicyError`, and an action outside the bounds is
saturated to them (or refused, with ``on_violation="raise"``).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import torch
from tensordict.utils import NestedKey

from cogrun.modules.errors import RationalPolicyError
from cogrun.modules.state_policy import StatePolicy

__all__ = ["LQRPolicy", "PHYTeacher", "dlqr_gain"]


def dlqr_gain(A, B, Q, R) -> torch.Tensor:
    """The discrete-time LQR gain ``K`` of ``u = K s`` for ``s⁺ = A s + B u`` and cost
    ``Σ sᵀQs + uᵀRu``: ``K = −(R + BᵀXB)⁻¹ BᵀXA`` with ``X`` from scipy's Riccati solver.

    Examples:
        >>> K = dlqr_gain([[1.0, 0.1], [0.0, 1.0]], [[0.0], [0.1]], [[1.0, 0.0], [0.0, 1.0]], 1.0)
        >>> K.shape
        torch.Size([1, 2])
    """
    from scipy.linalg import solve_discrete_are

    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
    R = np.atleast_2d(np.asarray(R, dtype=np.float64))
    X = solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    return torch.as_tensor(K, dtype=torch.float64)


_SMALL_GAIN = 64  # entries of a gain up to which one state's action is computed in plain floats


class _LinearFeedback(StatePolicy):
    """``action = u_ref + K (state − setpoint)``, checked against the action bounds."""

    #: ``control`` takes one state as a numpy vector and returns a numpy action (the
    #: coordinator's fast loop then skips the tensor conversions)
    numpy_control: ClassVar[bool] = True

    def __init__(
        self,
        gain,
        *,
        setpoint=None,
        action_spec=None,
        low=None,
        high=None,
        in_keys: NestedKey | Sequence[NestedKey] = "state",
        out_keys: NestedKey | Sequence[NestedKey] = "action",
        on_violation: str = "clip",
    ) -> None:
        super().__init__(in_keys, out_keys)
        if action_spec is not None:
            low, high = _spec_bounds(action_spec)
        K = torch.as_tensor(np.asarray(gain, dtype=np.float64), dtype=torch.float64)
        if K.ndim == 1:
            K = K.reshape(1, -1)
        if K.ndim != 2 or not bool(torch.isfinite(K).all()):
            raise ValueError(f"gain must be a finite [m, n] matrix, got shape {list(K.shape)}")
        if on_violation not in ("clip", "raise"):
            raise ValueError(f"on_violation must be 'clip' or 'raise', got {on_violation!r}")
        self.register_buffer("gain", K)
        n, m = K.shape[1], K.shape[0]
        s0 = torch.zeros(n, dtype=torch.float64) if setpoint is None else torch.as_tensor(
            setpoint, dtype=torch.float64).reshape(-1)
        if s0.numel() != n:
            raise ValueError(f"setpoint has {s0.numel()} entries, the gain expects {n}")
        self.register_buffer("setpoint", s0)
        self.register_buffer("low", _bound(low, m, -torch.inf, "low"))
        self.register_buffer("high", _bound(high, m, torch.inf, "high"))
        if bool((self.low > self.high).any()):
            raise ValueError("action bounds have low > high")
        self.on_violation = on_violation
        self._np_cache: tuple | None = None  # numpy copies of the buffers, for one state

    @classmethod
    def from_envelope(cls, envelope, **kwargs):
        """The gain ``F`` of an envelope solved with dynamics, around its centre."""
        if envelope.F is None:
            raise ValueError("the envelope has no gain: solve it with A and B (safety_envelope)")
        return cls(envelope.F, setpoint=envelope.center, **kwargs)

    def _reference(self, state: torch.Tensor) -> torch.Tensor:
        return self.setpoint

    def control(self, state: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """The checked action for a batch of states ``[..., n]`` (dtype of the state); one
        state as a numpy vector gives a float64 numpy action (the fast loop's form)."""
        fixed = type(self)._reference is _LinearFeedback._reference
        if isinstance(state, np.ndarray) and state.ndim == 1 and fixed:
            return self._control_one(state)
        s = torch.as_tensor(state)
        if s.ndim == 1 and s.device.type == "cpu" and s.shape[0] == self.gain.shape[1] \
                and fixed:
            dtype = s.dtype if s.is_floating_point() else torch.get_default_dtype()
            return torch.from_numpy(self._control_one(s.detach().numpy())).to(dtype)
        if s.shape[-1] != self.gain.shape[1]:
            raise ValueError(
                f"{type(self).__name__} expects a {self.gain.shape[1]}-dim state, got "
                f"{s.shape[-1]}"
            )
        u = (s.to(torch.float64) - self._reference(s)) @ self.gain.T
        if not bool(torch.isfinite(u).all()):
            raise RationalPolicyError(
                f"{type(self).__name__} computed a non-finite action from state {s.tolist()}"
            )
        if self.on_violation == "clip":
            u = torch.clamp(u, self.low, self.high)  # saturate, as the actuator would
        elif bool(((u < self.low) | (u > self.high)).any()):
            raise RationalPolicyError(
                f"{type(self).__name__} action {u.tolist()} is outside "
                f"[{self.low.tolist()}, {self.high.tolist()}]"
            )
        dtype = s.dtype if s.is_floating_point() else torch.get_default_dtype()
        return u.to(dtype)

    def _control_one(self, x: np.ndarray) -> np.ndarray:
        """:meth:`control` for one state with a fixed setpoint, in float64 (the fast loop
        calls it at every sub-step): plain floats for a small gain, where a handful of array
        calls on 4-vectors would cost twice as much, numpy beyond."""
        cache, gain = self._np_cache, self._buffers["gain"]  # (no nn.Module lookup)
        if cache is None or cache[0] is not gain:
            K, s0, low, high = (t.detach().cpu().numpy() for t in (gain, self.setpoint,
                                                                   self.low, self.high))
            small = None if gain.numel() > _SMALL_GAIN else (  # rows, setpoint, bounds
                tuple(map(tuple, K.tolist())), tuple(s0.tolist()),
                tuple(zip(low.tolist(), high.tolist(), strict=True)))
            cache = self._np_cache = (gain, K, s0, low, high, small)
        _, K, s0, low, high, small = cache
        if x.shape != s0.shape:
            raise ValueError(f"{type(self).__name__} expects a {s0.shape[0]}-dim state, got "
                             f"{x.shape[-1] if x.ndim else 0}")
        if small is not None:
            rows, setpoint, bounds = small
            d = [xi - si for xi, si in zip(x.tolist(), setpoint, strict=True)]
            u_ = [sum(map(operator.mul, row, d)) for row in rows]
            if not all(map(math.isfinite, u_)):
                raise RationalPolicyError(f"{type(self).__name__} computed a non-finite action "
                                          f"from state {x.tolist()}")
            if self.on_violation == "clip":  # saturate, as the actuator would
                return np.array([min(max(v, lo), hi) for v, (lo, hi) in zip(u_, bounds,
                                                                             strict=True)])
            if any(v < lo or v > hi for v, (lo, hi) in zip(u_, bounds, strict=True)):
                raise RationalPolicyError(f"{type(self).__name__} action {u_} is outside "
                                          f"[{low.tolist()}, {high.tolist()}]")
            return np.array(u_)
        u = K @ (x - s0)  # float64 whatever the state's dtype (s0 is float64)
        if not np.isfinite(u).all():
            raise RationalPolicyError(
                f"{type(self).__name__} computed a non-finite action from state {x.tolist()}"
            )
        if self.on_violation == "clip":
            u = np.minimum(np.maximum(u, low), high)  # saturate, as the actuator would
        elif ((u < low) | (u > high)).any():
            raise RationalPolicyError(
                f"{type(self).__name__} action {u.tolist()} is outside "
                f"[{low.tolist()}, {high.tolist()}]"
            )
        return u


def _bound(value, m: int, default: float, name: str) -> torch.Tensor:
    if value is None:
        return torch.full((m,), default, dtype=torch.float64)
    b = torch.as_tensor(np.asarray(value, dtype=np.float64), dtype=torch.float64).reshape(-1)
    if b.numel() == 1:
        b = b.expand(m).clone()
    if b.numel() != m:
        raise ValueError(f"{name} has {b.numel()} entries for a {m}-dim action")
    return b


def _spec_bounds(action_spec) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    if action_spec is None:
        return None, None
    space = getattr(action_spec, "space", None)
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None:
        raise ValueError(f"the action spec must be bounded, got {type(action_spec).__name__}")
    return low.reshape(-1), high.reshape(-1)


class LQRPolicy(_LinearFeedback):
    """Linear state feedback ``u = K (s − s₀)``: the gain of the envelope (``from_envelope``) or
    of scipy's discrete Riccati solver (``from_riccati``).

    Args:
        gain: ``[m, n]`` gain ``K``.
        setpoint: ``s₀`` (default 0; the envelope's centre with ``from_envelope``).
        action_spec: a bounded TorchRL spec; actions are kept inside it.
        in_keys, out_keys: the state's key and the action's (one each, TorchRL's).
        on_violation: ``"clip"`` (saturate, default) or ``"raise"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> pi = LQRPolicy([[-1.0, -2.0]], low=-1.0, high=1.0)
        >>> pi(TensorDict({"state": torch.tensor([[0.1, 0.1], [5.0, 0.0]])}, [2]))["action"]
        tensor([[-0.3000],
                [-1.0000]])
    """

    @classmethod
    def from_riccati(cls, A, B, Q, R, **kwargs) -> LQRPolicy:
        """The discrete LQR gain of ``(A, B, Q, R)`` (see :func:`dlqr_gain`)."""
        return cls(dlqr_gain(A, B, Q, R), **kwargs)


class PHYTeacher(_LinearFeedback):
    """Real-DRL's physics-model teacher ``u = F (s − χ·s*)``: it steers towards a patch centre
    ``χ·s*`` set from the state ``s*`` at which it took over (``activate``), so it does not
    yank the robot straight back to the origin.

    The patch centre is set by :meth:`activate` (the ``SafetyCoordinator`` calls it on hand-over)
    or, if not, from the first state it sees; :meth:`deactivate` clears it. ``chi = 0`` is plain
    linear feedback towards the setpoint.

    Examples:
        >>> import torch
        >>> t = PHYTeacher([[-1.0, 0.0]], chi=0.5)
        >>> t.activate(torch.tensor([2.0, 0.0]))
        >>> t.control(torch.tensor([2.0, 0.0])).tolist()   # F (s − 0.5 s*) = −(2 − 1)
        [-1.0]
    """

    def __init__(self, gain, *, chi: float = 0.3, **kwargs) -> None:
        if not 0.0 <= chi <= 1.0:
            raise ValueError(f"chi must be in [0, 1], got {chi}")
        super().__init__(gain, **kwargs)
        self.chi = float(chi)
        self.patch_state: torch.Tensor | None = None

    def activate(self, state: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Sets the patch centre from the state at hand-over (batched like the states); with
        ``mask``, only for the robots it selects."""
        state = torch.as_tensor(state).to(torch.float64)
        if mask is None or self.patch_state is None or self.patch_state.shape != state.shape:
            self.patch_state = state.clone()
        else:
            self.patch_state[mask] = state[mask]

    def deactivate(self, mask: torch.Tensor | None = None) -> None:
        """Clears the patch centre (of the robots ``mask`` selects): set again on hand-over."""
        if mask is None or self.patch_state is None:
            self.patch_state = None
        else:
            self.patch_state[mask] = self.setpoint.to(self.patch_state.dtype)

    def _reference(self, state: torch.Tensor) -> torch.Tensor:
        if self.patch_state is None:
            self.activate(state)
        return self.setpoint + self.chi * (self.patch_state - self.setpoint)
