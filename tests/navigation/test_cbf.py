"""The CBF navigator's math: the closed-form 2-D QP against an independent solver, the barrier
rows against their definition, and the navigator's guarantees on its own output."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cogrun.navigation import CBFNavigator, cbf_constraints, cbf_qp_2d
from cogrun.navigation.runtime_map import RuntimeMap
from cogrun.navigation.tracking import RouteRules, Tracking


def _reference_qp(u_nom, A, b):
    u = cp.Variable(2)
    problem = cp.Problem(cp.Minimize(cp.sum_squares(u - u_nom)), [A @ u >= b])
    problem.solve(solver=cp.CLARABEL)
    return None if problem.status != "optimal" else u.value


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(1, 12))
def test_closed_form_qp_matches_an_interior_point_solver(seed, rows):
    rng = np.random.default_rng(seed)
    u_nom = rng.normal(size=2)
    A = rng.normal(size=(rows, 2))
    b = rng.normal(size=rows) - 0.5  # mostly feasible, sometimes not
    ours = cbf_qp_2d(u_nom, A, b)
    ref = _reference_qp(u_nom, A, b)
    if ref is None:
        assert ours is None
        return
    assert ours is not None
    assert (A @ ours >= b - 1e-7).all()
    # same optimum (the cost is strictly convex, so the minimiser is unique)
    assert np.linalg.norm(ours - ref) < 1e-5


def test_qp_keeps_a_feasible_nominal_and_reports_infeasibility():
    u = np.array([0.3, -0.2])
    assert np.array_equal(cbf_qp_2d(u, np.array([[1.0, 0.0]]), np.array([-1.0])), u)
    # u_x >= 1 and u_x <= -1 have no common point
    assert cbf_qp_2d(u, np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0])) is None


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_barrier_rows_are_the_derivative_condition(seed):
    rng = np.random.default_rng(seed)
    p, pts = rng.normal(size=2), rng.normal(size=(5, 2)) * 3
    clearance, gamma = 0.5, 1.3
    A, b = cbf_constraints(p, pts, clearance, gamma)
    u = rng.normal(size=2)
    h = ((p - pts) ** 2).sum(1) - clearance**2
    h_dot = 2 * ((p - pts) * u).sum(1)  # d/dt ‖p − o‖² along ṗ = u
    assert np.allclose(A @ u - b, h_dot + gamma * h)


class _Scene:
    def __init__(self, points, goal):
        self.points, self.target = np.asarray(points, float).reshape(-1, 2), np.asarray(goal)

    def obstacles(self):
        return self.points

    def goal(self):
        return self.target


def _state(x=0.0, y=0.0, yaw=0.0):
    s = np.zeros(12)
    s[0], s[1], s[5] = x, y, yaw
    return s


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_navigator_output_satisfies_every_barrier_and_the_limits(seed):
    rng = np.random.default_rng(seed)
    # obstacle points all outside the clearance, anywhere around the robot
    angles = rng.uniform(0, 2 * math.pi, 40)
    radii = rng.uniform(0.6, 3.0, 40)
    pts = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    nav = CBFNavigator(_Scene(pts, rng.uniform(-10, 10, 2)), speed=0.8, clearance=0.5,
                       tracking=Tracking(twist_limit=(1.0, 0.5, 1.0)))
    s = _state(yaw=rng.uniform(-math.pi, math.pi))
    u = nav.velocity(s, nav.perception.goal(), pts)
    A, b = cbf_constraints(s[:2], pts, 0.5, nav.gamma)
    assert (A @ u >= b - 1e-7).all()
    assert np.hypot(*u) <= 0.8 + 1e-9
    twist = nav.twist(s, u)
    assert abs(twist[0]) <= 1.0 + 1e-9 and abs(twist[1]) <= 0.5 + 1e-9
    # the body-frame twist is the same direction as u (uniform scaling keeps the barriers)
    c, sn = math.cos(s[5]), math.sin(s[5])
    world = np.array([c * twist[0] - sn * twist[1], sn * twist[0] + c * twist[1]])
    assert (A @ world >= b - 1e-7).all()
    assert abs(world[0] * u[1] - world[1] * u[0]) < 1e-9 and float(world @ u) >= 0


def test_navigator_heads_for_the_goal_and_slows_near_it():
    nav = CBFNavigator(_Scene(np.zeros((0, 2)), [10.0, 0.0]), speed=0.5, clearance=0.5)
    assert nav.control(torch.zeros(12)).tolist() == pytest.approx([0.5, 0.0, 0.0])
    near = torch.tensor(_state(x=9.5))
    assert float(nav.control(near)[0]) == pytest.approx(0.5 * 0.5 / 2.0)
    shaky = _state()
    shaky[9] = 1.0  # a roll rate of 1 rad/s: cruise / (1 + balance gain 2 · 1)
    assert float(nav.control(torch.tensor(shaky))[0]) == pytest.approx(0.5 / 3.0)


def test_navigator_stops_short_of_a_tree_dead_ahead():
    # a wall of points 0.6 m ahead, robot driving straight at it
    pts = np.column_stack([np.full(21, 0.6), np.linspace(-1, 1, 21)])
    nav = CBFNavigator(_Scene(pts, [10.0, 0.0]), speed=0.5, clearance=0.5)
    u = nav.velocity(_state(), nav.perception.goal(), pts)
    # approach speed bounded by γ h / (2 d) on the nearest point
    assert u[0] <= nav.gamma * (0.6**2 - 0.5**2) / (2 * 0.6) + 1e-9


def test_acceleration_mode_tracks_the_twist_with_the_low_level_law():
    nav = CBFNavigator(_Scene(np.zeros((0, 2)), [10.0, 0.0]), speed=0.5, clearance=0.5,
                       action_mode="acceleration",
                       tracking=Tracking(tracking_gain=(4.0, 3.0), attitude_gain=(40.0, 10.0)))
    s = _state()
    s[3], s[6] = 0.1, 0.2  # rolled, already moving at 0.2 m/s
    a = nav.control(torch.tensor(s)).numpy()
    assert a.shape == (6,)
    assert a[0] == pytest.approx(4.0 * (0.5 - 0.2))
    assert a[3] == pytest.approx(-40.0 * 0.1)


@pytest.mark.parametrize("kwargs, match", [
    ({"speed": 0.0, "clearance": 0.5}, "speed"),
    ({"speed": 0.5, "clearance": -1.0}, "clearance"),
    ({"speed": 0.5, "clearance": 0.5, "action_mode": "torque"}, "action_mode"),
    ({"speed": 0.5, "clearance": 0.5, "route": {"headway": 0.0}}, "headway"),
])
def test_bad_navigator_configuration_is_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        if isinstance(kwargs.get("route"), dict):  # the settings refuse it as they are built
            kwargs = {**kwargs, "route": RouteRules(**kwargs["route"])}
        CBFNavigator(_Scene(np.zeros((0, 2)), [1.0, 0.0]), **kwargs)


def test_wrong_state_size_is_refused():
    nav = CBFNavigator(_Scene(np.zeros((0, 2)), [1.0, 0.0]), speed=0.5, clearance=0.5)
    with pytest.raises(ValueError, match="12-d state"):
        nav.control(torch.zeros(4))
    with pytest.raises(ValueError, match="12-d state"):
        nav.control(np.zeros(4))


def test_a_numpy_state_gives_the_tensor_states_action_as_numpy():
    """The coordinator's fast loop hands one numpy state to control(): the same action as for
    the state as a tensor, as float64 numpy (CBFNavigator declares numpy_control)."""
    pts = np.column_stack([np.full(9, 1.2), np.linspace(-1, 1, 9)])
    for mode in ("twist", "acceleration"):
        nav = CBFNavigator(_Scene(pts, [10.0, 0.5]), speed=0.5, clearance=0.5,
                           action_mode=mode)
        assert nav.numpy_control
        s = _state(yaw=0.3)
        s[6], s[7] = 0.4, -0.1
        one = nav.control(s)
        assert isinstance(one, np.ndarray) and one.dtype == np.float64
        assert np.array_equal(one, nav.control(torch.as_tensor(s)).numpy())


class _Mapped(_Scene):
    """A scene whose robot keeps a runtime map (the hazards it has felt)."""

    def __init__(self, points, goal):
        super().__init__(points, goal)
        self.runtime_map = RuntimeMap((-10.0, 20.0, -10.0, 10.0), cell=0.2)


def test_a_felt_tilt_becomes_a_remembered_obstacle_the_navigator_backs_away_from():
    scene = _Mapped(np.zeros((0, 2)), [10.0, 0.0])
    nav = CBFNavigator(scene, speed=0.5, clearance=0.5)
    level = nav.control(torch.zeros(12)).numpy()
    assert level[0] == pytest.approx(0.5)
    tilted = _state()
    tilted[3] = 0.35  # rolled: the right side (−y) is low, a wheel in an unseen hole
    assert scene.runtime_map.feel(tilted, (0.0, 0.0))
    (hx, hy, rho), = scene.runtime_map.hazards
    assert hx == pytest.approx(0.0, abs=1e-9) and hy == pytest.approx(-0.3) and rho == 0.0
    # the hazard is inside the clearance: the barrier moves the robot away from it (+y)
    assert nav.control(torch.tensor(_state())).numpy()[1] > 0
    nav.deactivate()  # a new trip: the hazard is still remembered
    assert nav.control(torch.tensor(_state())).numpy()[1] > 0
    nav.forget()  # until the map is cleared
    assert len(scene.runtime_map.hazards) == 0
    assert nav.control(torch.tensor(_state())).numpy()[1] == pytest.approx(0.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_a_hazard_disc_is_kept_at_the_clearance_plus_its_radius_but_never_before_a_tree(seed):
    # a disc of radius ρ is a barrier h = |p − o|² − (d + ρ)², ḣ + γh ≥ 0, kept whenever it
    # can be kept together with the obstacles' barriers; the obstacles' always are
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-3, 3, size=(rng.integers(0, 6), 2))
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) > 0.6]  # the robot is outside every clearance
    scene = _Mapped(pts, rng.uniform(-8, 8, size=2))
    hazard = np.array([[*rng.uniform(-2.5, 2.5, size=2), rng.uniform(0.0, 1.5)]])
    scene.runtime_map.add_hazard(hazard[0, :2], float(hazard[0, 2]))
    nav = CBFNavigator(scene, speed=0.5, clearance=0.5)
    s = _state()
    u = nav.velocity(s, scene.goal(), pts, hazard)
    if len(pts):
        A, b = cbf_constraints(np.zeros(2), pts, 0.5, nav.gamma)
        assert (A @ u >= b - 1e-7).all()
    A_h, b_h = cbf_constraints(np.zeros(2), hazard[:, :2], 0.5 + hazard[0, 2], nav.gamma)
    A_all = np.concatenate([A_h] + ([A] if len(pts) else []))
    b_all = np.concatenate([b_h] + ([b] if len(pts) else []))
    if _reference_qp(np.zeros(2), A_all, b_all) is not None:  # both can be kept: they are
        assert (A_h @ u >= b_h - 1e-6).all()
    # what action() feeds the filter: the perceived points and the map's hazards
    nav2 = CBFNavigator(scene, speed=0.5, clearance=0.5)
    assert np.allclose(nav2.action(s)[:2], nav2.twist(s, u)[:2])


def test_felt_soft_ground_between_trees_never_pushes_the_robot_into_one():
    # the robot has just felt soft ground under itself (a disc around its own position),
    # with trees close on three sides: backing out of the disc would mean hitting a tree, so
    # the filter keeps the trees' barrier and lets the hazard's go
    pts = np.array([[0.7, 0.0], [-0.7, 0.0], [0.0, -0.7], [0.3, 0.65]])
    scene = _Mapped(pts, [0.0, 10.0])
    scene.runtime_map.add_hazard((0.05, 0.05), 1.0)
    nav = CBFNavigator(scene, speed=0.5, clearance=0.5)
    u = nav.velocity(_state(), scene.goal(), pts, scene.runtime_map.hazards)
    A, b = cbf_constraints(np.zeros(2), pts, 0.5, nav.gamma)
    assert (A @ u >= b - 1e-7).all()


def test_handed_control_the_navigator_drives_back_into_the_safety_set():
    # a wall 0.52 m ahead (inside the navigator's 0.5 m clearance margin, outside a safety set
    # d_min >= 0.55), the goal straight through it
    pts = np.column_stack([np.full(41, 0.52), np.linspace(-2, 2, 41)])
    nav = CBFNavigator(_Scene(pts, [10.0, 0.0]), speed=0.5, clearance=0.5,
                       return_clearance=0.65)
    alone = nav.velocity(_state(), nav.perception.goal(), pts)
    assert alone[0] >= -1e-9  # alone it may creep closer: 0.52 m is inside its own barrier
    nav.activate()
    back = nav.velocity(_state(), nav.perception.goal(), pts)
    # d/dt r ≥ γ (0.65² − 0.52²) / (2 · 0.52) > 0 away from the nearest point
    assert -back[0] >= nav.gamma * (0.65**2 - 0.52**2) / (2 * 0.52) - 1e-9
    nav.deactivate()  # a new episode: its own clearance again
    assert np.allclose(nav.velocity(_state(), nav.perception.goal(), pts), alone)


def test_return_clearance_falls_back_to_the_clearance_where_it_cannot_be_met():
    # boxed in at 0.6 m on four sides: no velocity restores 0.65 m from all, 0.5 m holds
    pts = np.array([[0.6, 0.0], [-0.6, 0.0], [0.0, 0.6], [0.0, -0.6]])
    nav = CBFNavigator(_Scene(pts, [10.0, 0.0]), speed=0.5, clearance=0.5,
                       return_clearance=0.65)
    nav.activate()
    u = nav.velocity(_state(), nav.perception.goal(), pts)
    A, b = cbf_constraints(np.zeros(2), pts, 0.5, nav.gamma)
    assert (A @ u >= b - 1e-7).all()
    with pytest.raises(ValueError, match="return_clearance"):
        CBFNavigator(_Scene(pts, [1.0, 0.0]), speed=0.5, clearance=0.5, return_clearance=0.4)


@pytest.mark.parametrize("headway, through", [(0.25, True), (1e-9, False)])
def test_handed_control_the_route_takes_a_gap_narrower_than_the_return_clearance(headway,
                                                                                  through):
    # a wall across the way at x = 2 with one gap 0.6 m from either post: wider than the 0.5 m
    # clearance, narrower than the 0.65 m return clearance, and no other way. Activated, the
    # barrier keeps 0.65 m while a velocity can (stopping always can): with the headway rule
    # it gives way to the 0.5 m barrier once it holds the robot on its route, and the robot
    # drives through; with (almost) none it waits at the gap's mouth
    from cogrun.navigation.planner import RoutePlanner

    ys = np.linspace(-8.0, 8.0, 321)
    wall = np.column_stack([np.full(ys.size, 2.0), ys])[np.abs(ys) >= 0.6 - 1e-9]
    scene = _Scene(wall, [6.0, 0.0])
    scene.runtime_map = RuntimeMap((-2.0, 8.0, -8.0, 8.0), cell=0.1)
    scene.runtime_map.add_points(wall)
    planner = RoutePlanner(scene.runtime_map, keep=0.6, hard=0.5)
    nav = CBFNavigator(scene, speed=0.5, clearance=0.5, return_clearance=0.65, planner=planner,
                       route=RouteRules(headway=headway))
    nav.activate()
    s, dt, closest = _state(), 0.05, np.inf
    for _ in range(400):  # 20 s, the velocity integrated
        u = nav.velocity(s, scene.goal(), wall)
        s[:2] += dt * u
        closest = min(closest, float(np.hypot(*(wall - s[:2]).T).min()))
    assert closest > 0.5 - 0.01  # the 0.5 m barrier always held
    # (waiting: 0.65 m from both posts, 2 − √(0.65² − 0.6²) = 1.75)
    assert (s[0] > 4.0) == through and (through or s[0] == pytest.approx(1.75, abs=0.01))


def test_forest_rational_agent_returns_beyond_the_safety_set_bound():
    from cogrun.envs.forest import RETURN_MARGIN, ForestNav

    env = ForestNav(robot="vehicle", world="stones", seed=0, max_steps=10)
    agent = env.rational_agent()
    assert agent.clearance == env.robot.navigator_clearance
    assert agent.return_clearance == pytest.approx(0.55 + RETURN_MARGIN)
    env.close()
