"""ForestNav: specs, perception against closed forms, events that really happen, rewards against
their definitions, the non-stationary switch, bad configuration, and the CBF navigator driving
seeded worlds without a collision or a fall."""

from __future__ import annotations

import math

import gymnasium
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import GymWrapper, TransformedEnv
from torchrl.envs.utils import check_env_specs

import cogrun.envs  # noqa: F401  (registers the gymnasium ids)
from cogrun.envs import EnergyTrigger, SafetyCoordinator, ShieldTrigger
from cogrun.envs.forest import (
    EVENTS,
    REWARD_TERMS,
    ForestNav,
    Rates,
    Sensing,
    WorldDraw,
    braking_room,
)
from cogrun.envs.forest.robots import ROBOTS
from cogrun.envs.forest.shield import _room_kernel
from cogrun.envs.forest.world import WorldConfig, generate_world

# big enough that the fence around the world is out of the rangefinder's reach from home
FLAT = WorldConfig(size=(60.0, 40.0), tree_density=0.0, roughness=0.0, swales=0, holes=0,
                   dead_zones=0)


def _flat_world(trees=(), holes=(), dead_zones=()):
    w = generate_world(FLAT, seed=0)
    w.trees = np.array(trees, dtype=float).reshape(-1, 3)
    w.holes = np.array(holes, dtype=float).reshape(-1, 3)
    w.dead_zones = np.array(dead_zones, dtype=float).reshape(-1, 3)
    return w


def _drive(env, action, steps, td=None):
    td = env.reset() if td is None else td
    out = []
    for _ in range(steps):
        td.set("action", torch.as_tensor(action, dtype=torch.float32))
        td = env.step(td)["next"]
        out.append(td.clone())
        if bool(td["done"]):
            break
    return out


@pytest.mark.parametrize("robot", sorted(ROBOTS))
@pytest.mark.parametrize("action_mode", ["twist", "acceleration"])
def test_specs_hold_bare_and_with_the_coordinator(robot, action_mode):
    base = ForestNav(robot=robot, action_mode=action_mode, seed=0)
    check_env_specs(base)
    env = TransformedEnv(ForestNav(robot=robot, action_mode=action_mode, seed=0),
                         SafetyCoordinator(base.rational_agent(), base.safety_set,
                                           activation_weight=base.activation_weight))
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "observation"].shape == (3, 12 + 24 + 2)
    assert td["next", "action_applied"].shape[-1] == (3 if action_mode == "twist" else 6)


def test_depth_perception_specs_and_what_it_sees():
    w = _flat_world()
    tree_x = w.home[0] + 3.0
    w.trees = np.array([[tree_x, w.home[1], 0.3]])
    env = ForestNav(robot="vehicle", world=w, sensing=Sensing(perception="depth"))
    check_env_specs(env)
    z = env.reset()["perception"].numpy()
    assert ((z >= 0) & (z <= 1)).all()
    # the central sectors look at the tree: the camera sits on the front face, 0.25 m ahead
    front = z[len(z) // 2 - 1: len(z) // 2 + 1].min() * env.ray_range
    assert front == pytest.approx(3.0 - 0.3 - ROBOTS["vehicle"].half_size[0], abs=0.1)
    assert z.max() == pytest.approx(1.0)  # elsewhere: nothing within range


@pytest.mark.parametrize("robot", ["vehicle", "quadruped"])
def test_gymnasium_registration_and_check_env(robot):
    env = gymnasium.make("cogrun/ForestNav-v0", robot=robot, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (38,) and set(info["events"]) == set(EVENTS)
    frame = env.render()
    assert frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
    torchrl_env = GymWrapper(gymnasium.make("cogrun/ForestNav-v0", robot=robot))
    check_env_specs(torchrl_env)


def test_worlds_and_trajectories_are_reproducible():
    a, b, c = (ForestNav(robot="vehicle", seed=s) for s in (5, 5, 6))
    ra, rb, _ = (_drive(e, [0.8, 0.1, 0.2], 20) for e in (a, b, c))
    assert np.array_equal(a.world.trees, b.world.trees)
    assert not np.array_equal(a.world.trees, c.world.trees)
    assert torch.equal(torch.stack([t["state"] for t in ra]), torch.stack([t["state"] for t in rb]))


def test_each_trips_world_is_a_function_of_seed_and_trip():
    a = ForestNav(robot="vehicle", seed=5)
    worlds = []
    for _ in range(3):
        a.reset()
        worlds.append(a.world.trees.copy())
    assert not np.array_equal(worlds[0], worlds[1])
    b = ForestNav(robot="vehicle", seed=5)
    b.set_random_state({"episode": 1})  # a life resumed before its third trip redraws it
    b.reset()
    assert np.array_equal(b.world.trees, worlds[2])
    fixed = ForestNav(robot="vehicle", seed=5, draw=WorldDraw(per_episode=False))
    fixed.reset()
    first = fixed.world.trees.copy()
    fixed.reset()
    assert np.array_equal(fixed.world.trees, first) and np.array_equal(first, worlds[0])


def test_rangefinder_distance_is_the_closed_form_and_follows_odometry():
    w = _flat_world(trees=[[0.0, 0.0, 0.2]])
    w.trees[0, :2] = w.home + np.array([3.0, 0.5])
    env = ForestNav(robot="vehicle", world=w)
    td = env.reset()
    # from the sensor (above the body centre) to the tree surface, horizontally
    centre = td["state"][:2].numpy() + w.home
    expected = float(np.hypot(*(w.trees[0, :2] - centre)) - 0.2)
    assert float(td["safety_state"][0]) == pytest.approx(expected, abs=0.01)
    sector = int(np.argmin(td["perception"].numpy()))
    bearing = math.atan2(0.5, 3.0)  # sectors tile [-π, π) from the robot's heading
    assert sector == int((bearing + math.pi) / (2 * math.pi / 24))
    for t in _drive(env, [0.6, 0.0, 0.0], 40, td):
        # d_min (perceived, propagated by odometry between scans) vs the true clearance less
        # the stopping distance at the speed closing on the tree
        s = t["state"].numpy().astype(np.float64)
        towards = w.trees[0, :2] - (s[:2] + w.home)
        closing = max(float(towards @ s[6:8]) / float(np.hypot(*towards)), 0.0)
        braking = closing**2 / (2 * ROBOTS["vehicle"].accel_limit[0])
        assert float(t["safety_state"][0]) == pytest.approx(
            float(t["metrics", "obstacle_distance"]) - braking, abs=0.02)


def test_collision_is_seen_and_the_navigator_avoids_it():
    w = _flat_world(trees=[[0.0, 0.0, 0.25]])
    w.trees[0, :2] = w.home + np.array([3.0, 0.0])
    env = ForestNav(robot="vehicle", world=w)
    steps = _drive(env, [1.0, 0.0, 0.0], 100)
    hits = [bool(t["events", "collision"]) for t in steps]
    assert any(hits)
    first = hits.index(True)
    # contact happens where the body's front face meets the bark
    assert float(steps[first]["metrics", "obstacle_distance"]) <= \
        ROBOTS["vehicle"].half_size[0] + 0.02
    assert env.summary()["collisions"] >= 1
    # the same world, the coordinator with the CBF navigator: no contact, ever
    base = ForestNav(robot="vehicle", world=w)
    safe = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set))
    steps = _drive(safe, [1.0, 0.0, 0.0], 200)
    assert not any(bool(t["events", "collision"]) for t in steps)
    assert any(bool(t["rational"]) for t in steps)
    # handed over at d_min < 0.55 at 1 m/s, it brakes inside the footprint's margin
    closest = min(float(t["metrics", "obstacle_distance"]) for t in steps)
    assert closest > ROBOTS["vehicle"].half_size[0] + 0.05


@pytest.mark.parametrize("braking", [True, False])
def test_closing_fast_the_coordinator_hands_over_in_time_to_stop(braking):
    # full twist forward and sideways (1.41 m/s) at a tree: with d_min ≥ 0.55 m alone the
    # Rational-Agent gets the robot too late to stop; the braking-aware d_min hands it over early
    w = _flat_world(trees=[[0.0, 0.0, 0.25]])
    w.trees[0, :2] = w.home + np.array([3.0, 3.0])
    base = ForestNav(robot="vehicle", world=w)
    if not braking:
        base.perception.braking.brake = math.inf  # the plain distance
    safe = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set))
    steps = _drive(safe, [1.0, 1.0, 0.0], 200)
    assert any(bool(t["rational"]) for t in steps)
    closest = min(float(t["metrics", "obstacle_distance"]) for t in steps)
    if braking:
        assert not any(bool(t["events", "collision"]) for t in steps)
        assert closest > float(np.hypot(*ROBOTS["vehicle"].half_size[:2])) + 0.05
    else:  # what the plain 0.55 m did in a learning run: closer than the footprint allows
        assert closest < float(np.hypot(*ROBOTS["vehicle"].half_size[:2])) + 0.05


def test_a_deep_hole_is_a_loss_of_balance_that_ends_the_episode():
    w = _flat_world(holes=[[0.0, 0.0, 0.4]])
    w.holes[0, :2] = w.home + np.array([2.0, 0.0])
    ny, nx = w.heights.shape
    xs, ys = np.linspace(0, w.config.size[0], nx), np.linspace(0, w.config.size[1], ny)
    pit = np.hypot(xs[None, :] - w.holes[0, 0], ys[:, None] - w.holes[0, 1]) < 0.4
    w.heights = w.heights + 0.5
    w.heights[pit] -= 0.5
    # (no remembered tilt in d_min)
    env = ForestNav(robot="vehicle", world=w, sensing=Sensing(memory=False))
    steps = _drive(env, [1.0, 0.0, 0.0], 100)
    last = steps[-1]
    assert bool(last["events", "loss_of_balance"]) and bool(last["terminated"])
    assert env.summary()["loss_of_balance"]
    # the fall costs the step's reward for every step left in the trip: never worth more to
    # a learner than driving on
    step = sum(env.reward_weights[k] * float(last["reward_terms", k]) for k in REWARD_TERMS
               if k != "fall")
    left = env.max_steps - len(steps)
    assert float(last["reward_terms", "fall"]) == pytest.approx(step * left, rel=1e-4)
    assert float(last["reward"]) == pytest.approx(step * (1 + left), rel=1e-4)
    assert all(float(t["reward_terms", "fall"]) == 0.0 for t in steps[:-1])
    # perception never saw it: nothing within range the whole way, so d_min is the room left
    # inside the sensor's range after braking, R − |v|²/(2a)
    for t in steps:
        v = t["state"][6:8].double()
        horizon = env.ray_range - float(v @ v) / (2 * ROBOTS["vehicle"].accel_limit[0])
        assert float(t["safety_state"][0]) == pytest.approx(horizon, abs=1e-5)


@pytest.mark.parametrize("robot", ["vehicle", "quadruped"])
def test_the_low_level_controller_holds_the_robot_on_a_slope(robot):
    w = _flat_world()
    ny, nx = w.heights.shape
    w.heights = np.tile(0.15 * np.linspace(0, w.config.size[0], nx), (ny, 1))  # 8.5° uphill
    env = ForestNav(robot=robot, world=w)
    start = env.reset()["state"][:2].clone()
    steps = _drive(env, [0.0, 0.0, 0.0], 60)  # told to stand still for 3 s
    # frictionless supports: without the controller it would roll back ~2 m in 3 s
    assert float((steps[-1]["state"][:2] - start).norm()) < 0.05
    steps = _drive(env, [0.5, 0.0, 0.0], 60, steps[-1])  # and it climbs at the asked speed
    assert float(steps[-1]["state"][6]) == pytest.approx(0.5 * math.cos(math.atan(0.15)),
                                                         abs=0.05)


def test_dead_zone_slows_the_robot_and_is_counted_once_per_trip():
    w = _flat_world(dead_zones=[[0.0, 0.0, 1.0]])
    w.dead_zones[0, :2] = w.home + np.array([3.0, 0.0])
    env = ForestNav(robot="vehicle", world=w)
    steps = _drive(env, [1.0, 0.0, 0.0], 160)
    inside = [t for t in steps if bool(t["events", "dead_zone"])]
    outside = [t for t in steps[:40] if not bool(t["events", "dead_zone"])]
    assert inside and env.summary()["dead_zone_encounters"] == 1
    assert max(float(t["state"][6]) for t in inside[5:]) < 0.4  # soft ground: a crawl
    assert max(float(t["state"][6]) for t in outside) > 0.8


def test_goal_reached_ends_the_episode_with_its_time():
    w = _flat_world()
    env = ForestNav(robot="vehicle", world=w,
                    draw=WorldDraw(goal=tuple(w.home + np.array([3.0, 0.0]))))
    steps = _drive(env, [1.0, 0.0, 0.0], 200)
    assert bool(steps[-1]["events", "goal_reached"]) and bool(steps[-1]["terminated"])
    summary = env.summary()
    assert summary["goal_reached"] and summary["time_to_goal"] == pytest.approx(
        len(steps) / 20.0)
    # within GOAL_RADIUS of the goal
    assert float(np.hypot(*(steps[-1]["state"][:2].numpy() - [3.0, 0.0]))) < 1.0 + 0.06


@pytest.mark.parametrize("action_mode", ["twist", "acceleration"])
def test_reward_terms_are_the_papers_formulas(action_mode):
    env = ForestNav(robot="quadruped", action_mode=action_mode, seed=1)
    td = env.reset()
    rng = np.random.default_rng(0)
    prev = np.zeros(env.action_spec.shape[-1])
    r = ROBOTS["quadruped"]
    for _ in range(5):
        a = rng.uniform(-0.5, 0.5, env.action_spec.shape[-1]).astype(np.float32)
        td.set("action", torch.as_tensor(a))
        td = env.step(td)["next"]
        s, y = td["state"].numpy().astype(float), td["safety_state"].numpy().astype(float)
        terms = {k: float(td["reward_terms", k]) for k in REWARD_TERMS}
        goal = env.goal()
        assert terms["goaldistance"] == pytest.approx(-((s[:2] - goal) ** 2).sum(), rel=1e-4)
        # R_ps reads the plain perceived distance; the safety state's d_min less braking
        d_min = env.perception.rangefinder.nearest(s)
        assert y[0] <= d_min + 1e-5
        assert terms["pathsafety"] == pytest.approx(-1 / (d_min + 0.1), rel=1e-4)
        assert terms["jerk"] == pytest.approx(-((a - prev) ** 2).sum(), rel=1e-4)
        dev = np.array([y[1] - r.nominal_height, s[3], s[4], s[8], s[9], s[10]])
        assert terms["sta"] == pytest.approx(-(np.array(r.stability_weights) * dev**2).sum(),
                                             rel=1e-3, abs=1e-6)
        vx = math.cos(s[5]) * s[6] + math.sin(s[5]) * s[7]
        vy = -math.sin(s[5]) * s[6] + math.cos(s[5]) * s[7]
        assert terms["velocity"] == pytest.approx(-(0.1 / (abs(vx) + 0.1) + vy * vy), rel=1e-3)
        expected = sum(env.reward_weights[k] * v for k, v in terms.items())
        assert float(td["reward"]) == pytest.approx(expected, rel=1e-4)
        prev = a
    # the paper's weights: the end-to-end task adds the jerk term
    assert env.reward_weights["jerk"] == (0.0002 if action_mode == "acceleration" else 0.0)
    assert env.activation_weight == 0.5 and ForestNav(robot="vehicle").activation_weight == 0.3


@pytest.mark.parametrize("preset", ["stones", "leaves", "rocky_path"])
def test_specs_hold_in_every_world_preset(preset):
    check_env_specs(ForestNav(robot="quadruped", world=preset, seed=0))
    env = gymnasium.make("cogrun/ForestNav-v0", robot="vehicle", world=preset)
    check_env(env.unwrapped, skip_render_check=True)


def test_switching_worlds_keeps_the_specs():
    env = ForestNav(robot="vehicle", world="stones", seed=0)
    spec = env.observation_spec.clone()
    env.reset()
    trees_before = env.world.trees
    env.set_world("rocky_path")
    env.reset()
    assert env.summary()["preset"] == "rocky_path" and env.world.config.size == (40.0, 8.0)
    assert env.observation_spec == spec
    assert not np.array_equal(env.world.trees, trees_before)
    check_env_specs(env)


def test_safety_sets_are_the_papers():
    q, v = ROBOTS["quadruped"].safety_set(), ROBOTS["vehicle"].safety_set()
    # [d_min, h, pitch rate, roll rate]
    assert bool(q.contains(torch.tensor([1.3, 0.3, 5.0, 5.0])))
    assert not bool(q.contains(torch.tensor([1.1, 0.3, 0.0, 0.0])))
    assert not bool(q.contains(torch.tensor([2.0, 0.46, 0.0, 0.0])))
    assert bool(v.contains(torch.tensor([0.6, 0.0, 0.9, -0.9])))
    assert not bool(v.contains(torch.tensor([0.6, 0.3, 1.1, 0.0])))
    assert not bool(v.contains(torch.tensor([0.5, 0.3, 0.0, 0.0])))


def test_terrain_height_matches_mujocos_heightfield():
    env = ForestNav(robot="vehicle", world="leaves", seed=1)
    env.reset()
    ground = np.zeros(6, dtype=np.uint8)
    ground[0] = 1
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(100):
        x, y = rng.uniform(1, 39), rng.uniform(1, 15)
        dist = mujoco.mj_ray(env.model, env.data, np.array([x, y, 5.0]), np.array([0, 0, -1.0]),
                             ground, 1, env.model.body("robot").id, None)
        errors.append(5.0 - dist - env.world.height_at(x, y))
    assert np.abs(errors).max() < 0.02  # bilinear vs MuJoCo's triangles


@pytest.mark.parametrize("kwargs, match", [
    ({"robot": "hexapod"}, "unknown robot"),
    ({"world": "swamp"}, "unknown world preset"),
    ({"action_mode": "torque"}, "action_mode"),
    ({"max_steps": 0}, "max_steps"),
    ({"sensing": {"perception": "lidar3d"}}, "perception must be 'rangefinder' or 'depth'"),
    ({"rates": {"physics_hz": 300.0, "fast_hz": 150.0}}, "fast_hz / learning_hz must be an integ"),
    ({"rates": {"fast_hz": 300.0}}, "physics_hz / fast_hz must be an integer multiple"),
    ({"rates": {"perception_hz": 10.0}}, "perception_hz / learning_hz must be an integer"),
    ({"sensing": {"rays": 100}}, r"rays \(100\) must be a multiple of features \(24\)"),
    ({"sensing": {"ray_range": 0.0}}, "ray_range must be > 0"),
    ({"draw": {"density_jitter": 1.0}}, r"density_jitter must be in \[0, 1\)"),
])
def test_bad_configuration_is_named(kwargs, match):
    settings = {"rates": Rates, "sensing": Sensing, "draw": WorldDraw}
    with pytest.raises(ValueError, match=match):  # the settings refuse it as they are built
        ForestNav(**{k: settings[k](**v) if k in settings else v for k, v in kwargs.items()})


def test_bad_world_and_goal_inside_a_tree_are_named():
    with pytest.raises(ValueError, match="tree_density"):
        ForestNav(world=WorldConfig(tree_density=-1.0))
    w = _flat_world(trees=[[10.0, 8.0, 0.3]])
    with pytest.raises(ValueError, match="inside a tree"):
        ForestNav(world=w, draw=WorldDraw(goal=(10.1, 8.0)))
    with pytest.raises(ValueError, match="outside the world"):
        ForestNav(world=w, draw=WorldDraw(goal=(70.0, 8.0)))
    # a goal override on drawn worlds is checked against each world as it is drawn
    env = ForestNav(world=WorldConfig(tree_density=0.0), draw=WorldDraw(goal=(10.1, 8.0)))
    env.reset()
    assert env.goal().tolist() == pytest.approx([10.1 - env.world.home[0], 0.0])


@pytest.mark.parametrize("robot, preset, seed", [
    ("vehicle", "stones", 0), ("vehicle", "rocky_path", 1), ("quadruped", "stones", 2),
])
def test_cbf_navigator_alone_never_collides_or_falls(robot, preset, seed):
    """80 s of a trip through a seeded world, the navigator in control."""
    env = ForestNav(robot=robot, world=preset, seed=seed, max_steps=1600)
    navigator = env.rational_agent()
    env.set_supervisor(lambda safety_state, state, action: navigator.control(state))
    steps = _drive(env, np.zeros(3), 1600)
    summary = env.summary()
    assert summary["collisions"] == 0 and not summary["loss_of_balance"]
    assert summary["min_obstacle_distance"] > ROBOTS[robot].half_size[0]
    travelled = float(steps[-1]["state"][0])
    assert travelled > 10.0  # it makes progress towards the goal, 30 m ahead


def test_the_fence_around_the_world_is_seen_solid_and_kept_off():
    small = WorldConfig(size=(34.0, 8.0), tree_density=0.0, roughness=0.0, swales=0, holes=0,
                        dead_zones=0)
    w = generate_world(small, seed=0)  # home 2 m from the fence behind it (x = 0)
    env = ForestNav(robot="vehicle", world=w)
    td = env.reset()
    assert float(td["safety_state"][0]) == pytest.approx(
        float(td["metrics", "obstacle_distance"]), abs=0.02)
    assert float(td["metrics", "obstacle_distance"]) == pytest.approx(w.home[0], abs=0.05)
    steps = _drive(env, [-1.0, 0.0, 0.0], 80, td)  # reversing into it
    assert any(bool(t["events", "collision"]) for t in steps)
    base = ForestNav(robot="vehicle", world=w)
    safe = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set))
    steps = _drive(safe, [-1.0, 0.0, 0.0], 80)
    assert not any(bool(t["events", "collision"]) for t in steps)
    assert not any(bool(t["events", "loss_of_balance"]) for t in steps)


@pytest.mark.parametrize("robot, mode, action", [
    ("vehicle", "twist", [1.0, 0.5, 0.3]),
    ("quadruped", "acceleration", [2.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
])
def test_the_shield_model_predicts_the_next_decision(robot, mode, action):
    env = ForestNav(robot=robot, world=_flat_world(), action_mode=mode)
    model = env.shield_model()["model"]
    td = env.reset()
    for _ in range(6):
        s = td["state"].double()
        predicted = model(s, torch.tensor(action, dtype=torch.float64))
        td.set("action", torch.tensor(action))
        td = env.step(td)["next"]
        error = predicted - td["state"].double()
        assert float(error[0:2].norm()) < 0.005 and float(error[6:8].norm()) < 0.05
        assert abs(float(error[5])) < 0.005


@pytest.mark.parametrize("robot, mode, action", [
    ("vehicle", "twist", [1.0, 1.0, 0.0]),
    ("quadruped", "acceleration", [3.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
])
def test_every_trigger_but_none_keeps_full_speed_off_a_tree(robot, mode, action):
    # the baselines' triggers on one scenario: the unsafe baseline hits the tree, the set
    # (CogRun, Real-DRL, Simplex), energy (RLM) and shield (MPS) triggers never touch it
    offset = [4.0, 4.0] if mode == "twist" else [4.0, 0.0]
    for trigger in ("none", "set", "energy", "shield"):
        w = _flat_world(trees=[[0.0, 0.0, 0.25]])
        w.trees[0, :2] = w.home + np.array(offset)
        base = ForestNav(robot=robot, world=w, action_mode=mode)
        made = EnergyTrigger(base.blending_envelope()) if trigger == "energy" else \
            ShieldTrigger(**base.shield_model()) if trigger == "shield" else trigger
        env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set,
                                                     trigger=made))
        steps = _drive(env, action, 150)
        rational = [bool(t["rational"]) for t in steps]
        if trigger == "none":
            assert env.base_env.summary()["collisions"] >= 1 and not any(rational)
        else:
            assert env.base_env.summary()["collisions"] == 0 and any(rational), trigger


@pytest.mark.parametrize("robot", ["vehicle", "quadruped"])
def test_acceleration_mode_keeps_the_balance_reflex(robot):
    # a body acceleration command goes on top of the low-level levelling PD, as on a legged
    # robot's own controller (without it a foot in a leaf-covered hole tipped the quadruped
    # over whatever the learner commanded)
    env = ForestNav(robot=robot, world=_flat_world(), action_mode="acceleration")
    env.reset()
    r = ROBOTS[robot]
    kp, kd = r.attitude_gain
    ix, iy, _ = r.inertia()
    lim_x, lim_y = env.controller.tilt_torque
    s = np.zeros(12)
    s[3], s[4], s[9], s[10] = 0.01, -0.02, 0.05, 0.1  # roll, pitch, roll rate, pitch rate
    action = np.array([0.0, 0.0, 0.0, 0.5, -0.3, 0.2])
    wrench = env.controller.wrench(s, action, soft=False)
    assert wrench[3] == pytest.approx(np.clip(ix * (0.5 - kp * 0.01 - kd * 0.05), -lim_x, lim_x))
    assert wrench[4] == pytest.approx(np.clip(iy * (-0.3 + kp * 0.02 - kd * 0.1), -lim_y, lim_y))
    assert wrench[5] == pytest.approx(r.inertia()[2] * 0.2)


@pytest.mark.parametrize("rows", [False, True])
def test_rate_rows_over_the_quadruped_set_hand_a_tilt_to_the_rational_agent(rows):
    # the paper's quadruped set (d_min, h) does not see a tilt; the rate rows do (a foot in an
    # unseen hole tipped a comparison life over with h inside S and nobody handing over)
    bounds = {"roll_rate": (-1.0, 1.0), "pitch_rate": (-1.0, 1.0)} if rows else None
    base = ForestNav(robot="quadruped", world=_flat_world(), action_mode="acceleration",
                     safety_bounds=bounds)
    S = base.safety_set
    assert S.names == (["d_min", "h", "pitch_rate", "roll_rate"] if rows else ["d_min", "h"])
    assert ROBOTS["quadruped"].safety_set().names == ["d_min", "h"]  # the preset is unchanged
    # the blending weight: the box rows' closed form, (rate / 1)² beside h at its centre
    y = torch.tensor([[5.0, 0.3, 0.0, 0.5], [5.0, 0.3, 0.6, 0.0]], dtype=torch.float64)
    eta = base.blending_envelope().eta(y)
    assert eta.tolist() == pytest.approx([0.25, 0.36] if rows else [0.0, 0.0])
    env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), S))
    td = env.reset()
    base.data.qvel[3] = 1.5  # a roll rate of 1.5 rad/s, in the open at the nominal height
    td.set("action", torch.zeros(6))
    td = env.step(td)["next"]
    assert abs(float(td["safety_state"][3])) > 0 and float(td["safety_state"][0]) > 1.2
    assert (float(td["rational_fraction"]) > 0) == rows


def test_bad_safety_rows_are_named():
    with pytest.raises(ValueError, match="unknown safety-state quantity 'yaw_rate'"):
        ForestNav(robot="quadruped", safety_bounds={"yaw_rate": (-1, 1)})
    with pytest.raises(ValueError, match="'roll_rate' needs lower < upper"):
        ROBOTS["quadruped"].with_safety_bounds({"roll_rate": (1.0, -1.0)})
    with pytest.raises(ValueError, match=r"'h' must be \(lower, upper\)"):
        ROBOTS["quadruped"].with_safety_bounds({"h": 0.3})
    tighter = ROBOTS["vehicle"].with_safety_bounds({"d_min": (0.8, math.inf)})
    assert tighter.safety_set().names == ["d_min", "pitch_rate", "roll_rate"]
    assert float(tighter.safety_set().lower[0]) == 0.8


@pytest.mark.parametrize("brake, collides", [(3.0, True), (None, False)])
def test_closing_sideways_the_braking_distance_uses_the_lateral_limit(brake, collides):
    # the quadruped brakes at 3 m/s² forward but 2 m/s² sideways: a d_min that assumed 3 m/s²
    # (what a Real-DRL life met: the Rational-Agent in control, the tree hit sideways at
    # 3 m/s) hands over too late; the weaker limit stops it at the bound
    w = _flat_world(trees=[[0.0, 0.0, 0.25]])
    w.trees[0, :2] = w.home + np.array([0.0, 8.0])
    base = ForestNav(robot="quadruped", world=w, action_mode="acceleration")
    assert base.perception.braking.brake == 2.0
    if brake is not None:
        base.perception.braking.brake = brake
    # (the memoryless navigator: its nominal heads for the goal, past the tree, and only the
    # barrier, fed by d_min's hand-over, stops it)
    env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(route=False),
                                                 base.safety_set))
    steps = _drive(env, [0.0, 2.0, 0.0, 0.0, 0.0, 0.0], 200)
    assert max(float(t["state"][6:8].norm()) for t in steps) > 4.0  # fast, sideways
    assert (base.summary()["collisions"] > 0) == collides
    if not collides:
        closest = min(float(t["metrics", "obstacle_distance"]) for t in steps)
        assert closest > 1.2 - 0.05  # stopped at the safety set's bound


# ---------------------------------------------------------------- memory: the runtime map
def _alone(env, nav, steps):
    """One trip of the Rational-Agent alone (every fast step), as the reference trip drives."""
    env.set_supervisor(lambda safety_state, state, action: nav.control(state))
    td = env.reset()
    nav.deactivate()
    out = []
    for _ in range(steps):
        td.set("action", torch.zeros(env.action_spec.shape))
        td = env.step(td)["next"]
        out.append(td.clone())
        if bool(td["done"]):
            break
    return out


def test_the_compiled_braking_room_equals_its_numpy_reference_to_the_bit():
    """The env's d_min (one compiled loop over the points and the hazards) against
    braking_room (numpy), on random scenes: equal exactly; NaN in, NaN out; nothing perceived
    leaves the sensor-range cap."""
    kernel = _room_kernel()
    assert kernel is not None, "numba is a dependency"
    rng = np.random.default_rng(11)
    for _ in range(500):
        n, h = int(rng.integers(0, 40)), int(rng.integers(0, 4))
        points = rng.uniform(-6.0, 6.0, (n, 2))
        hazards = np.column_stack([rng.uniform(-6.0, 6.0, (h, 2)), rng.uniform(0.2, 1.0, h)])
        s = rng.normal(size=12) * 1.5
        if rng.random() < 0.05:
            s[rng.choice([0, 6])] = np.nan
        ref = braking_room(points, hazards, s, 2.5, 8.0)
        fast = kernel(points, hazards, s[0], s[1], s[6], s[7], 2.5, 8.0)
        assert (math.isnan(ref) and math.isnan(fast)) or ref == fast
    s = np.zeros(12)
    s[6] = 2.0
    empty = np.zeros((0, 2))
    assert braking_room(empty, np.zeros((0, 3)), s, 4.0, 10.0) == 10.0 - 4.0 / 8.0


def test_soft_ground_is_felt_where_the_robot_drove_over_it_and_d_min_counts_its_rim():
    w = _flat_world(dead_zones=[[0.0, 0.0, 1.0]])
    w.dead_zones[0, :2] = w.home + np.array([3.0, 0.0])
    env = ForestNav(robot="vehicle", world=w)
    m = env.runtime_map
    td, steps, marks = env.reset(), [], []
    for _ in range(160):
        td.set("action", torch.tensor([1.0, 0.0, 0.0]))
        td = env.step(td)["next"]
        steps.append(td.clone())
        marks.append(len(m.hazards))
    entered = next(i for i, t in enumerate(steps) if bool(t["events", "dead_zone"]))
    assert not any(marks[:entered]) and marks[-1] > 0 and set(m.hazard_kinds) == {"soft"}
    # every mark lies where the robot crossed the (unseen) zone, zone_ahead in front of a point
    # of the path driven (+x here)
    zone = w.dead_zones[0]
    path = np.array([t["state"][:2].double().numpy() for t in steps])
    path[:, 0] += m.zone_ahead
    for x, y, rho in m.hazards:
        assert np.hypot(x + w.home[0] - zone[0], y + w.home[1] - zone[1]) < \
            zone[2] + m.zone_ahead + 0.05
        assert np.hypot(*(path - (x, y)).T).min() < 0.06 and rho == m.zone_radius
    # d_min: the braking-aware distance to the nearest rim (negative inside a disc)
    s = steps[-1]["state"].double().numpy()
    diff = m.hazards[:, :2] - s[:2]
    r = np.hypot(diff[:, 0], diff[:, 1])
    closing = np.maximum(diff @ s[6:8] / r, 0.0)
    brake = env.perception.braking.brake
    rim = (r - m.hazards[:, 2] - closing ** 2 / (2 * brake)).min()
    horizon = env.ray_range - float(s[6:8] @ s[6:8]) / (2 * brake)
    assert float(steps[-1]["safety_state"][0]) == pytest.approx(min(rim, horizon), abs=1e-5)


def test_firm_ground_leaves_no_hazard():
    env = ForestNav(robot="quadruped", world="stones", seed=0, action_mode="acceleration")
    nav = env.rational_agent()
    _alone(env, nav, 400)  # 20 s through the forest's start, off the dead zone
    assert env.summary()["dead_zone_encounters"] == 0 and len(env.runtime_map.hazards) == 0
    assert env.runtime_map.occupied.any() and env.runtime_map.version > 0


def test_the_map_lasts_the_life_in_one_forest_and_is_cleared_for_another():
    w = _flat_world(trees=[[0.0, 0.0, 0.2]])
    w.trees[0, :2] = w.home + np.array([3.0, 1.0])
    env = ForestNav(robot="vehicle", world=w, max_steps=5)
    m = env.runtime_map
    _drive(env, [0.5, 0.0, 0.0], 5)
    m.add_hazard((1.0, 0.0), 0.5)
    seen = m.occupied.copy()
    assert seen.any()
    env.reset()  # the next trip, the same forest
    assert env.runtime_map is m and (m.occupied == seen).all() and len(m.hazards) == 1
    env.forget()
    assert not m.occupied.any() and len(m.hazards) == 0
    m.add_hazard((1.0, 0.0), 0.5)
    env.set_world("leaves")  # another forest: nothing of this one applies
    env.reset()
    assert len(m.hazards) == 0 and env.runtime_map is m
    every = ForestNav(robot="vehicle", world="stones", seed=1, max_steps=5,
                      draw=WorldDraw(per_episode=True))
    every.reset()
    every.runtime_map.add_hazard((1.0, 0.0), 0.5)
    every.reset()  # a new forest each trip
    assert len(every.runtime_map.hazards) == 0
    assert ForestNav(robot="vehicle", sensing=Sensing(memory=False)).runtime_map is None


@pytest.mark.parametrize("robot, mode", [("vehicle", "twist"), ("quadruped", "acceleration")])
def test_a_dead_zone_met_once_is_not_met_again(robot, mode):
    # the zone lies on the straight line to the goal: the first trip drives into it (nothing
    # shows it), the second routes around the hazard the first felt
    w = _flat_world(dead_zones=[[0.0, 0.0, 1.0]])
    w.dead_zones[0, :2] = w.home + np.array([5.0, 0.3])
    env = ForestNav(robot=robot, world=w, action_mode=mode, max_steps=1600,
                    draw=WorldDraw(goal=tuple(w.home + np.array([10.0, 0.0]))))
    nav = env.rational_agent()
    _alone(env, nav, 1600)
    first = env.summary()
    assert first["goal_reached"] and first["dead_zones_met"] == [0]
    steps = _alone(env, nav, 1600)
    second = env.summary()
    assert second["goal_reached"] and second["dead_zones_met"] == []
    assert second["collisions"] == 0 and not second["loss_of_balance"]
    assert min(float(t["safety_state"][0]) for t in steps) > 0  # never inside a rim


def _closed_gap_world():
    """A wall of trees across the way with a 1.1 m gap (bark to bark) on the straight line:
    narrower than twice the vehicle's return clearance (0.65 m), and open around its ends."""
    ys = np.concatenate([-0.65 - 0.45 * np.arange(8), 0.65 + 0.45 * np.arange(8)])
    w = _flat_world(trees=[[0.0, 0.0, 0.1]] * len(ys))
    w.trees[:, 0], w.trees[:, 1] = w.home[0] + 4.0, w.home[1] + ys
    return w


@pytest.mark.parametrize("route", [True, False])
def test_handed_control_at_a_gap_the_set_closes_the_route_goes_around(route):
    w = _closed_gap_world()
    env = ForestNav(robot="vehicle", world=w, max_steps=1200,
                    draw=WorldDraw(goal=tuple(w.home + np.array([9.0, 0.0]))),
                    sensing=Sensing(memory=route))
    nav = env.rational_agent(route=route)
    env.set_supervisor(lambda safety_state, state, action: nav.control(state))
    td = env.reset()
    nav.activate()  # as a coordinator hands it control: the barrier keeps 0.65 m
    while not bool(td["done"]):
        td.set("action", torch.zeros(3))
        td = env.step(td)["next"]
    summary = env.summary()
    assert summary["collisions"] == 0
    if route:  # around the wall's end, well inside the minute
        assert summary["goal_reached"] and summary["time_to_goal"] < 40.0
    else:  # the memoryless filter stalls at the gap's mouth for the whole minute
        assert not summary["goal_reached"]


# ---------------------------------------------------------------- public accessors
def test_random_state_restores_the_next_trip_and_is_the_checkpoints_form():
    a = ForestNav(robot="vehicle", seed=5, max_steps=5)
    for _ in range(2):
        _drive(a, [0.8, 0.0, 0.2], 3)
    state = a.random_state()
    # ForestNav draws no random numbers (each trip's world is a function of seed and trip):
    # the episode counter is all a checkpoint has ever stored for it
    assert state == {"episode": a._episode} == {"episode": 1}
    expected = [t["observation"] for t in _drive(a, [0.8, 0.0, 0.2], 4)]
    fresh = ForestNav(robot="vehicle", seed=5, max_steps=5)
    assert not torch.equal(_drive(fresh, [0.8, 0.0, 0.2], 1)[0]["observation"], expected[0])
    b = ForestNav(robot="vehicle", seed=5, max_steps=5)
    b.set_random_state(state)
    got = [t["observation"] for t in _drive(b, [0.8, 0.0, 0.2], 4)]
    assert np.array_equal(b.world.trees, a.world.trees)
    assert torch.equal(torch.stack(got), torch.stack(expected))
    assert b.random_state() == a.random_state() == {"episode": 2}
    with pytest.raises(ValueError, match="draws no random numbers"):
        b.set_random_state({"bit_generator": {}, "episode": 0})


def test_origin_is_home_on_the_terrain_read_only_and_none_before_a_reset():
    env = ForestNav(robot="vehicle", world="leaves", seed=2, max_steps=5)
    assert env.origin is None
    env.reset()
    origin = env.origin
    home = env.world.home
    assert origin.tolist() == [home[0], home[1], env.world.height_at(*home)]
    # the odometry frame's origin: world position = state position + origin
    s = _drive(env, [1.0, 0.0, 0.0], 10)[-1]["state"].double().numpy()
    assert np.allclose(env.position(), s[:2] + origin[:2], atol=1e-5)
    with pytest.raises(ValueError, match="read-only"):
        origin[0] = 0.0
