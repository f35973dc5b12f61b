"""Procedural forest worlds: reproducible, spaced, clear where they must be, loadable."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from cogrun.envs.forest.world import PRESETS, WorldConfig, generate_world, world_mjcf


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_worlds_are_reproducible_spaced_and_clear(preset):
    config = PRESETS[preset]
    a, b, c = (generate_world(preset, seed=s) for s in (3, 3, 4))
    assert np.array_equal(a.trees, b.trees) and np.array_equal(a.heights, b.heights)
    assert not np.array_equal(a.trees, c.trees)
    centres = a.trees[:, :2]
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= config.min_spacing - 1e-9  # Poisson-disk spacing: no overlaps
    lo, hi = config.tree_radius
    assert ((a.trees[:, 2] >= lo) & (a.trees[:, 2] <= hi)).all()
    assert a.clearance(a.home) > config.clearing and a.clearance(a.goal) > config.clearing
    assert np.linalg.norm(a.goal - a.home) == pytest.approx(config.goal_distance)
    for discs in (a.holes, a.dead_zones):  # never on a tree
        for x, y, r in discs:
            assert a.clearance((x, y)) > r
    assert len(a.holes) == config.holes and len(a.dead_zones) == config.dead_zones


def test_density_follows_the_config():
    densities = []
    for seed in range(5):
        w = generate_world("stones", seed=seed, tree_density=0.06)
        densities.append(len(w.trees) / (w.config.size[0] * w.config.size[1]))
    # the clearings remove a little; a Poisson-disk set thinned at random is unbiased otherwise
    assert 0.045 < float(np.mean(densities)) < 0.065


def test_mjcf_loads_with_every_tree():
    w = generate_world("rocky_path", seed=0)
    model = mujoco.MjModel.from_xml_string(world_mjcf(w))
    names = [model.geom(i).name for i in range(model.ngeom)]
    assert sum(n.startswith("tree") for n in names) == len(w.trees)
    assert model.nhfield == 1


@pytest.mark.parametrize("override, match", [
    ({"tree_density": -0.1}, "tree_density"),
    ({"tree_radius": (0.3, 0.1)}, "tree_radius"),
    ({"min_spacing": 0.5}, "min_spacing"),
    ({"goal_distance": 50.0}, "goal_distance"),
    ({"holes": -1}, "holes"),
])
def test_bad_configuration_is_named(override, match):
    with pytest.raises(ValueError, match=match):
        generate_world(WorldConfig(), seed=0, **override)
    with pytest.raises(ValueError, match="unknown world preset"):
        generate_world("swamp", seed=0)


def _walled(gap: tuple[float, float] | None):
    """A stones world whose trees are one wall across x = 20 m (r = 0.3 m every 0.4 m, so
    no way between two of them), open between the centres ``gap`` (y), or no trees at all."""
    w = generate_world(PRESETS["stones"], seed=3)
    w.home, w.goal = np.array([5.0, 8.0]), np.array([35.0, 8.0])
    if gap is None:
        w.trees = np.zeros((0, 3))
        return w
    ys = np.arange(0.2, 16.0, 0.4)
    ys = ys[(ys <= gap[0] + 1e-9) | (ys >= gap[1] - 1e-9)]
    w.trees = np.column_stack([np.full_like(ys, 20.0), ys, np.full_like(ys, 0.3)])
    return w


def test_the_widest_route_is_the_gap_in_a_wall_closed_form():
    # centres 6.6 and 9.8 m: the gap's midpoint (20, 8.2) is 1.6 m from both, 1.3 m from bark
    assert _walled((6.6, 9.8)).widest_route() == pytest.approx(1.3, abs=1e-9)
    # a wider gap: centres 5.8 and 10.6 -> 2.4 - 0.3 = 2.1 m
    assert _walled((5.8, 10.6)).widest_route() == pytest.approx(2.1, abs=1e-9)
    # no gap: a wall from fence to fence (the ends touch the fence) cannot be crossed
    assert _walled((6.6, 6.6)).widest_route() < 0
    # no trees: the fence is the bottleneck, 5 m behind home (x = 5) and beyond the goal
    assert _walled(None).widest_route() == pytest.approx(5.0, abs=1e-9)
    with pytest.raises(ValueError, match="step must be > 0"):
        _walled(None).widest_route(step=0.0)


def test_the_widest_route_agrees_with_a_flood_fill_on_drawn_forests():
    """An independent check: the forest is crossable in {clearance >= c} just below the
    widest route's value, and not just above it (breadth-first search on the same grid)."""
    from collections import deque

    def crossable(world, bound, step=0.1):
        c = world.clearance_map(step)[2]
        free = c >= bound
        start = (round(world.home[1] / step), round(world.home[0] / step))
        goal = (round(world.goal[1] / step), round(world.goal[0] / step))
        seen, queue = {start}, deque([start]) if free[start] else deque()
        while queue:
            i, j = queue.popleft()
            if (i, j) == goal:
                return True
            for u, v in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if 0 <= u < free.shape[0] and 0 <= v < free.shape[1] and free[u, v] \
                        and (u, v) not in seen:
                    seen.add((u, v))
                    queue.append((u, v))
        return False

    for seed in range(3):
        world = generate_world(PRESETS["stones"], seed=seed)
        c = world.widest_route()
        assert crossable(world, c - 1e-6) and not crossable(world, c + 1e-6)


def test_draw_world_is_the_forest_a_life_of_that_seed_drives_in():
    from cogrun.envs.forest import ForestNav
    from cogrun.envs.forest.world import draw_world

    for seed in (0, 1):
        env = ForestNav(robot="vehicle", max_steps=5, seed=seed)
        env.reset()
        drawn = draw_world(PRESETS["stones"], seed)
        assert env.world.seed == drawn.seed
        assert np.array_equal(env.world.trees, drawn.trees)
        env.close()
    # another trip of a life with a forest per trip is another forest
    assert draw_world(PRESETS["stones"], 0, trip=1).seed != draw_world(PRESETS["stones"], 0).seed
