"""Trigger semantics, one transition at a time: enter, dwell, hand back, shield decision."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cogrun.envs.transforms import (
    EnergyTrigger,
    NeverTrigger,
    SetTrigger,
    ShieldTrigger,
    StallTrigger,
    as_trigger,
)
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
    shield = ShieldTrigger(model, env, horizon=60, backup=backup.control, safety_set=S)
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
    shield = ShieldTrigger(model, env, horizon=10, backup=backup.control, safety_set=S)
    s = torch.zeros(2, 2, dtype=torch.float64)
    a = torch.tensor([[float("nan")], [0.0]], dtype=torch.float64)
    assert shield.step(s, action=a).tolist() == [True, False]
    with pytest.raises(ValueError, match="learning action"):
        shield.step(s)


@pytest.mark.parametrize("make, match", [
    (lambda: SetTrigger(S1, hysteresis=-0.1), "hysteresis"),
    (lambda: EnergyTrigger(safety_envelope(S1), dwell=0), "dwell"),
    (lambda: EnergyTrigger(safety_envelope(S1), epsilon=0.0), "epsilon"),
    (lambda: ShieldTrigger(lambda s, a: s, safety_envelope(S1), horizon=0), "horizon"),
    (lambda: ShieldTrigger(None, safety_envelope(S1)), "model must be callable"),
    (lambda: as_trigger("energy"), r"EnergyTrigger\(envelope"),
    (lambda: as_trigger("shield"), r"ShieldTrigger\(model, envelope"),
    (lambda: as_trigger("magic"), "trigger must be"),
    (lambda: StallTrigger("shield", lambda s: s[..., 0]), "ShieldTrigger"),
])
def test_bad_trigger_parameters_are_named(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_name_stands_only_for_a_trigger_without_settings():
    assert type(as_trigger("set")) is SetTrigger and as_trigger("set").hysteresis == 0.0
    assert type(as_trigger("none")) is NeverTrigger
    trig = EnergyTrigger(safety_envelope(S1))
    assert as_trigger(trig) is trig
    assert type(StallTrigger("set", lambda s: s[..., 0]).inner) is SetTrigger


def test_a_trigger_built_without_s_or_backup_gets_them_by_bind_and_keeps_its_own():
    S, env, backup, model = _double_integrator()
    free = SetTrigger(hysteresis=0.5)
    with pytest.raises(ValueError, match="SetTrigger has no safety_set"):
        free.step(torch.tensor([0.0]))
    assert free.bind(S1, backup.control) is free
    assert run(free, [1.2, 0.6, 0.4]) == [True, True, False]  # S1's margin, hysteresis 0.5
    own = SetTrigger(SafetySet(torch.eye(1), [-2.0], [2.0]))
    own.bind(S1, backup.control)
    assert run(own, [1.5]) == [False]  # its own S (|y| <= 2), not S1
    shield = ShieldTrigger(model, env, horizon=60)
    with pytest.raises(ValueError, match="ShieldTrigger has no safety_set"):
        shield.step(torch.zeros(1, 2, dtype=torch.float64), action=torch.ones(1, 1))
    with pytest.raises(ValueError, match="ShieldTrigger has no backup"):
        ShieldTrigger(model, env, horizon=60, safety_set=S).step(
            torch.tensor([[0.0, 0.9]], dtype=torch.float64), action=torch.zeros(1, 1))
    bound = ShieldTrigger(model, env, horizon=60, backup=backup.control, safety_set=S)
    shield.bind(S, backup.control)
    g = torch.Generator().manual_seed(1)
    states = torch.rand(200, 2, generator=g, dtype=torch.float64) * 1.6 - 0.8
    actions = torch.randn(200, 1, generator=g, dtype=torch.float64) * 8
    decided = shield.step(states, action=actions)
    assert 0 < int(decided.sum()) < 200
    assert torch.equal(decided, bound.step(states, action=actions))
    stall = StallTrigger(SetTrigger(), lambda s: s[..., 0])
    stall.bind(S1, backup.control)
    assert stall.inner.safety_set is S1


def _stall(inner=None, patience=0.05, progress=0.5, resume=1.0, dt=0.01, setback=None,
           escalate=1.0, finish=None):
    """A stall rule whose 'distance to go' is the state's first entry."""
    return StallTrigger(SetTrigger(S1) if inner is None else inner, lambda s: s[..., 0],
                        patience=patience, progress=progress, resume=resume, dt=dt,
                        setback=setback, escalate=escalate, finish=finish)


def _walk(trig, distances, y=0.0):
    out = []
    for d in distances:
        trig.step(torch.tensor([y], dtype=torch.float64),
                  state=torch.tensor([d], dtype=torch.float64))
        out.append((bool(trig.active), bool(trig.stalled)))
    return out


def test_stall_hands_over_after_the_patience_and_back_once_nearer_than_the_best():
    trig = _stall()  # 5 steps of 0.01 s; progress 0.5 m; hand back 1 m nearer than the best
    assert trig.patience_steps == 5
    # 10.0 is the best; creeping 0.1 m a step is no progress (9.5 is not below 10 − 0.5): on
    # the 5th step without it the stall rule takes over, until 9.0 = 10 − 1
    seq = [10.0, 9.9, 9.8, 9.7, 9.6, 9.5, 9.3, 9.1, 9.0, 8.9]
    assert [a for a, _ in _walk(trig, seq)] == [False] * 5 + [True] * 3 + [False] * 2
    # progress of more than 0.5 m restarts the clock: never stalled
    trig = _stall()
    assert not any(a for a, _ in _walk(trig, [10.0 - 0.6 * k for k in range(12)]))


def test_a_setback_hands_over_at_once_and_without_one_only_the_patience_does():
    # best 10.0; 10.4 is within the 0.5 m setback, 10.6 beyond it: handed over on that step
    # (not 5 steps later), and back once 1 m nearer than the best (9.0)
    seq = [10.0, 10.4, 10.6, 9.5, 9.1, 9.0]
    assert [a for a, _ in _walk(_stall(setback=0.5), seq)] == [False, False] + [True] * 3 \
        + [False]
    # the same walk without a setback: 9.1 is progress (below 10 − 0.5) before the 5th step
    # without it, so the Learning-Agent keeps control throughout
    assert not any(a for a, _ in _walk(_stall(), seq))
    with pytest.raises(ValueError, match="setback"):
        _stall(setback=0.0)


def test_each_hand_over_of_an_episode_needs_escalate_times_the_progress_of_the_last():
    # setback 0.5, resume 1 m, escalate 2: the k-th hand-over of an episode hands back
    # 1, 2, 4 m nearer than the best reached before it
    trig = _stall(setback=0.5, escalate=2.0)
    seq = [10.0, 10.6, 9.0,       # 1st: back at 10 - 1
           9.6, 7.5, 7.0,         # 2nd (best 9.0): still held at 7.5, back at 9 - 2
           7.6, 3.5, 3.0]         # 3rd (best 7.0): back at 7 - 4
    assert [a for a, _ in _walk(trig, seq)] == [False, True, False, True, True, False,
                                                True, True, False]
    trig.reset()  # a new episode starts again at resume
    assert [a for a, _ in _walk(trig, [10.0, 10.6, 9.0])] == [False, True, False]
    with pytest.raises(ValueError, match="escalate must be >= 1"):
        _stall(escalate=0.9)


def test_a_hand_over_that_begins_within_finish_of_the_goal_is_kept_to_the_end():
    # setback 0.5, resume 1 m, finish 5 m: the hand-over at 10.6 (beyond 5 m) is handed back
    # at 9.0 as before, and so is the one at 5.1; the one at 4.1 (best 3.5, within 5 m) holds
    # however near the goal the Rational-Agent brings the robot
    seq = [10.0, 10.6, 9.0, 6.0, 4.5, 5.1, 3.5, 4.1, 2.5, 1.0, 0.2]
    trig = _stall(setback=0.5, finish=5.0)
    assert [a for a, _ in _walk(trig, seq)] == [False, True, False, False, False, True,
                                                False] + [True] * 4
    assert all(s for _, s in _walk(trig, [0.1] * 20))  # the stall rule's, to the end
    # without finish, the same walk is handed back at 2.5 (1 m nearer than the best 3.5)
    assert [a for a, _ in _walk(_stall(setback=0.5), seq)][7:] == [True, False, False, False]
    trig.reset()  # a new episode: the first hand-over near the goal is kept again, not before
    assert [a for a, _ in _walk(trig, [4.0, 3.0, 3.6, 2.0, 1.5])] == [False, False, True,
                                                                      True, True]
    with pytest.raises(ValueError, match="finish"):
        _stall(finish=0.0)


def test_stalled_is_the_stall_rule_alone_and_either_rule_hands_over():
    trig = _stall()
    out = _walk(trig, [10.0] * 7, y=0.0)
    assert out[-1] == (True, True)  # stalled inside S
    trig.step(torch.tensor([1.5], dtype=torch.float64), state=torch.tensor([10.0]))
    assert bool(trig.active) and not bool(trig.stalled)  # outside S: the set rule's
    trig = _stall()
    assert _walk(trig, [10.0], y=1.5) == [(True, False)]
    with pytest.raises(ValueError, match="state"):
        trig.step(torch.tensor([0.0]))


def test_stall_composes_with_the_energy_rule_and_resets_per_robot():
    env = safety_envelope(S1)
    trig = _stall(EnergyTrigger(env, epsilon=0.5, dwell=3))
    y = torch.tensor([[0.0], [0.9]], dtype=torch.float64)
    d = torch.tensor([[10.0], [10.0]], dtype=torch.float64)
    first = trig.step(y, state=d)
    assert first.tolist() == [False, True]  # the energy rule, robot 1
    for _ in range(5):
        trig.step(torch.zeros(2, 1, dtype=torch.float64), state=d)
    assert trig.active.tolist() == [True, True] and trig.stalled.tolist() == [True, True]
    trig.reset(torch.tensor([True, False]))
    assert trig.step(torch.zeros(2, 1, dtype=torch.float64), state=d).tolist() == [False, True]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_single_robot_stall_path_decides_as_the_batched_path(seed):
    rng = np.random.default_rng(seed)
    setback = [None, 0.5][seed % 2]
    escalate = [1.0, 1.5][(seed // 2) % 2]
    finish = [None, 4.0][(seed // 4) % 2]
    one = _stall(setback=setback, escalate=escalate, finish=finish)
    batched = _stall(setback=setback, escalate=escalate, finish=finish)
    d = 10.0
    for _ in range(60):
        d += float(rng.choice([-0.7, -0.1, 0.0, 0.2, -1.5]))
        y = float(rng.uniform(-1.3, 1.3))
        a = one.step_single(np.array([y]), state=np.array([d]))
        b = batched.step(torch.tensor([[y]], dtype=torch.float64),
                         state=torch.tensor([[d]], dtype=torch.float64))
        assert a == bool(b[0]) and bool(one.stalled) == bool(batched.stalled[0])


def test_bad_stall_parameters_are_named():
    with pytest.raises(ValueError, match="patience"):
        _stall(patience=0.0)
    with pytest.raises(ValueError, match="another StallTrigger"):
        StallTrigger(_stall(), lambda s: s[..., 0])


def test_the_one_robot_state_follows_resets_and_batched_steps():
    """step_single keeps its bool beside the ``active`` tensor; a reset (all or by mask) or a
    batched step replaces the tensor, and active_single() then reads the tensor again, so the
    hysteresis never carries a state that was reset."""
    S = SafetySet(torch.eye(1), [-1.0], [1.0])
    trig = SetTrigger(S, hysteresis=0.5)
    assert trig.active_single() is False
    assert trig.step_single(np.array([1.2])) is True and trig.active_single() is True
    assert trig.step_single(np.array([0.8])) is True  # inside, not yet by the hysteresis
    assert bool(trig.active) is True
    trig.reset(torch.tensor(True))  # by mask
    assert trig.active_single() is False
    assert trig.step_single(np.array([0.8])) is False  # inside S, nothing to hand back
    trig.step_single(np.array([1.2]))
    trig.reset()
    assert trig.active_single() is False and trig.active is None
    trig.step(torch.tensor([1.5]))  # the batched path sets the tensor
    assert trig.active_single() is True and trig.step_single(np.array([0.8])) is True
