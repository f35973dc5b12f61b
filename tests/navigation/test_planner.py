"""The route planner: the search against an independent Dijkstra, the cost shape against its
closed form, a gap the safety set closes planned around (and a wide one through), and the
replanning rules."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from cogrun.navigation.planner import RoutePlanner, cell_costs, plan_route, pursuit_target
from cogrun.navigation.runtime_map import RuntimeMap


def _route_cost(cost, cells):
    """An 8-connected route's cost: each step costs the mean of its cells times its length."""
    total = 0.0
    for (i, j), (k, m) in itertools.pairwise(cells):
        assert max(abs(i - k), abs(j - m)) == 1
        total += 0.5 * (cost[i, j] + cost[k, m]) * np.hypot(i - k, j - m)
    return total


def _dijkstra(cost, start, goal):
    """The least route cost over the same graph, by scipy's Dijkstra (independent of
    scikit-image)."""
    h, w = cost.shape
    rows, cols, vals = [], [], []
    for i in range(h):
        for j in range(w):
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    k, m = i + di, j + dj
                    if (di or dj) and 0 <= k < h and 0 <= m < w and np.isfinite(cost[i, j]) \
                            and np.isfinite(cost[k, m]):
                        rows.append(i * w + j)
                        cols.append(k * w + m)
                        vals.append(0.5 * (cost[i, j] + cost[k, m]) * np.hypot(di, dj))
    graph = coo_matrix((vals, (rows, cols)), shape=(h * w, h * w)).tocsr()
    return float(dijkstra(graph, indices=start[0] * w + start[1])[goal[0] * w + goal[1]])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_route_is_a_least_cost_route(seed):
    rng = np.random.default_rng(seed)
    cost = rng.uniform(1.0, 5.0, size=(9, 11))
    cost[rng.random(cost.shape) < 0.25] = np.inf
    start, goal = (0, 0), (8, 10)
    cost[start] = cost[goal] = 1.0
    best = _dijkstra(cost, start, goal)
    cells = plan_route(cost, start, goal)
    if not np.isfinite(best):
        assert cells is None
        return
    assert cells[0] == start and cells[-1] == goal
    assert all(np.isfinite(cost[c]) for c in cells)
    assert _route_cost(cost, cells) == pytest.approx(best, rel=1e-9)


def test_cell_costs_closed_form():
    c = np.array([3.0, 2.0, 1.5, 1.2, 1.0, 0.5, 0.0, -0.4])
    cost = cell_costs(c, c == 0.0, np.zeros(8, bool), keep=1.2, hard=0.6, prefer=1.0,
                      narrow=30.0, blocked=300.0)
    want = [1.0, 1.2, 1.7, 2.0, 2.0 + 30.0 / 3, 2.0 + 30.0 + 300.0, np.inf, 332.0]
    assert cost.tolist() == pytest.approx(want)
    with pytest.raises(ValueError, match="keep >= hard"):
        cell_costs(c, keep=0.5, hard=0.6)


def _wall(gap_width: float) -> RuntimeMap:
    """A row of tree points across x = 5 from y = −4 to 4, with a gap of ``gap_width`` at y = 0
    (bark to bark), and more wall beyond, so the detour runs around y = ±4.5."""
    m = RuntimeMap((-2.0, 12.0, -8.0, 8.0), cell=0.1)
    ys = np.arange(-4.0, 4.0001, 0.05)
    ys = ys[np.abs(ys) > gap_width / 2]
    m.add_points(np.column_stack([np.full(len(ys), 5.0), ys]))
    m.seen[:] = True  # all of it known
    return m


def test_a_gap_the_safety_set_closes_is_planned_around_and_a_wide_one_through():
    keep, hard = 1.0, 0.5
    closed = RoutePlanner(_wall(1.2), keep=keep, hard=hard)  # needs 2 · keep = 2 m
    path = closed.plan((0.0, 0.0), (10.0, 0.0))
    assert np.abs(path[:, 1]).max() > 4.0  # around the wall's end
    open_ = RoutePlanner(_wall(3.0), keep=keep, hard=hard)
    path = open_.plan((0.0, 0.0), (10.0, 0.0))
    assert np.abs(path[:, 1]).max() < 1.0  # through the gap
    # the route keeps `keep` from the wall wherever it can: all the way through the wide gap
    field = open_.map.clearance_field()
    assert min(field[open_.map.cell_of(p)] for p in path) >= keep - 1e-9


@pytest.mark.parametrize("half_gap, through", [(1.15, True), (0.7, False)])
def test_a_gap_the_hard_clearance_fits_is_not_closed_by_the_grid(half_gap, through):
    # a wall from edge to edge with one gap; its ends at y = ±half_gap fall in cells whose
    # centres are nearer (1.1), and no cell centre lies on y = 0: between cell centres the
    # 1.15 m gap measures 1.0 m, below hard = 1.1, though the robot fits. The slack (a cell's
    # diagonal) keeps it open; a gap of 0.7 m stays closed (the plan relaxes through it)
    m = RuntimeMap((-2.0, 12.0, -8.0, 8.0), cell=0.2)
    ys = np.linspace(-8.0, 8.0, 1601)
    m.add_points(np.column_stack([np.full(ys.size, 5.0), ys])[np.abs(ys) >= half_gap - 1e-9])
    planner = RoutePlanner(m, keep=1.3, hard=1.1)
    assert planner.slack == pytest.approx(0.2 * np.sqrt(2.0))
    path = planner.plan((0.0, 0.0), (10.0, 0.0))
    assert planner.relaxed != through and np.abs(path[:, 1]).max() < half_gap
    gap = m.clearance_field()[m.cell_of((5.1, 0.1))]  # between cell centres
    assert gap + planner.slack >= planner.hard if through else gap + planner.slack < planner.hard
    if through:
        assert gap == pytest.approx(1.0) and gap < planner.hard


def test_with_no_way_around_the_closed_gap_the_plan_relaxes_through_it():
    m = _wall(1.2)
    m.add_points(np.column_stack([np.full(161, 5.0), np.linspace(-8.0, 8.0, 161)])
                 [np.abs(np.linspace(-8.0, 8.0, 161)) > 0.6])  # the wall from edge to edge
    planner = RoutePlanner(m, keep=1.0, hard=0.8)  # the gap's 0.6 m is closed
    path = planner.plan((0.0, 0.0), (10.0, 0.0))
    assert planner.relaxed and np.abs(path[:, 1]).max() < 0.5  # the only way: the gap
    assert not any(m.occupied[m.cell_of(p)] for p in path)


def test_a_robot_inside_the_hard_clearance_or_a_hazard_still_gets_a_route_out():
    m = _wall(1.2)
    m.add_hazard((0.0, 0.0), 1.0)  # the robot has just felt soft ground under itself
    planner = RoutePlanner(m, keep=1.0, hard=0.5)
    path = planner.plan((0.0, 0.0), (10.0, 0.0))
    assert path is not None and np.hypot(*path[-1]) == pytest.approx(10.0)
    assert not planner.relaxed  # out of the disc the shortest way, then open ground
    field = m.clearance_field()
    inside = [field[m.cell_of(p)] < planner.hard for p in path]
    k = inside.index(False)
    assert not any(inside[k:])  # once out, never back in


def test_a_robot_in_the_band_of_a_hazard_just_felt_leaves_it_on_the_way_to_the_goal():
    # a hazard felt just ahead (rim 0.1 m from the robot, band to 0.8 m from its centre):
    # the nearest open cell is behind the robot (x = -0.5); the way on goes round the disc
    # inside the band, forward, and never into the disc itself
    m = RuntimeMap((-2.0, 12.0, -6.0, 6.0), cell=0.1)
    m.seen[:] = True
    m.add_hazard((0.3, 0.0), 0.2)
    field = m.clearance_field()
    on = RoutePlanner(m, keep=0.8, hard=0.6).plan((0.0, 0.0), (10.0, 0.0))
    assert on[:, 0].min() > -0.15 and all(field[m.cell_of(p)] >= 0.0 for p in on)
    # with the band opened no farther than the robot's own cell: the old rule, back first
    back = RoutePlanner(m, keep=0.8, hard=0.6, escape=0.05).plan((0.0, 0.0), (10.0, 0.0))
    assert back[1:, 0].min() < -0.4

    def length(path):
        return float(np.hypot(*np.diff(path, axis=0).T).sum())

    assert length(on) < length(back) - 0.5


def test_replans_when_due_only():
    m = _wall(3.0)
    planner = RoutePlanner(m, keep=1.0, hard=0.5, replan_period=0.5, dt=0.005, off_route=1.0)
    goal = (10.0, 0.0)
    assert planner.target((0.0, 0.0), goal) is not None and planner.replans == 1
    planner.target((0.2, 0.0), goal)
    assert planner.replans == 1  # nothing changed
    m.add_points(np.array([[8.0, 3.0]]))
    m.ticks += 10
    planner.target((0.2, 0.0), goal)
    assert planner.replans == 1  # the map grew, but within the period
    m.ticks += 100
    planner.target((0.2, 0.0), goal)
    assert planner.replans == 2  # a period later
    m.add_hazard((6.0, 0.0), 0.3)
    planner.target((0.2, 0.0), goal)
    assert planner.replans == 3  # a hazard: at once
    planner.target((0.2, 3.0), goal)
    assert planner.replans == 4  # off the route
    planner.target((0.2, 3.0), (10.0, 1.0))
    assert planner.replans == 5  # another goal
    planner.reset()
    assert planner.route is None and planner.target((0.2, 3.0), goal) is not None


def test_an_avoided_spot_is_closed_for_the_trip_and_forces_a_replan():
    planner = RoutePlanner(_wall(3.0), keep=1.0, hard=0.5)
    before = planner.costs()
    path = planner.plan((0.0, 0.0), (10.0, 0.0))
    assert np.abs(path[:, 1]).max() < 1.0  # through the gap
    planner.avoid((5.0, 0.0))  # the filter held the robot in the gap: closed, radius keep
    assert planner.route is None
    after = planner.costs()
    m = planner.map
    assert not np.isfinite(after[m.cell_of((5.0, 0.0))])
    assert after[m.cell_of((0.0, 6.0))] == before[m.cell_of((0.0, 6.0))]
    path = planner.target((0.0, 0.0), (10.0, 0.0))  # the next call replans: around the wall
    assert np.abs(planner.route[:, 1]).max() > 4.0 and path is not None
    relaxed = planner.costs(strict=False)  # a relaxed plan may cross it, at a cost
    assert relaxed[m.cell_of((5.0, 0.0))] >= planner.blocked
    for k in range(planner.max_avoided + 1):  # only the last few spots are kept
        planner.avoid((-1.0, float(k)), radius=0.2)
    assert len(planner._avoid) == planner.max_avoided
    planner.reset()  # a new trip forgets the spots
    assert np.array_equal(planner.costs(), before)


def test_pursuit_looks_ahead_along_the_route():
    route = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
    arc = np.array([0.0, 1.0, 2.0, 3.0])
    target, left = pursuit_target(route, arc, (0.0, 0.1), 1.5)
    assert target.tolist() == [1.0, 1.0] and left == pytest.approx(0.1 + 3.0)
    target, left = pursuit_target(route, arc, (1.1, 1.9), 1.5)
    assert target.tolist() == [1.0, 2.0] and left == pytest.approx(np.hypot(0.1, 0.1))


def _line(a, b, step=0.05):
    n = int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / step)) + 1
    return np.linspace(a, b, n)


def test_a_route_that_winds_past_itself_is_followed_on_not_round_again():
    # a pocket open to the south (the robot at its top) beside a corridor: the goal lies 1.4 m
    # away through the wall, so the route runs down the pocket, round the arm, up the corridor
    m = RuntimeMap((-3.0, 4.0, -7.0, 4.0), cell=0.1)
    walls = [((-0.7, -4.0), (-0.7, 1.0)), ((0.7, -4.0), (0.7, 1.0)), ((-0.7, 1.0), (0.7, 1.0)),
             ((2.1, -5.0), (2.1, 3.0))]
    m.add_points(np.concatenate([_line(a, b) for a, b in walls]))
    planner = RoutePlanner(m, keep=0.5, hard=0.3, off_route=1.0, lookahead=1.0)
    start, goal = (0.0, 0.3), (1.4, 0.5)
    route = planner.plan(start, goal)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])
    assert route[:, 1].min() < -4.0 and arc[-1] > 9.0  # round the arm's end
    up = np.flatnonzero((route[:, 0] > 1.0) & (route[:, 1] > -2.0))[0]  # up the corridor
    for point in route[: up + 1]:  # the robot drives the route this far
        planner.target(point, goal)
    early = np.flatnonzero(route[:, 0] < 0.3)
    j = early[np.argmin(np.hypot(*(route[early] - route[up]).T))]  # the pocket's stretch
    assert np.hypot(*(route[j] - route[up])) < 1.6 and arc[up] - arc[j] > 4.0
    pushed = route[up] + 0.6 * (route[j] - route[up])  # the filter pushed it towards the pocket
    replans = planner.replans
    target, left = planner.target(pushed, goal)
    assert planner.replans == replans  # still within off_route of its own stretch
    assert target[0] > 1.0 and target[1] > route[up, 1]  # on up the corridor
    assert left < arc[-1] - arc[up] + 1.0
    # the nearest route point over the whole route is the pocket's: pursuit from it would
    # drive the robot back down the pocket and round the arm again
    whole, _ = pursuit_target(route, arc, pushed, 1.0)
    assert whole[0] < 0.7 and whole[1] < route[j, 1]
    # a robot carried past the stretch ahead of its match (or back) is off the route: replan
    planner.target((0.0, 0.3), goal)
    assert planner.replans == replans + 1


def test_bad_planner_configuration_is_named():
    m = RuntimeMap((-1.0, 1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="replan_period"):
        RoutePlanner(m, keep=1.0, hard=0.5, replan_period=0.0)
    with pytest.raises(ValueError, match=r"window must be > 0, got -1\.0"):
        RoutePlanner(m, keep=1.0, hard=0.5, window=-1.0)
    with pytest.raises(ValueError, match="keep >= hard"):
        RoutePlanner(m, keep=0.4, hard=0.5)
