"""Planning beside the fast loop: a deferred planner keeps its route when a replan falls due,
and the route ``refresh`` installs is the one a planner that replans at once makes on the same
map; the fast loop's own moves (a spot avoided) stand over a refresh made meanwhile."""

from __future__ import annotations

import threading

import numpy as np

from cogrun.navigation import RoutePlanner, RuntimeMap
from cogrun.navigation.deferred import refresh

WALL = np.array([[5.0, y] for y in np.arange(-2.0, 2.01, 0.1)])


def _map() -> RuntimeMap:
    return RuntimeMap((-2.0, 12.0, -6.0, 6.0), cell=0.2)


def test_a_snapshot_is_left_as_it_is_by_later_senses():
    m = _map()
    snap = m.snapshot()
    m.add_points(WALL)
    assert m.occupied.any() and not snap.occupied.any() and snap.version != m.version


def test_a_deferred_replan_is_the_one_made_at_once_on_the_same_map():
    now, later = RoutePlanner(_map(), keep=0.6, hard=0.4), RoutePlanner(_map(), keep=0.6,
                                                                          hard=0.4)
    later.deferred = True
    for p in (now, later):
        p.target((0.0, 0.0), (10.0, 0.0))
        p.map.add_points(WALL)
        p.map.ticks += p.period_ticks  # (the map grew for a replan period)
    first = later.route.copy()
    now.target((0.0, 0.0), (10.0, 0.0))
    later.target((0.0, 0.0), (10.0, 0.0))
    assert np.array_equal(later.route, first) and "route" in later.wanted  # kept, asked for
    assert now.replans == 2 and np.abs(now.route[:, 1]).max() > 2.4  # around the wall
    later.distance_to_go((0.0, 0.0), (10.0, 0.0))
    assert refresh(later, threading.Lock()) and later.wanted == {}
    assert np.array_equal(later.route, now.route) and later.replans == now.replans
    assert later.distance_to_go((0.0, 0.0), (10.0, 0.0)) == now.distance_to_go(
        (0.0, 0.0), (10.0, 0.0))
    assert not refresh(later, threading.Lock())  # nothing asked for: nothing done


class _MovesOn:
    """A lock whose second entry first lets the fast loop avoid a spot (as if it did while
    the refresh planned)."""

    def __init__(self, planner: RoutePlanner) -> None:
        self.planner, self.entries, self._lock = planner, 0, threading.Lock()

    def __enter__(self):
        self.entries += 1
        if self.entries == 2:
            self.planner.avoid((3.0, 0.0))
        return self._lock.__enter__()

    def __exit__(self, *exc):
        return self._lock.__exit__(*exc)


def test_the_fast_loops_own_move_stands_over_a_refresh_made_meanwhile():
    planner = RoutePlanner(_map(), keep=0.6, hard=0.4)
    planner.deferred = True
    planner.target((0.0, 0.0), (10.0, 0.0))
    planner.map.add_points(WALL)
    planner.map.ticks += planner.period_ticks
    planner.target((0.0, 0.0), (10.0, 0.0))
    assert refresh(planner, _MovesOn(planner))
    assert planner.route is None and "route" in planner.wanted  # avoid()'s state stood
    assert planner.target((0.0, 0.0), (10.0, 0.0)) is not None  # (no route: planned at once)
