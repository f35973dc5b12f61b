"""The runtime map: cells against the points that made them, the clearance field against a brute
force, soft ground felt after the low-pass's closed-form delay and never on firm ground, tilts
placed under the low side, and a checkpoint that restores the map exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cogrun.navigation.runtime_map import RuntimeMap, resistance, tilt_point

EXTENT = (-4.0, 8.0, -3.0, 5.0)


def _state(x=0.0, y=0.0, roll=0.0, pitch=0.0, yaw=0.0, vx=0.0, vy=0.0):
    s = np.zeros(12)
    s[[0, 1, 3, 4, 5, 6, 7]] = x, y, roll, pitch, yaw, vx, vy
    return s


def test_points_mark_their_cells_and_only_new_cells_bump_the_version():
    m = RuntimeMap(EXTENT, cell=0.5)
    assert m.shape == (16, 24)
    assert m.add_points(np.array([[0.1, 0.1], [0.2, 0.3], [2.6, -1.1], [50.0, 0.0]])) == 2
    assert m.version == 1 and m.occupied.sum() == 2  # the point outside the grid is dropped
    assert m.occupied[m.cell_of((0.1, 0.1))] and m.occupied[m.cell_of((2.6, -1.1))]
    assert m.add_points(np.array([[0.3, 0.4]])) == 0 and m.version == 1  # the same cell
    assert m.add_points(np.zeros((0, 2))) == 0
    # a cell's centre is within half a diagonal of every point it holds
    centre = m.center_of([m.cell_of((2.6, -1.1))])[0]
    assert np.abs(centre - (2.6, -1.1)).max() <= 0.25


def test_a_scan_sees_along_each_ray_up_to_its_end_and_not_behind_a_hit():
    m = RuntimeMap(EXTENT, cell=0.25)
    ends = np.array([[3.0, 0.0], [0.0, 4.0]])
    m.add_scan((0.0, 0.0), ends, np.array([True, False]))
    for x in np.arange(0.0, 3.0, 0.1):
        assert m.seen[m.cell_of((x, 0.0))]
    assert m.occupied[m.cell_of((3.0, 0.0))] and not m.occupied[m.cell_of((0.0, 4.0))]
    assert not m.seen[m.cell_of((4.0, 0.0))]  # behind the hit
    assert m.seen[m.cell_of((0.0, 3.9))]  # a miss: free to the range's end
    assert not m.seen[m.cell_of((-2.0, -2.0))]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_clearance_field_is_the_distance_to_the_nearest_cell_or_rim(seed):
    rng = np.random.default_rng(seed)
    m = RuntimeMap(EXTENT, cell=0.4)
    m.add_points(rng.uniform([-4, -3], [8, 5], size=(rng.integers(1, 12), 2)))
    for _ in range(rng.integers(0, 3)):
        m.add_hazard(rng.uniform([-4, -3], [8, 5]), float(rng.uniform(0, 1.5)))
    field = m.clearance_field()
    cells = np.argwhere(np.ones(m.shape, bool))
    centres = m.center_of(cells)
    occupied = m.center_of(np.argwhere(m.occupied))
    brute = np.hypot(*(centres[:, None, :] - occupied[None]).transpose(2, 0, 1)).min(1)
    for x, y, r in m.hazards:
        brute = np.minimum(brute, np.hypot(centres[:, 0] - x, centres[:, 1] - y) - r)
    assert np.allclose(field[cells[:, 0], cells[:, 1]], brute, atol=1e-9)
    assert m.clearance_field() is field  # cached until the map changes
    m.add_hazard((0.0, 0.0), 0.1)
    assert m.clearance_field() is not field


def test_soft_ground_is_felt_after_the_low_pass_delay_and_marked_where_the_robot_is():
    dt, tau, threshold = 0.005, 0.1, 0.6
    m = RuntimeMap(EXTENT, resistance_threshold=threshold, resistance_tau=tau, dt=dt,
                   zone_radius=0.8)
    alpha = 1 - math.exp(-dt / tau)
    r = 1.5  # the ground holds the robot back by 1.5 m/s² along its motion
    # the low-passed resistance after k steps is r (1 − (1 − α)^k): above the threshold from
    k_star = math.ceil(math.log(1 - threshold / r) / math.log(1 - alpha))
    felt_at = None
    for k in range(1, 200):
        s = _state(x=0.01 * k, vx=0.3)
        if m.feel(s, (r, 0.0)):
            felt_at = k
            break
    assert felt_at == k_star
    (x, y, rho), = m.hazards  # centred zone_ahead in front, along the motion (+x)
    assert (x, y, rho) == pytest.approx((0.01 * k_star + m.zone_ahead, 0.0, 0.8))
    assert m.hazard_kinds == ["soft"]
    assert m.hazard_version == 1 and m.ticks == k_star
    # still on soft ground a little further: nothing new within `spacing`, then a new mark
    assert not m.feel(_state(x=0.01 * k_star + 0.1, vx=0.3), (r, 0.0))
    assert m.feel(_state(x=0.01 * k_star + 0.3, vx=0.3), (r, 0.0))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_firm_ground_and_a_robot_standing_still_feel_nothing(seed):
    rng = np.random.default_rng(seed)
    m = RuntimeMap(EXTENT, resistance_threshold=0.6)
    for _ in range(400):
        v = rng.normal(0, 0.5, size=2)
        # braking harder than asked, or pushed ahead, or noise below the threshold
        short = rng.uniform(-3.0, 0.55) * v / max(np.hypot(*v), 1e-9) + rng.normal(0, 0.05, 2)
        assert not m.feel(_state(vx=v[0], vy=v[1]), short)
    for _ in range(200):  # held back hard, but not moving: no ground is felt
        assert not m.feel(_state(vx=0.01), (3.0, 0.0))
    assert len(m.hazards) == 0


def test_resistance_is_the_shortfall_along_the_motion():
    assert resistance((2.0, 1.0), (0.0, 0.5)) == pytest.approx(1.0)
    assert resistance((2.0, 1.0), (0.3, 0.4)) == pytest.approx((0.6 + 0.4) / 0.5)
    assert resistance((5.0, 5.0), (0.0, 0.0)) == 0.0


@pytest.mark.parametrize("roll, pitch, yaw, side", [
    (0.35, 0.0, 0.0, (0.0, -1.0)),       # rolled right: the low side is −y
    (0.0, 0.35, 0.0, (1.0, 0.0)),        # nose down
    (0.0, 0.35, math.pi / 2, (0.0, 1.0)),  # nose down, facing +y
])
def test_a_tilt_is_marked_under_the_low_side(roll, pitch, yaw, side):
    m = RuntimeMap(EXTENT, tilt_threshold=0.25, tilt_offset=0.3, hole_radius=0.2)
    assert not m.feel(_state(x=1.0, y=1.0, roll=0.2 * roll, pitch=0.2 * pitch, yaw=yaw),
                      (0, 0))
    assert m.feel(_state(x=1.0, y=1.0, roll=roll, pitch=pitch, yaw=yaw), (0, 0))
    (x, y, rho), = m.hazards
    assert (x, y) == pytest.approx((1.0 + 0.3 * side[0], 1.0 + 0.3 * side[1]), abs=1e-9)
    assert rho == 0.2 and m.hazard_kinds == ["tilt"]
    assert tilt_point(_state(), 0.3) is None  # level


def test_hazard_clearance_is_signed_and_a_checkpoint_restores_the_map_exactly():
    m = RuntimeMap(EXTENT, cell=0.5)
    assert m.hazard_clearance((0.0, 0.0)) == math.inf
    m.add_hazard((2.0, 0.0), 1.0)
    m.add_hazard((2.0, 3.0), 0.0, kind="tilt")
    assert m.hazard_clearance((0.0, 0.0)) == pytest.approx(1.0)
    assert m.hazard_clearance((2.5, 0.0)) == pytest.approx(-0.5)  # inside the disc
    m.add_scan((0.0, 0.0), np.array([[3.0, 1.0], [-2.0, 2.0]]), np.array([True, True]))
    for _ in range(7):
        m.feel(_state(vx=0.2), (0.1, 0.0))
    state = m.state_dict()
    other = RuntimeMap((-1.0, 1.0, -1.0, 1.0), cell=0.5)  # restored: its extent is taken
    other.load_state_dict(state)
    assert other.extent == m.extent and other.shape == m.shape
    assert (other.occupied == m.occupied).all() and (other.seen == m.seen).all()
    assert np.array_equal(other.hazards, m.hazards) and other.hazard_kinds == m.hazard_kinds
    assert (other.version, other.hazard_version, other.ticks) == (m.version, m.hazard_version,
                                                                  m.ticks)
    assert other._felt == m._felt
    with pytest.raises(ValueError, match="cells"):
        RuntimeMap(EXTENT, cell=0.2).load_state_dict(state)
    m.clear()
    assert not m.occupied.any() and len(m.hazards) == 0 and m.version == 0


def test_recenter_keeps_the_object_and_empties_it():
    m = RuntimeMap(EXTENT, cell=0.5)
    m.add_points(np.array([[1.0, 1.0]]))
    m.recenter((0.0, 10.0, 0.0, 4.0), label="forest b")
    assert m.shape == (8, 20) and not m.occupied.any() and m.label == "forest b"


@pytest.mark.parametrize("kwargs, match", [
    ({"extent": (1.0, 0.0, 0.0, 1.0)}, "extent"),
    ({"extent": (0.0, math.inf, 0.0, 1.0)}, "extent"),
    ({"cell": 0.0}, "cell"),
    ({"zone_radius": -1.0}, "zone_radius"),
    ({"resistance_tau": 0.0}, "resistance_tau"),
])
def test_bad_map_configuration_is_named(kwargs, match):
    kwargs = {"extent": EXTENT, **kwargs}
    with pytest.raises(ValueError, match=match):
        RuntimeMap(**kwargs)
    m = RuntimeMap(EXTENT)
    with pytest.raises(ValueError, match="kind"):
        m.add_hazard((0, 0), 1.0, kind="mud")
    with pytest.raises(ValueError, match="finite"):
        m.add_hazard((math.nan, 0), 1.0)
