"""Trigger semantics, one transition at a time: enter, dwell, hand back, shield decision."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cogrun.envs.triggers import EnergyTrigger, SetTrigger, ShieldTrigger
from cogrun.modules import LQRPolicy
from cogrun.safety import SafetySet, safety_envelope

S1 = SafetySet(torch.eye(1), [-1.0], [1.0])


def run(trigger, values, **kw):
    return [bool(trigger.step(torch.tensor([v], dtype=torch.float64), **kw)) for v in values]


def test_set_trigger_enters_outside_and_hands_back_inside():
    trig = SetTrigger(S1)
    assert run(trig, [0.0, 0.99, 1.01, 1.5, 1.0, 0.2, -1.2, -0.9]) == [
        False, False, True, True, False, False, True, False]


def test_set_trigger_hysteresis_waits_for_the_margin():
    trig = SetTrigger(S1, hysteresis=0.5)  # hand back once the margin (1 − |y|) ≥ 0.5
    assert run(trig, [1.2, 0.9, 0.6, 0.5, 0.9]) == [True, True, True, False, False]


def test_set_trigger_is_per_robot_and_resets_by_mask():
    trig = SetTrigger(S1)
    y = torch.tensor([[2.0], [0.0], [3.0]], dtype=torch.float64)
    assert trig.step(y).tolist() == [True, False, True]
    trig.reset(torch.tensor([True, False, False]))
    assert trig.active.tolist() == [False, False, True]


def test_energy_trigger_dwells_then_rechecks():
    env = safety_envelope(S1)  # energy = y²
    trig = EnergyTrigger(env, epsilon=0.25, dwell=3)
    # 0.6² ≥ 0.25 starts a dwell of 3 steps whatever the energy does; at its end a high
    # energy starts the next dwell at once
    assert run(trig, [0.1, 0.6, 0.0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.9, 0.0]) == [
        False, True, True, True, False, True, True, True, True, True]
    trig.reset()
    assert run(trig, [0.0]) == [False]


def _double_integrator():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    S = SafetySet(torch.eye(2), [-1.0, -1.0], [1.0, 1.0])
    env = safety_envelope(S, A=A, B=B, alpha=0.95, beta=0.05)
    backup = LQRPolicy.from_envelope(env, low=-10.0, high=10.0)
    At, Bt = torch.tensor(A), torch.tensor(B)

    def model(s, a):
        return s @ At.T + a.to(s.dtype) @ Bt.T

    return S, env, backup, model


def test_shield_keeps_only_recoverable_actions():
    S, env, backup, model = _double_integrator()
    shield = ShieldTrigger(model, backup.control, S, env, horizon=60)
    g = torch.Generator().manual_seed(0)
    states = (torch.rand(400, 2, generator=g, dtype=torch.float64) * 1.6 - 0.8)
    actions = torch.randn(400, 1, generator=g, dtype=torch.float64) * 8
    rational = shield.step(states, action=actions)
    assert 0 < int(rational.sum()) < 400  # both decisions occur
    # independent check: for every kept action, the backup rollout stays in S and reaches E
    for s, a in zip(states[~rational], actions[~rational], strict=True):
        x = model(s.reshape(1, 2), a.reshape(1, 1))
        reached = False
        for _ in range(61):
            assert bool(S.contains(x))
            if bool(env.contains(x)):
                reached = True
                break
            x = model(x, backup.control(x))
        assert reached
    # and an action that leaves S in one step is refused
    edge = torch.tensor([[0.99, 0.9]], dtype=torch.float64)
    assert bool(shield.step(edge, action=torch.tensor([[10.0]], dtype=torch.float64)))


def test_shield_refuses_non_finite_actions_and_needs_an_action():
    S, env, backup, model = _double_integrator()
    shield = ShieldTrigger(model, backup.control, S, env, horizon=10)
    s = torch.zeros(2, 2, dtype=torch.float64)
    a = torch.tensor([[float("nan")], [0.0]], dtype=torch.float64)
    assert shield.step(s, action=a).tolist() == [True, False]
    with pytest.raises(ValueError, match="learning action"):
        shield.step(s)


@pytest.mark.parametrize("make, match", [
    (lambda: SetTrigger(S1, hysteresis=-0.1), "hysteresis"),
    (lambda: EnergyTrigger(safety_envelope(S1), dwell=0), "dwell"),
    (lambda: EnergyTrigger(safety_envelope(S1), epsilon=0.0), "epsilon"),
    (lambda: ShieldTrigger(lambda s, a: s, lambda s: s, S1, safety_envelope(S1), horizon=0),
     "horizon"),
])
def test_bad_trigger_parameters_are_named(make, match):
    with pytest.raises(ValueError, match=match):
        make()
