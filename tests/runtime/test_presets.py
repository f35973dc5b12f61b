"""The baselines: each preset wires the intended trigger, buffers, sampler, split and blending
into the same RuntimeLife; users add their own the same way."""

from __future__ import annotations

import pytest
from torchrl.data.replay_buffers.samplers import RandomSampler

from cogrun.envs import EnergyTrigger, NeverTrigger, SetTrigger, ShieldTrigger, StallTrigger
from cogrun.modules import BlendedActor
from cogrun.replay import CognitiveSampler, EnergySplit
from cogrun.runtime import PRESETS, RunConfig, apply_preset, register_preset
from cogrun.runtime.loop import RuntimeLife
from cogrun.runtime.presets import preset

# name: trigger, one buffer?, sampler, rational drawn?, energy split?, blending?, pure B_R? (a
# trigger in a tuple: that rule inside a StallTrigger; pure: B_R takes only the learning steps the
# Rational-Agent drove throughout, routing rule ``all``, the others ``any``)
EXPECTED = {
    "ddpg": (NeverTrigger, True, RandomSampler, True, False, False, False),
    "simplex": (SetTrigger, False, RandomSampler, False, False, False, False),
    "real-drl": (SetTrigger, False, RandomSampler, True, True, False, False),
    "rlm": (EnergyTrigger, True, RandomSampler, True, False, False, False),
    "mps": (ShieldTrigger, True, RandomSampler, True, False, False, False),
    "random": (SetTrigger, False, RandomSampler, True, False, False, True),
    "cognition": (SetTrigger, False, CognitiveSampler, True, False, False, True),
    "cogrun": ((SetTrigger,), False, CognitiveSampler, True, False, True, True),
    "cogrun-no-stall": (SetTrigger, False, CognitiveSampler, True, False, True, True),
}


def tiny(**env):
    return RunConfig.from_dict({
        "env": {"name": "forest-nav", "max_steps": 12, **env}, "agent": {"hidden": [16]},
        "replay": {"batch_size": 16, "capacity": 500},
        "loop": {"trips": 1, "warmup_steps": 4, "learner": "sync", "record": False}})


def test_every_method_of_the_issue_is_a_preset():
    assert set(PRESETS) == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_preset_wires_its_method(tmp_path, name):
    trigger, single, sampler, drawn, energy, blend, pure = EXPECTED[name]
    life = RuntimeLife(apply_preset(tiny(), name), tmp_path)
    coordinator = life.env.transform
    if isinstance(trigger, tuple):  # the progress-aware hand-over over the safety rule
        (trigger,) = trigger
        assert type(coordinator.trigger) is StallTrigger
        assert type(coordinator.trigger.inner) is trigger
        c = life.config.stall
        assert coordinator.trigger.patience_steps == round(c.patience * life.base.fast_hz)
        assert (coordinator.trigger.setback, coordinator.trigger.escalate) == (
            c.setback, c.escalate)
        assert coordinator.trigger.finish == c.finish == 4.0  # the settled default
    else:
        assert type(coordinator.trigger) is trigger
    if trigger is EnergyTrigger:
        assert (coordinator.trigger.epsilon, coordinator.trigger.dwell) == (1.0, 10)
    replay = life.replay
    assert (replay.tensor_keys.routing is None) == single
    assert replay.routing_rule == ("all" if pure else "any")
    if not single:
        assert replay.tensor_keys.routing == (("next", "rational_fraction") if pure
                                      else ("next", "rational"))
    assert type(replay.learning.sampler) is sampler and type(replay.rational.sampler) is sampler
    assert replay.draw_rational == drawn
    assert isinstance(replay.split, EnergySplit) == energy
    if energy:
        assert (replay.split.rho1, replay.split.rho2) == (10.0, 0.1)
    assert isinstance(life.policy[0], BlendedActor) == blend
    row = life.trip()  # and it lives: a trip, every transition stored
    assert len(replay) == row["steps"]
    if single:
        assert len(replay.rational) == 0


def test_a_preset_sets_only_the_method():
    base = tiny(robot="quadruped", action_mode="acceleration").merged({"seed": 7})
    cfg = apply_preset(base, "rlm")
    assert (cfg.env.robot, cfg.env.action_mode, cfg.seed, cfg.agent.hidden) == \
        ("quadruped", "acceleration", 7, [16])
    # and every method field, so no setting of the base leaks into the method
    blended = base.merged({"replay": {"sampler": "cognitive"}, "agent": {"blend": True}})
    assert apply_preset(blended, "random").replay.sampler == "random"
    assert not apply_preset(blended, "random").agent.blend


def test_users_add_methods_by_name_or_yaml_file(tmp_path):
    name = "set-hysteresis-test"
    try:
        register_preset(name, {"coordinator": {"trigger": "set", "hysteresis": 0.2},
                               "agent": {"blend": False}})
        assert apply_preset(tiny(), name).coordinator.hysteresis == 0.2
        with pytest.raises(ValueError, match="exists"):
            register_preset(name, {})
    finally:
        PRESETS.pop(name, None)
    with pytest.raises(ValueError, match=r"unknown config key 'coordinator\.trigerr'"):
        register_preset("bad", {"coordinator": {"trigerr": "set"}})
    path = tmp_path / "mine.yaml"
    path.write_text("coordinator: {trigger: energy, epsilon: 0.5}\nagent: {blend: false}\n")
    cfg = apply_preset(tiny(), path)
    assert (cfg.coordinator.trigger, cfg.coordinator.epsilon) == ("energy", 0.5)
    with pytest.raises(ValueError, match=r"unknown preset 'sac'.*cogrun"):
        preset("sac")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        preset(str(tmp_path / "missing.yaml"))


@pytest.mark.parametrize("finish, section", [(2.5, "stall"), (None, "stall"),
                                             (2.5, "coordinator")])
def test_the_stall_finish_of_the_config_reaches_the_trigger(tmp_path, finish, section):
    key = "finish" if section == "stall" else "stall_finish"  # its older name, still read
    cfg = apply_preset(tiny(), "cogrun").merged({section: {key: finish}})
    life = RuntimeLife(cfg, tmp_path)
    try:
        assert life.env.transform.trigger.finish == finish  # None: off, handed back as any
    finally:
        life.close()


def test_the_robot_config_is_the_cogrun_preset_as_evaluated():
    """``configs/robot.yaml`` spells the CogRun preset out: applying the preset over it
    changes nothing."""
    from pathlib import Path

    from cogrun.runtime import RunConfig, apply_preset

    robot = RunConfig.load(Path(__file__).resolve().parents[2] / "configs" / "robot.yaml")
    assert robot.env.name == "ros2" and robot.loop.learner == "process"
    assert apply_preset(robot, "cogrun") == robot
