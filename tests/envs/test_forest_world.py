"""Procedural forest worlds: reproducible, spaced, clear where they must be, loadable."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from cogrun.envs.forest_world import PRESETS, WorldConfig, generate_world, world_mjcf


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
