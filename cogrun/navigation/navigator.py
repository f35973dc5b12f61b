"""``CBFNavigator``: the forest's Rational-Agent, a route on the robot's runtime map filtered
by the exact 2-D CBF-QP of :mod:`cogrun.navigation.cbf`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import torch
from tensordict.utils import NestedKey

from cogrun.modules.errors import RationalPolicyError
from cogrun.modules.state_policy import StatePolicy
from cogrun.navigation.cbf import cbf_qp_2d
from cogrun.navigation.planner import RoutePlanner
from cogrun.navigation.tracking import RouteRules, Tracking, levelling, rotate, tracking

__all__ = ["CBFNavigator"]


class CBFNavigator(StatePolicy):
    """The forest's Rational-Agent: a nominal velocity filtered by a control-barrier-function
    QP over the obstacle points perceived now and the hazards the robot remembers.

    Per call: the nominal velocity points along the route of ``planner`` (a
    :class:`~cogrun.navigation.planner.RoutePlanner` over the robot's
    :class:`~cogrun.navigation.runtime_map.RuntimeMap`), or straight at the goal without one, at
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
        gamma: the barrier's class-K gain (1/s).
        action_mode: ``"twist"`` (``[v_x, v_y, ω_z]``, body frame) or ``"acceleration"``
            (``[a_x, a_y, a_z, α_x, α_y, α_z]`` from the low-level tracking law,
            :mod:`cogrun.navigation.tracking`, for the end-to-end task).
        tracking: the twist limits, the heading and speed shaping and the law's gains
            (:class:`~cogrun.navigation.tracking.Tracking`).
        planner: the route's planner (None: straight at the goal, with the detour rule).
        route: when a robot blocked on its route makes the planner avoid the spot ahead
            (:class:`~cogrun.navigation.tracking.RouteRules`; ``block_seconds`` counts calls at
            ``call_hz``).
        in_keys, out_keys: the 12-d state read (``[x, y, z, roll, pitch, yaw, v (world),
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
        action_mode: str = "twist",
        tracking: Tracking | None = None,
        planner: RoutePlanner | None = None,
        route: RouteRules | None = None,
        call_hz: float = 200.0,
        in_keys: NestedKey | Sequence[NestedKey] = "state",
        out_keys: NestedKey | Sequence[NestedKey] = "action",
    ) -> None:
        super().__init__(in_keys, out_keys)
        for name, value in (("speed", speed), ("clearance", clearance), ("gamma", gamma),
                            ("call_hz", call_hz)):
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
        tracking = Tracking() if tracking is None else tracking
        route = RouteRules() if route is None else route
        self.tracking, self.route = tracking, route
        self.twist_limit = np.asarray(tracking.twist_limit, dtype=np.float64)
        self._limits = tuple(float(v) for v in self.twist_limit)
        # beyond r_max no velocity within ``speed`` can violate a barrier (see velocity)
        self._widest = self.clearance if self.return_clearance is None else \
            self.return_clearance
        self.heading_gain = float(tracking.heading_gain)
        self.balance_gain = float(tracking.balance_gain)
        self.goal_slowdown = float(tracking.goal_slowdown)
        self.action_mode = action_mode
        self.tracking_gain, self.attitude_gain = tracking.tracking_gain, tracking.attitude_gain
        limit = tracking.accel_limit
        self.accel_limit = None if limit is None else np.asarray(limit, np.float64)
        self._detour = 0  # 0: none, +1: pass obstacles on the left, -1: on the right
        self._blocked_for = 0
        self._block_calls = max(1, round(route.block_seconds * call_hz))
        self.block_progress = float(route.block_progress)
        self.headway = float(route.headway)
        self._route_best = math.inf  # the least distance left along the route this spell
        self.distance_to_go: float | None = None  # along the route, at the last call

    def _r_max(self, clearance):
        """The distance beyond which no ``|u| ≤ speed`` can violate a barrier of
        ``clearance``: ``2(p−o)ᵀu ≥ −2r·speed ≥ −γ(r² − d²)`` for every ``r ≥ r_max``."""
        return (self.speed + np.sqrt(self.speed**2 + (self.gamma * clearance) ** 2)) \
            / self.gamma

    @classmethod
    def from_robot(cls, robot, perception, action_mode: str = "twist", **kwargs) -> CBFNavigator:
        """A navigator with a :class:`~cogrun.envs.forest.robots.RobotConfig`'s speed,
        clearance, limits and low-level gains."""
        params = {"speed": robot.navigator_speed, "clearance": robot.navigator_clearance,
                  "tracking": Tracking(twist_limit=robot.twist_limit,
                                       tracking_gain=robot.tracking_gain,
                                       attitude_gain=robot.attitude_gain,
                                       accel_limit=robot.accel_limit)}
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
        (:meth:`~cogrun.navigation.planner.RoutePlanner.distance_to_go`), else the straight
        line. What a :class:`~cogrun.envs.StallTrigger` counts as progress.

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
        vbx, vby = rotate(c, -s, state[6], state[7])  # the velocity in the body frame
        ax, ay, aw = tracking(twist[0], twist[1], twist[2], vbx, vby, state[11],
                              *self.tracking_gain)
        roll, pitch = levelling(state[3], state[4], state[9], state[10], *self.attitude_gain)
        a = np.array([ax, ay, 0.0, roll, pitch, aw])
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

