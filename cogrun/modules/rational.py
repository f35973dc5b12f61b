"""Rational-Agent controllers: non-learning, verifiable policies (paper section "Rational-Agent").

They are plain TensorDict modules that read a state key and write an action key, so the
``SafetyCoordinator`` can call any of them the same way. Each checks its own output: a
non-finite action raises :class:`RationalPolicyError` (the coordinator then applies the env's
emergency action), and an action outside the action spec is saturated to it (or refused, with
``on_violation="raise"``).
"""

from __future__ import annotations

import math
import operator
from typing import ClassVar

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = [
    "CBFNavigator",
    "LQRPolicy",
    "PHYTeacher",
    "RationalPolicyError",
    "cbf_constraints",
    "cbf_qp_2d",
    "dlqr_gain",
]


class RationalPolicyError(RuntimeError):
    """A rational controller produced an action it cannot vouch for (non-finite, out of spec)."""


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


class _LinearFeedback(TensorDictModuleBase):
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
        state_key: NestedKey = "state",
        action_key: NestedKey = "action",
        on_violation: str = "clip",
    ) -> None:
        super().__init__()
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
        self.state_key, self.action_key = state_key, action_key
        self.in_keys, self.out_keys = [state_key], [action_key]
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

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.state_key, None)
        if state is None:
            raise KeyError(f"{type(self).__name__} needs {self.state_key!r} in the tensordict")
        tensordict.set(self.action_key, self.control(state))
        return tensordict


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
        state_key, action_key: where the state is read and the action written.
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


# ---------------------------------------------------------------------- the forest's navigator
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


class CBFNavigator(TensorDictModuleBase):
    """The forest's Rational-Agent: a nominal velocity filtered by a control-barrier-function
    QP over the obstacle points perceived now and the hazards the robot remembers.

    Per call: the nominal velocity points along the route of ``planner`` (a
    :class:`~cogrun.modules.planner.RoutePlanner` over the robot's
    :class:`~cogrun.modules.runtime_map.RuntimeMap`), or straight at the goal without one, at
    ``speed`` (slower near the goal and where the pitch and roll rates rise); obstacle
    constraints that no velocity within ``speed`` can violate are dropped exactly; the QP
    ``min ‖u − u_nom‖² s.t. A u ≥ b`` is solved in closed form (:func:`cbf_qp_2d`); the result
    is scaled uniformly into the twist limits (a uniform scaling keeps every barrier
    constraint with ``b ≤ 0``) and the heading turns towards the direction of motion.

    The barriers are kept from every perceived point and from every hazard the perception's
    ``runtime_map`` remembers (a felt dead zone or hole: a disc ``(x, y, ρ)``, kept at the
    clearance plus ``ρ``), so the navigator backs out of a hazard it has just felt and never
    drives into one it has met, in this trip or an earlier one. The route only chooses the
    nominal command: the filter, not the route, keeps the barrier conditions.

    Without a route (no planner, or the map closes every way), the nominal is the goal
    direction; when the filter blocks progress (a tree ahead) it turns 90° to the side the
    obstacle is passed on, held until progress resumes (a memoryless rule that can deadlock
    at the mouth of a gap it cannot pass, which the route plans around). With a route, a
    robot that has not come ``block_progress`` nearer the goal along it for ``block_seconds``
    (the filter holding it where the map looked open) makes the planner avoid the spot it was
    heading for, and replan.

    Handed control by a coordinator (:meth:`activate`), the barrier keeps
    ``return_clearance`` instead of ``clearance`` when one is given: the safety set's own
    ``d_min`` bound plus a margin, so the navigator drives the robot back into the set, where
    control returns to the Learning-Agent (with ``clearance`` below that bound it would hold the
    robot just outside it, and the Learning-Agent would never get control back). Where the
    larger barrier cannot be met, it falls back to ``clearance``, which is never given up; with
    a route, also where the larger barrier stops the robot on it (its velocity along the route
    below ``headway`` of the nominal): a gap the route must take, narrower than the return
    clearance, is driven through at ``clearance`` (outside the set, so the navigator keeps
    control until it is through), not waited at. The remembered hazards go the same way,
    after the return clearance.

    Args:
        perception: the robot's onboard perception: an object with ``obstacles()`` (``[N, 2]``
            points, odometry frame) and ``goal()`` (``[2]``, odometry frame), and optionally a
            ``runtime_map`` attribute (the hazards remembered), e.g. a
            :class:`~cogrun.envs.ForestNav` env.
        speed: cruise speed (m/s); clearance: robot centre to obstacle surface kept (m);
        return_clearance: the clearance restored once activated (None: ``clearance``);
        gamma: the barrier's class-K gain (1/s); twist_limit: ``|v_x|, |v_y|, |ω_z|``.
        action_mode: ``"twist"`` (``[v_x, v_y, ω_z]``, body frame) or ``"acceleration"``
            (``[a_x, a_y, a_z, α_x, α_y, α_z]`` from the low-level tracking law with
            ``tracking_gain`` and ``attitude_gain``, for the end-to-end task).
        planner: the route's planner (None: straight at the goal, with the detour rule).
        block_seconds, block_progress: with a route, how long (s, of calls at ``call_hz``) the
            distance left along it may stay within ``block_progress`` (m) of its best before
            the spot ahead is avoided.
        headway: with a route, the share of the nominal speed along the route below which a
            barrier that is not the last (the return clearance, the hazards) gives way.
        state_key, action_key: the 12-d state read (``[x, y, z, roll, pitch, yaw, v (world),
            ω (body)]``) and the action written.

    Examples:
        >>> class Open:   # no obstacles, goal 10 m ahead
        ...     def obstacles(self): return np.zeros((0, 2))
        ...     def goal(self): return np.array([10.0, 0.0])
        >>> nav = CBFNavigator(Open(), speed=0.5, clearance=0.5)
        >>> nav.control(torch.zeros(12)).tolist()
        [0.5, 0.0, 0.0]
    """

    #: ``control`` takes one state as a numpy vector and returns a numpy action (the
    #: coordinator's fast loop then skips the tensor conversions)
    numpy_control: ClassVar[bool] = True

    def __init__(
        self,
        perception,
        *,
        speed: float,
        clearance: float,
        return_clearance: float | None = None,
        gamma: float = 1.0,
        twist_limit=(1.0, 1.0, 1.0),
        heading_gain: float = 1.5,
        balance_gain: float = 2.0,
        goal_slowdown: float = 2.0,
        action_mode: str = "twist",
        tracking_gain=(4.0, 4.0),
        attitude_gain=(40.0, 10.0),
        accel_limit=None,
        planner=None,
        block_seconds: float = 4.0,
        block_progress: float = 0.25,
        headway: float = 0.25,
        call_hz: float = 200.0,
        state_key: NestedKey = "state",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        for name, value in (("speed", speed), ("clearance", clearance), ("gamma", gamma),
                            ("block_seconds", block_seconds), ("call_hz", call_hz),
                            ("block_progress", block_progress), ("headway", headway)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if action_mode not in ("twist", "acceleration"):
            raise ValueError(f"action_mode must be 'twist' or 'acceleration', got "
                             f"{action_mode!r}")
        self.perception = perception
        self.runtime_map = getattr(perception, "runtime_map", None)
        if planner is not None and planner.map is not self.runtime_map:
            raise ValueError("the planner must plan on the perception's runtime_map")
        self.planner = planner
        self.speed, self.clearance, self.gamma = float(speed), float(clearance), float(gamma)
        if return_clearance is not None and not return_clearance >= clearance:
            raise ValueError(f"return_clearance must be >= clearance ({clearance}), got "
                             f"{return_clearance}")
        self.return_clearance = None if return_clearance is None else float(return_clearance)
        self._returning = False  # activated by a coordinator: keep return_clearance
        self.twist_limit = np.asarray(twist_limit, dtype=np.float64)
        self._limits = tuple(float(v) for v in self.twist_limit)
        # beyond r_max no velocity within ``speed`` can violate a barrier (see velocity)
        self._widest = self.clearance if self.return_clearance is None else \
            self.return_clearance
        self.heading_gain, self.balance_gain = float(heading_gain), float(balance_gain)
        self.goal_slowdown = float(goal_slowdown)
        self.action_mode = action_mode
        self.tracking_gain, self.attitude_gain = tracking_gain, attitude_gain
        self.accel_limit = None if accel_limit is None else np.asarray(accel_limit, np.float64)
        self.state_key, self.action_key = state_key, action_key
        self.in_keys, self.out_keys = [state_key], [action_key]
        self._detour = 0  # 0: none, +1: pass obstacles on the left, -1: on the right
        self._blocked_for = 0
        self._block_calls = max(1, round(block_seconds * call_hz))
        self.block_progress = float(block_progress)
        self.headway = float(headway)
        self._route_best = math.inf  # the least distance left along the route this spell
        self.distance_to_go: float | None = None  # along the route, at the last call

    def _r_max(self, clearance):
        """The distance beyond which no ``|u| ≤ speed`` can violate a barrier of
        ``clearance``: ``2(p−o)ᵀu ≥ −2r·speed ≥ −γ(r² − d²)`` for every ``r ≥ r_max``."""
        return (self.speed + np.sqrt(self.speed**2 + (self.gamma * clearance) ** 2)) \
            / self.gamma

    @classmethod
    def from_robot(cls, robot, perception, action_mode: str = "twist", **kwargs) -> CBFNavigator:
        """A navigator with a :class:`~cogrun.envs.forest_robots.RobotConfig`'s speed,
        clearance, limits and low-level gains."""
        params = {"speed": robot.navigator_speed, "clearance": robot.navigator_clearance,
                  "twist_limit": robot.twist_limit, "tracking_gain": robot.tracking_gain,
                  "attitude_gain": robot.attitude_gain, "accel_limit": robot.accel_limit}
        params.update(kwargs)
        return cls(perception, action_mode=action_mode, **params)

    def activate(self, state=None, mask=None) -> None:
        """Starts afresh on hand-over: no detour side remembered from an earlier spell; the
        barrier keeps ``return_clearance`` from now on (until :meth:`deactivate`)."""
        self._detour, self._blocked_for = 0, 0
        self._route_best = math.inf
        self._returning = True

    def deactivate(self, mask=None) -> None:
        """A new trip: forgets the detour side and the route (the map is kept: the hazards
        felt stay remembered), and keeps ``clearance``."""
        self._detour, self._blocked_for = 0, 0
        self._route_best = math.inf
        self._returning = False
        self.distance_to_go = None
        if self.planner is not None:
            self.planner.reset()

    def distance_to_goal(self, state):
        """How far the robot in ``state`` (``[..., 12]``, a tensor or an array) still has to
        drive: along the map's shortest way with a planner
        (:meth:`~cogrun.modules.planner.RoutePlanner.distance_to_go`), else the straight
        line. What a :class:`~cogrun.envs.triggers.StallTrigger` counts as progress.

        Examples:
            >>> class Open:
            ...     def obstacles(self): return np.zeros((0, 2))
            ...     def goal(self): return np.array([3.0, 4.0])
            >>> CBFNavigator(Open(), speed=0.5, clearance=0.5).distance_to_goal(np.zeros(12))
            5.0
        """
        goal = np.asarray(self.perception.goal(), dtype=np.float64)
        s = state.detach().cpu().numpy() if isinstance(state, torch.Tensor) else \
            np.asarray(state, dtype=np.float64)
        flat = s.reshape(-1, s.shape[-1])
        if self.planner is None:
            d = np.hypot(flat[:, 0] - goal[0], flat[:, 1] - goal[1])
        else:
            d = np.array([self.planner.distance_to_go(row[:2], goal) for row in flat])
        if s.ndim == 1:
            return float(d[0])
        d = d.reshape(s.shape[:-1])
        return torch.as_tensor(d) if isinstance(state, torch.Tensor) else d

    def forget(self) -> None:
        """Clears the robot's runtime map (what it has sensed and felt) and the route."""
        if self.runtime_map is not None:
            self.runtime_map.clear()
        self.deactivate()

    def velocity(self, state: np.ndarray, goal: np.ndarray, points: np.ndarray,
                 hazards: np.ndarray | None = None) -> np.ndarray:
        """The filtered world-frame velocity ``u`` (the CBF-QP's solution) for the obstacle
        ``points`` and the ``hazards`` (rows ``(x, y, ρ)``, kept at the clearance plus ρ).
        The obstacles' barriers are the guarantee, the hazards' a preference: where both
        cannot be met (a robot that has just felt soft ground between trees), the hazards
        are dropped before the return clearance is, and the obstacles' clearance is never
        dropped."""
        px, py = float(state[0]), float(state[1])
        gx, gy = float(goal[0]) - px, float(goal[1]) - py
        dist = math.hypot(gx, gy)
        rates = max(abs(float(state[9])), abs(float(state[10])))
        cruise = self.speed / (1.0 + self.balance_gain * rates)
        cruise *= min(1.0, dist / self.goal_slowdown)
        dx, dy = (gx / dist, gy / dist) if dist > 1e-9 else (0.0, 0.0)
        target = None if self.planner is None else self.planner.target((px, py), goal)
        if target is not None:  # along the route
            (tx, ty), self.distance_to_go = target
            tx, ty = float(tx) - px, float(ty) - py
            norm = math.hypot(tx, ty)
            if norm > 1e-9:
                dx, dy = tx / norm, ty / norm
        elif self._detour:  # the goal direction turned by ±90°, leaning back to the goal a bit
            side = float(self._detour)
            dx, dy = 0.3 * dx - side * dy, 0.3 * dy + side * dx
            norm = max(math.hypot(dx, dy), 1e-9)
            dx, dy = dx / norm, dy / norm
        u_nom = np.array([cruise * dx, cruise * dy])
        routed = target is not None
        p = np.array([px, py])
        obstacles = self._rows(p, points, 0.0)
        felt = None if hazards is None else self._rows(p, hazards[:, :2], hazards[:, 2])
        if obstacles is None and felt is None:
            self._update_block(u_nom, u_nom, dx, dy, None, None, dist, routed)
            return u_nom
        clearances = ([self.return_clearance] if self._returning
                      and self.return_clearance is not None else []) + [self.clearance]
        # obstacles and hazards at each clearance, then the obstacles alone at each
        attempts = [(parts, c) for parts in ([obstacles, felt], [obstacles]) for c in clearances]
        u = A = b = None
        slow = None  # the first solution that stops the robot on its route, kept as a last resort
        for k, (parts, clearance) in enumerate(attempts):
            parts = [x for x in parts if x is not None]
            if not parts:
                u = u_nom  # (hazards only, none of them can be kept: nothing to filter)
                break
            A = np.concatenate([a for a, _, _ in parts])
            b = np.concatenate([-self.gamma * (r2 - (clearance + extra) ** 2)
                                for _, r2, extra in parts])
            u = cbf_qp_2d(u_nom, A, b)
            if u is not None and math.hypot(u[0], u[1]) > self.speed and len(points):
                # faster than `speed` (a hazard pushing hard): the rows dropped as out of
                # reach may not be; solve again with every obstacle point
                every = self._rows(p, points, 0.0, keep_all=True)
                A = np.concatenate([A, every[0]])
                b = np.concatenate([b, -self.gamma * (every[1] - clearance ** 2)])
                u = cbf_qp_2d(u_nom, A, b)
            if u is not None and routed and k < len(attempts) - 1 and \
                    u[0] * dx + u[1] * dy < self.headway * cruise:
                slow = slow or (u, A, b)  # held on the route: the next barrier, if it moves
                u = None
                continue
            if u is not None:
                break
        if u is None and slow is not None:
            u, A, b = slow
        if u is None:  # inside the clearance of several obstacle points: back away, slowly
            A_o, r2_o, _ = obstacles
            k = int(r2_o.argmin())
            u = 0.2 * self.speed * A_o[k] / max(float(np.hypot(*A_o[k])), 1e-9)
        self._update_block(u, u_nom, dx, dy, A, b, dist, routed)
        return u

    def _rows(self, p: np.ndarray, points: np.ndarray, extra, keep_all: bool = False):
        """``(A, |p − o|², ρ)`` of the barrier rows a velocity within ``speed`` could violate
        (every point nearer than its ``r_max``; ``keep_all``: every point), or ``None`` when
        there are none."""
        if not len(points):
            return None
        diff = p - points
        r2 = (diff * diff).sum(1)
        # a row no |u| <= speed can violate (2(p-o)ᵀu >= -2r·speed >= -γ(r² - d²)) is dropped:
        # every point farther than r_max
        live = np.ones(len(r2), bool) if keep_all else \
            r2 < self._r_max(self._widest + extra) ** 2
        if not np.any(live):
            return None
        extra = extra[live] if np.ndim(extra) else extra
        return 2.0 * diff[live], r2[live], extra

    def _update_block(self, u, u_nom, dx, dy, A, b, dist, routed: bool) -> None:
        blocked = math.hypot(u[0], u[1]) < 0.3 * math.hypot(u_nom[0], u_nom[1]) and dist > 1.0
        if routed:  # no progress along the route for long: avoid the spot ahead and replan
            self._detour = 0
            left = self.distance_to_go
            if left < self._route_best - self.block_progress:
                self._route_best, self._blocked_for = left, 0
            else:
                self._blocked_for += 1
            if self._blocked_for >= self._block_calls:
                self.planner.avoid(self.planner.last_target)
                self._route_best, self._blocked_for = math.inf, 0
            return
        if blocked:
            self._blocked_for += 1
            if not self._detour and self._blocked_for > 5 and A is not None:
                # pass on the side the most active constraint's tangent leans to
                row = A[int((A @ u_nom - b).argmin())]
                self._detour = 1 if row[0] * dy - row[1] * dx < 0 else -1
            elif self._detour and self._blocked_for > 400:  # that side is closed too: the other
                self._detour, self._blocked_for = -self._detour, 6
        else:
            self._blocked_for = max(self._blocked_for - 1, 0)
            if self._detour and self._blocked_for == 0:
                self._detour = 0

    def twist(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``[v_x, v_y, ω_z]`` in the body frame for the world velocity ``u``, inside the
        twist limits (speeds scaled together, so the direction and the barriers hold)."""
        yaw = float(state[5])
        c, s = math.cos(yaw), math.sin(yaw)
        ux, uy = float(u[0]), float(u[1])
        vx, vy = c * ux + s * uy, -s * ux + c * uy
        lx, ly, lw = self._limits
        scale = min(1.0, lx / abs(vx) if abs(vx) > lx else 1.0, ly / abs(vy) if abs(vy) > ly
                    else 1.0)
        heading_error = 0.0
        if math.hypot(ux, uy) > 0.05:
            heading_error = (math.atan2(uy, ux) - yaw + math.pi) % (2 * math.pi) - math.pi
        omega = min(max(self.heading_gain * heading_error, -lw), lw)
        return np.array([vx * scale, vy * scale, omega])

    def accelerate(self, state: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """The body acceleration that tracks ``twist`` (the low-level law, for the
        ``"acceleration"`` action mode), roll and pitch held level."""
        yaw = float(state[5])
        c, s = math.cos(yaw), math.sin(yaw)
        vb = np.array([c * state[6] + s * state[7], -s * state[6] + c * state[7]])
        kv, kw = self.tracking_gain
        kp, kd = self.attitude_gain
        a = np.array([kv * (twist[0] - vb[0]), kv * (twist[1] - vb[1]), 0.0,
                      -kp * state[3] - kd * state[9], -kp * state[4] - kd * state[10],
                      kw * (twist[2] - state[11])])
        if self.accel_limit is not None:
            a = np.clip(a, -self.accel_limit, self.accel_limit)
        return a

    def action(self, state: np.ndarray) -> np.ndarray:
        """The action for one 12-d state (numpy), from the perception's current view and the
        hazards remembered."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape[0] != 12:
            raise ValueError(f"CBFNavigator expects the 12-d state, got {state.shape[0]}")
        points = np.asarray(self.perception.obstacles(), np.float64).reshape(-1, 2)
        hazards = None if self.runtime_map is None else self.runtime_map.hazards
        u = self.velocity(state, np.asarray(self.perception.goal(), np.float64), points,
                          hazards)
        twist = self.twist(state, u)
        out = twist if self.action_mode == "twist" else self.accelerate(state, twist)
        if not np.isfinite(out).all():
            raise RationalPolicyError(f"CBFNavigator computed a non-finite action {out}")
        return out

    def control(self, state: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """The action for ``state`` (``[12]`` or ``[1, 12]``), as a tensor of its dtype; a
        numpy vector gives a float64 numpy action (the fast loop's form)."""
        if isinstance(state, np.ndarray) and state.ndim == 1:
            return self.action(state)
        s = torch.as_tensor(state)
        out = torch.as_tensor(self.action(s.detach().cpu().numpy()))
        dtype = s.dtype if s.is_floating_point() else torch.get_default_dtype()
        return out.to(dtype).reshape(*s.shape[:-1], -1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.state_key, None)
        if state is None:
            raise KeyError(f"CBFNavigator needs {self.state_key!r} in the tensordict")
        tensordict.set(self.action_key, self.control(state))
        return tensordict
