"""The env contract (cogrun.envs.contract): both robot envs keep it, what an env lacks is named,
the runtime refuses an env that falls short, and the fast-loop hook is called as declared."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv, TransformedEnv

from cogrun.envs import (
    FastLoop,
    ForestNav,
    Perceiving,
    RationalAgent,
    SafeCartPole,
    SafeEnv,
    SafetyCoordinator,
    check_robot_env,
)
from cogrun.envs.contract import missing, sub_steps
from cogrun.runtime import RunConfig, build
from cogrun.safety import SafetyEnvelope, SafetySet


@pytest.fixture(scope="module")
def envs():
    forest = ForestNav(robot="vehicle", max_steps=5, seed=0)
    cart = SafeCartPole(max_steps=5, seed=0)
    yield {"forest": forest, "cart": cart}
    forest.close()


@pytest.mark.parametrize("name", ["forest", "cart"])
def test_both_envs_keep_the_contract(envs, name):
    env = envs[name]
    assert isinstance(env, SafeEnv) and isinstance(env, FastLoop) and sub_steps(env)
    assert missing(env) == {}
    check_robot_env(env)
    assert isinstance(env.safety_set, SafetySet)
    assert isinstance(env.blending_envelope(), SafetyEnvelope)
    agent = env.rational_agent()
    assert isinstance(agent, RationalAgent)
    # the emergency action fits the action spec, and the rates agree with the learning rate
    assert env.emergency_action.shape == env.action_spec.shape
    assert env.fast_hz == pytest.approx(env.frequency * env.substeps)


def test_only_the_navigating_robot_keeps_the_perception_protocol(envs):
    forest, cart = envs["forest"], envs["cart"]
    assert isinstance(forest, Perceiving) and not isinstance(cart, Perceiving)
    td = forest.reset()
    assert forest.obstacles().ndim == 2 and forest.obstacles().shape[-1] == 2
    # goal() is in the odometry frame: its distance from home is goal_distance at the start
    assert float(forest.goal_distance(td["state"])) == pytest.approx(
        float(np.linalg.norm(forest.goal() - td["state"][:2].numpy())), abs=1e-4)


def test_the_cartpole_coordinator_switches_on_its_safety_set(envs):
    cart = envs["cart"]
    # S of the contract is the switching set: a box inside the envelope's level set
    assert torch.equal(cart.safety_set.upper, cart.switching_set().upper)
    corners = torch.cartesian_prod(*[torch.stack([-u, u]) for u in
                                     cart.safety_set.upper.double()])
    assert float(cart.envelope.energy(corners).max()) == pytest.approx(0.6, rel=1e-6)


class _Partial:
    """An env that keeps the fast loop but offers no blending envelope or emergency action."""

    substeps, fast_hz, activation_weight = 10, 100.0, 1.0
    safety_set = SafetySet(torch.eye(1), [-1.0], [1.0])

    def set_supervisor(self, fn):
        self.fn = fn

    def rational_agent(self):
        return None


def test_what_an_env_lacks_is_named():
    assert missing(_Partial()) == {"SafeEnv": ["emergency_action", "blending_envelope"]}
    with pytest.raises(TypeError, match=r"_Partial does not keep CogRun's env contract: it "
                                        r"lacks emergency_action, blending_envelope \(SafeEnv\)"):
        check_robot_env(_Partial())


def test_the_runtime_refuses_an_env_that_falls_short(monkeypatch):
    monkeypatch.setattr(build, "_robot_env", lambda config: (_Partial(), {}))
    with pytest.raises(TypeError, match="lacks emergency_action, blending_envelope"):
        build.make_env(RunConfig.from_dict({"env": {"name": "cartpole"}}))


@pytest.mark.parametrize("name", ["forest", "cart"])
def test_the_supervisor_is_called_at_every_fast_step_of_an_env_step(envs, name):
    env, calls = envs[name], []
    env.set_supervisor(lambda y, s, a: calls.append((y, s, a)) or a)
    td = env.reset()
    td.set("action", env.action_spec.zero())
    env.step(td)
    env.set_supervisor(None)
    assert len(calls) == env.substeps
    y, s, a = calls[0]
    assert all(isinstance(v, np.ndarray) and v.dtype == np.float64 for v in (y, s, a))


def test_a_batched_env_is_supervised_per_step_not_per_fast_step():
    # SerialEnv forwards attributes to its workers: set_supervisor is not on its class
    batched = SerialEnv(2, lambda: SafeCartPole(max_steps=5, seed=0))
    assert not sub_steps(batched)
    cart = SafeCartPole(max_steps=5, seed=0)
    env = TransformedEnv(batched, SafetyCoordinator(cart.rational_agent(), cart.safety_set))
    td = env.rollout(3, break_when_any_done=False)
    assert td["next", "rational"].shape == (2, 3, 1)
    env.close()
