"""SafetyCoordinator: specs, flags, the fast inner loop, faults, and safety under attack."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from tensordict.utils import unravel_key
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, TransformedEnv
from torchrl.envs.transforms import Compose, RenameTransform
from torchrl.envs.utils import check_env_specs

from cogrun.envs import (
    REWARD_TERM,
    EnergyTrigger,
    SafetyCoordinator,
    SetTrigger,
    ShieldTrigger,
    StallTrigger,
)
from cogrun.modules import LQRPolicy, dlqr_gain
from cogrun.replay import DualReplayBuffer
from cogrun.safety import SafetySet, safety_envelope
from tests.envs.mock import SubstepCart

BOX = SafetySet(torch.eye(2), [-1.0, -1.0], [1.0, 1.0], names=["x", "v"])
A_FAST = np.array([[1.0, 0.005], [0.0, 1.0]])
B_FAST = np.array([[0.0], [0.005]])


def cart_rational(u_max=5.0):
    K = dlqr_gain(A_FAST, B_FAST, np.diag([10.0, 10.0]), [[0.01]])
    return LQRPolicy(K, low=-u_max, high=u_max)


def cart_env(**kw):
    base = SubstepCart(**{k: kw.pop(k) for k in list(kw) if k in
                          ("substeps", "dt", "u_max", "fail_x", "init_scale", "seed",
                           "numpy")})
    keys = kw.pop("keys", {})
    coordinator = SafetyCoordinator(kw.pop("rational", cart_rational()), BOX, **kw)
    return TransformedEnv(base, coordinator.set_keys(**keys)), base, coordinator


def pendulum_env(**kw):
    keys = kw.pop("keys", {})
    state, safety = keys.get("state", "state"), keys.get("safety_state", "safety_state")
    env = TransformedEnv(GymEnv("InvertedPendulum-v5"),
                         RenameTransform(["observation"], [state], create_copy=True))
    env.append_transform(RenameTransform(["observation"], [safety], create_copy=True))
    S = SafetySet([[0.0, 1.0, 0.0, 0.0]], [-0.05], [0.05], names=["theta"])
    rational = LQRPolicy([[0.5, 20.0, 0.5, 3.0]], low=-3.0, high=3.0)
    env.append_transform(SafetyCoordinator(rational, S, **kw).set_keys(**keys))
    return env


def test_specs_pass_on_a_gym_env_and_on_a_substepping_env():
    check_env_specs(pendulum_env(), seed=0)
    env, _, _ = cart_env()
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["rational"].dtype == torch.bool and not bool(td["rational"])
    assert td[REWARD_TERM].shape == (1,)


def policy(action):
    def fn(td):
        td.set("action", torch.as_tensor(action, dtype=torch.float64).reshape(1).clone())
        return td
    return fn


def test_fast_loop_aggregates_the_sub_steps_consistently():
    env, base, _ = cart_env(substeps=10, init_scale=0.0)
    env.reset()
    # full force to the right from v = 0.98: v crosses 1 within the env step
    base._s = torch.tensor([0.0, 0.98], dtype=torch.float64)
    td = env.step(policy(5.0)(TensorDict({}, [])))
    applied = torch.stack(base.applied_log)
    rational_steps = int((applied[:, 0] != 5.0).sum())
    nxt = td["next"]
    assert 0 < rational_steps < 10  # part of the step was learning, part rational
    assert bool(nxt["rational"])
    assert float(nxt["rational_fraction"]) == pytest.approx(rational_steps / 10)
    assert torch.allclose(nxt["action_applied"], applied.mean(0))
    assert float(nxt["action_learning"]) == 5.0
    assert float(nxt[REWARD_TERM]) == -1.0


def test_set_trigger_hands_over_and_back():
    env, base, _ = cart_env(substeps=1, init_scale=0.0, activation_weight=0.3)
    env.reset()
    base._s = torch.tensor([0.0, 1.05], dtype=torch.float64)  # outside S (v > 1)
    td = env.step(policy(0.0)(TensorDict({}, [])))
    assert bool(td["next", "rational"])
    assert float(td["next", "action_applied"]) < 0  # the rational agent brakes
    reward_without = -float(td["next", "state"][0]) ** 2
    assert float(td["next", "reward"]) == pytest.approx(reward_without - 0.3)
    base._s = torch.tensor([0.0, 0.5], dtype=torch.float64)  # back inside
    td = env.step(policy(1.0)(TensorDict({}, [])))
    assert not bool(td["next", "rational"])
    assert float(td["next", "action_applied"]) == 1.0


def test_bad_learning_actions_are_faults():
    env, base, _ = cart_env(substeps=1, init_scale=0.0)
    env.reset()
    for bad in (float("nan"), float("inf"), 50.0):
        base._s = torch.tensor([0.2, 0.0], dtype=torch.float64)
        td = env.step(policy(bad)(TensorDict({}, [])))
        nxt = td["next"]
        assert bool(nxt["fault"]) and bool(nxt["rational"])
        assert bool(torch.isfinite(nxt["action_applied"]).all())
        assert float(nxt["action_applied"].abs()) <= 5.0


class Broken(torch.nn.Module):
    def control(self, state):
        raise RuntimeError("sensor fusion lost")


def test_a_failing_rational_agent_triggers_the_emergency_action(caplog):
    env, base, _ = cart_env(substeps=1, init_scale=0.0, rational=Broken())
    env.reset()
    base._s = torch.tensor([1.5, 0.0], dtype=torch.float64)
    with caplog.at_level(logging.ERROR, logger="cogrun"):
        td = env.step(policy(3.0)(TensorDict({}, [])))
    assert bool(td["next", "emergency"])
    assert float(td["next", "action_applied"]) == 0.0  # the env's declared stop
    assert "sensor fusion lost" in caplog.text


def make_adversary(attack: str, seed: int):
    g = torch.Generator().manual_seed(seed)

    def adversary(td):
        if attack == "saturated":
            a = torch.tensor([5.0 if seed % 2 else -5.0], dtype=torch.float64)
        else:
            a = (torch.rand(1, generator=g, dtype=torch.float64) * 2 - 1) * 5.0
        td.set("action", a)
        return td

    return adversary


@pytest.mark.parametrize("attack", ["saturated", "random"])
def test_safety_invariant_under_attack(attack):
    """An adversarial learning policy: the state leaves S only as far as one fast sub-step and
    the braking allow, and never reaches the failure set, over many seeded episodes.

    With |u| ≤ 5 and sub-steps of 5 ms, a sub-step adds at most 0.025 to |v| before the check
    catches it (|v| ≤ 1.025), and braking from there stops within v²/(2·5) (|x| ≤ 1.105)."""
    worst_x = worst_v = 0.0
    for seed in range(12):
        env, base, _ = cart_env(substeps=10, seed=seed, fail_x=1.25)
        td = env.rollout(200, make_adversary(attack, seed), break_when_any_done=False)
        traj = torch.stack(base.trajectory)
        assert not bool(td["next", "done"].any()), f"failure set reached (seed {seed})"
        worst_x = max(worst_x, float(traj[:, 0].abs().max()))
        worst_v = max(worst_v, float(traj[:, 1].abs().max()))
        if attack == "saturated":
            assert bool(td["next", "rational"].any())
    assert worst_v <= 1 + 5.0 * 0.005 + 1e-9
    assert worst_x <= 1 + (1 + 5.0 * 0.005) ** 2 / (2 * 5.0) + 0.01


def test_collector_carries_the_flags_and_the_dual_buffer_routes_them():
    env, _, _ = cart_env(substeps=10, init_scale=0.9)
    collector = Collector(env, policy(4.0), frames_per_batch=64, total_frames=128)
    rb = DualReplayBuffer(capacity=1000, k_learning=8, k_rational=8)
    for data in collector:
        for key in ("rational", "rational_fraction", "action_applied", "fault", "emergency"):
            assert ("next", key) in data.keys(True, True)
        rb.extend(data)
    collector.shutdown()
    assert len(rb.learning) > 0 and len(rb.rational) > 0
    stored = rb.rational.storage.get(slice(0, len(rb.rational)))
    assert bool(stored["next", "rational"].all())
    # the stored action is the applied one; the proposal is kept beside it
    assert torch.allclose(stored["action"], stored["next", "action_applied"])
    assert bool((stored["action_learning"] == 4.0).all())


def test_bad_configuration_is_named():
    with pytest.raises(ValueError, match="trigger must be"):
        SafetyCoordinator(cart_rational(), BOX, trigger="magic")
    with pytest.raises(ValueError, match=r"trigger=EnergyTrigger\(envelope"):
        SafetyCoordinator(cart_rational(), BOX, trigger="energy")
    with pytest.raises(ValueError, match=r"trigger=ShieldTrigger\(model, envelope"):
        SafetyCoordinator(cart_rational(), BOX, trigger="shield")
    with pytest.raises(TypeError, match="unexpected keyword argument 'hysterisis'"):
        SafetyCoordinator(cart_rational(), BOX, hysterisis=0.1)


def test_energy_trigger_through_the_coordinator_dwells():
    envelope = safety_envelope(BOX)  # energy = x² + v²
    env, base, _ = cart_env(substeps=1, init_scale=0.0,
                            trigger=EnergyTrigger(envelope, epsilon=0.25, dwell=3))
    env.reset()
    flags = []
    for x in (0.1, 0.6, 0.0, 0.0, 0.0, 0.0):
        base._s = torch.tensor([x, 0.0], dtype=torch.float64)
        flags.append(bool(env.step(policy(0.0)(TensorDict({}, [])))["next", "rational"]))
    assert flags == [False, True, True, True, False, False]


def test_shield_through_the_coordinator_keeps_recoverable_actions():
    envelope = safety_envelope(BOX)

    def model(s, a):  # the cart over one fast sub-step
        v = s[..., 1:] + a.to(s.dtype) * 0.005
        return torch.cat([s[..., :1] + v * 0.005, v], -1)

    # built without S and backup: the coordinator binds BOX and its LQR
    shield = ShieldTrigger(model, envelope, horizon=400)
    env, base, coordinator = cart_env(substeps=1, init_scale=0.0, trigger=shield)
    assert shield.safety_set is BOX and shield.backup == coordinator._rational_control
    env.reset()
    base._s = torch.tensor([0.0, 0.0], dtype=torch.float64)
    assert not bool(env.step(policy(1.0)(TensorDict({}, [])))["next", "rational"])
    base._s = torch.tensor([0.95, 0.99], dtype=torch.float64)  # pushing on into the wall
    td = env.step(policy(5.0)(TensorDict({}, [])))
    assert bool(td["next", "rational"]) and float(td["next", "action_applied"]) < 0


def test_rational_agent_returning_nan_is_an_emergency():
    class NaNPolicy(torch.nn.Module):
        def control(self, state):
            return torch.full((*state.shape[:-1], 1), float("nan"), dtype=state.dtype)

    env, base, _ = cart_env(substeps=1, init_scale=0.0, rational=NaNPolicy(),
                            emergency_action=torch.tensor([-1.0]))
    env.reset()
    base._s = torch.tensor([1.5, 0.0], dtype=torch.float64)
    td = env.step(policy(0.0)(TensorDict({}, [])))
    assert bool(td["next", "emergency"]) and float(td["next", "action_applied"]) == -1.0


def test_phy_teacher_patch_centre_is_set_on_hand_over():
    from cogrun.modules import PHYTeacher

    K = dlqr_gain(A_FAST, B_FAST, np.diag([10.0, 10.0]), [[0.01]])
    teacher = PHYTeacher(K, chi=0.5, low=-5.0, high=5.0)
    env, base, _ = cart_env(substeps=1, init_scale=0.0, rational=teacher)
    env.reset()
    assert teacher.patch_state is None  # reset clears it
    base._s = torch.tensor([1.2, 0.0], dtype=torch.float64)
    env.step(policy(0.0)(TensorDict({}, [])))
    assert teacher.patch_state.tolist() == [1.2, 0.0]
    base._s = torch.tensor([1.1, -0.1], dtype=torch.float64)  # still outside: same patch
    env.step(policy(0.0)(TensorDict({}, [])))
    assert teacher.patch_state.tolist() == [1.2, 0.0]


def test_batched_envs_decide_per_robot():
    from torchrl.envs import SerialEnv

    base = SerialEnv(2, lambda: SubstepCart(substeps=1, init_scale=0.0))
    env = TransformedEnv(base, SafetyCoordinator(cart_rational(), BOX))
    check_env_specs(env, seed=0)
    td = env.reset()
    td["state"] = torch.tensor([[0.0, 0.0], [1.5, 0.0]], dtype=torch.float64)
    td["safety_state"] = td["state"].clone()
    td["action"] = torch.tensor([[1.0], [1.0]], dtype=torch.float64)
    out = env.step(td)["next"]
    assert out["rational"].reshape(-1).tolist() == [False, True]
    assert out["rational"].shape == (2, 1)
    assert float(out["action_applied"][0]) == 1.0 and float(out["action_applied"][1]) < 0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), hysteresis=st.sampled_from([0.0, 0.3]))
def test_single_robot_fast_path_decides_as_the_batched_path(seed, hysteresis):
    """decide_single (numpy, one robot) and decide (tensors) on the same sequence of states,
    NaN and out-of-spec actions included: same applied action and flags at every step."""
    rng = np.random.default_rng(seed)
    env_a, _, fast = cart_env(trigger=SetTrigger(hysteresis=hysteresis))
    env_b, _, slow = cart_env(trigger=SetTrigger(hysteresis=hysteresis))
    env_a.reset()
    env_b.reset()
    for _ in range(30):
        y = rng.uniform(-1.6, 1.6, 2)
        if rng.random() < 0.1:
            y[rng.integers(2)] = np.nan
        a = rng.uniform(-7.0, 7.0, 1)
        if rng.random() < 0.1:
            a[0] = np.nan
        state = torch.as_tensor(np.nan_to_num(y))
        applied, rational, fault, emergency = fast.decide_single(y, state, a)
        out = slow.decide(torch.as_tensor(y)[None], state[None], torch.as_tensor(a)[None])
        assert rational == bool(out["rational"][0]) and fault == bool(out["fault"][0])
        assert emergency == bool(out["emergency"][0])
        assert np.allclose(applied, out["applied"][0].numpy(), equal_nan=True)


def test_a_stall_is_recorded_under_its_own_keys_beside_the_safety_hand_over():
    # the cart's "distance to go" is 1 − x (a goal at x = 1): a learner holding still inside S
    # makes no progress; after the patience (0.1 s = 20 fast steps = 2 env steps) the LQR
    # takes over, for lack of progress alone
    stall = StallTrigger("set", lambda s: 1.0 - s[..., 0], patience=0.1, progress=0.05,
                         resume=0.3, dt=0.005)
    env, _, coordinator = cart_env(trigger=stall, init_scale=0.0)
    assert coordinator.trigger is stall and type(stall.inner).__name__ == "SetTrigger"
    check_env_specs(env, seed=0)
    td = env.reset()
    assert not bool(td["stall"]) and float(td["stall_fraction"]) == 0.0
    rows = []
    for _ in range(4):
        td["action"] = torch.zeros(1, dtype=torch.float64)
        td = env.step(td)
        rows.append(td["next"].clone())
        td = td["next"]
    shares = [float(r["stall_fraction"]) for r in rows]
    # fast step 1 sets the best; 20 steps later (fast step 21, the first of env step 3) no
    # progress has come and the stall rule takes over
    assert shares == pytest.approx([0.0, 0.0, 1.0, 1.0])
    assert [bool(r["stall"]) for r in rows] == [False, False, True, True]
    for r in rows:  # the safety set never asked: every rational sub-step was the stall's
        assert float(r["rational_fraction"]) == pytest.approx(float(r["stall_fraction"]))
    env2, _, _ = cart_env(init_scale=0.0)
    assert "stall" not in env2.reset()  # without the rule, no keys of its own


def test_a_stall_over_the_batched_path_matches_the_fast_path():
    stall_a = StallTrigger("set", lambda s: 1.0 - s[..., 0], patience=0.02, dt=0.005)
    stall_b = StallTrigger("set", lambda s: 1.0 - s[..., 0], patience=0.02, dt=0.005)
    _, _, fast = cart_env(trigger=stall_a)
    _, _, slow = cart_env(trigger=stall_b)
    rng = np.random.default_rng(3)
    for _ in range(40):
        y = rng.uniform(-1.2, 1.2, 2)
        a = rng.uniform(-2.0, 2.0, 1)
        state = torch.as_tensor(y)
        applied, rational, _, _ = fast.decide_single(y, state, a)
        out = slow.decide(state[None], state[None], torch.as_tensor(a)[None])
        assert rational == bool(out["rational"][0])
        assert bool(stall_a.stalled) == bool(out["stall"][0])
        assert np.allclose(applied, out["applied"][0].numpy())


def test_the_single_robot_step_writes_what_the_batched_path_writes(monkeypatch):
    """The per-step keys of one robot (plain numbers, two tensors) equal those of the tensor
    path on the same sub-stepping env, actions and states: values, dtypes and shapes."""
    outputs = []
    for single in (True, False):
        env, _, _ = cart_env(seed=4, activation_weight=0.3)
        if not single:
            monkeypatch.setattr(SafetyCoordinator, "_single_path", lambda self, y: False)
        torch.manual_seed(5)
        td = env.reset()
        steps = []
        for _ in range(25):
            td.set("action", torch.rand(env.action_spec.shape) * 6 - 1)  # drifts out of S
            td = env.step(td)
            steps.append(td["next"].clone())
            td = td["next"]
        outputs.append(steps)
        monkeypatch.undo()
    keys = ["rational", "rational_fraction", "fault", "emergency", REWARD_TERM,
            "action_learning", "action_applied", "reward"]
    assert any(bool(s["rational"]) for s in outputs[0]), "the teacher must act at some step"
    for fast, slow in zip(*outputs, strict=True):
        for key in keys:
            a, b = fast.get(key), slow.get(key)
            assert a.dtype == b.dtype and a.shape == b.shape, key
            assert torch.allclose(a.double(), b.double(), atol=1e-6), key


class _TensorOnlyLQR:
    """A rational policy that has not declared ``numpy_control``: it is handed tensors."""

    def __init__(self, policy):
        self.policy, self.seen = policy, set()

    def control(self, state):
        self.seen.add(type(state).__name__)
        assert isinstance(state, torch.Tensor)
        return self.policy.control(state)


@pytest.mark.parametrize("trigger", ["set", "energy"])
def test_a_numpy_supervisor_call_decides_and_records_as_a_tensor_one(trigger):
    """CogRun's envs call the supervisor with numpy vectors and get numpy back; a third-party
    env may pass tensors and gets a tensor. Both give the same actions at every fast step and
    the same keys; a trigger without a one-robot path (energy) takes the tensor path inside."""
    runs = []
    for numpy_protocol in (True, False):
        made = EnergyTrigger(safety_envelope(BOX)) if trigger == "energy" else trigger
        env, base, _ = cart_env(seed=2, numpy=numpy_protocol, trigger=made)
        torch.manual_seed(1)
        td = env.reset()
        applied, steps = [], []
        for _ in range(25):  # drifts out of S; some actions outside the spec (faults)
            td.set("action", torch.rand(env.action_spec.shape, dtype=torch.float64) * 10 - 2)
            td = env.step(td)
            applied.append(torch.stack(base.applied_log))
            steps.append(td["next"].clone())
            td = td["next"]
        runs.append((applied, steps))
    (a_np, s_np), (a_t, s_t) = runs
    assert any(bool(s["rational"]) for s in s_np), "the teacher must act at some step"
    for x, y in zip(a_np, a_t, strict=True):
        assert x.dtype == y.dtype == torch.float64
        assert torch.allclose(x, y, atol=1e-12)
    for x, y in zip(s_np, s_t, strict=True):
        for key in ("rational", "rational_fraction", "fault", "action_applied", "reward"):
            assert x[key].dtype == y[key].dtype and torch.allclose(
                x[key].double(), y[key].double(), atol=1e-12), key


def test_the_fast_path_hands_tensors_to_a_policy_that_did_not_ask_for_numpy():
    policy = _TensorOnlyLQR(cart_rational())
    env, _, coordinator = cart_env(numpy=True, rational=policy, init_scale=0.0)
    td = env.reset()
    td.set("action", torch.tensor([5.0], dtype=torch.float64))  # drives out of S
    for _ in range(20):
        td = env.step(td)["next"]
        td.set("action", torch.tensor([5.0], dtype=torch.float64))
    assert policy.seen == {"Tensor"}
    assert coordinator._policy_calls().numpy is False
    # CogRun's own policies take numpy and say so
    assert LQRPolicy.numpy_control and cart_rational().control(np.zeros(2)).dtype == np.float64


def test_a_fault_is_judged_per_step_even_when_the_env_reuses_the_action_array():
    """The fault check is kept for the held action within a step; every new step judges its
    action afresh (an env that writes each step's action into the same array is no exception)."""
    env, _, coordinator = cart_env()
    env.reset()
    held = np.array([np.nan])
    td = TensorDict({"action": torch.zeros(1, dtype=torch.float64)}, [])
    flags = []
    for value in (np.nan, 0.5, 9.0, -0.5):
        coordinator._inv_call(td)  # a new env step
        held[0] = value
        flags.append([coordinator.decide_single(np.zeros(2), np.zeros(2), held)[2]
                      for _ in range(3)])
    assert flags == [[True] * 3, [False] * 3, [True] * 3, [False] * 3]


def _renamed(keys):
    """Every key under ``("coordinator", ...)``: nested, the reward term two levels down."""
    return [("coordinator", *((k,) if isinstance(k, str) else k)) for k in keys]


def _batched(**kw):
    from torchrl.envs import SerialEnv

    base = SerialEnv(2, lambda: SubstepCart(substeps=10, init_scale=0.5))
    keys = kw.pop("keys", {})
    return TransformedEnv(base, SafetyCoordinator(cart_rational(), BOX, **kw).set_keys(**keys))


def _stalled(**kw):
    stall = StallTrigger("set", lambda s: 1.0 - s[..., 0], patience=0.02, dt=0.005)
    return cart_env(trigger=stall, init_scale=0.5, **kw)[0]


def _constant(action):
    def fn(td):
        return td.set("action", action.clone())
    return fn


@pytest.mark.parametrize("make, keys", [
    (lambda **kw: cart_env(numpy=True, init_scale=0.5, **kw)[0], SafetyCoordinator.OUT_KEYS),
    (_batched, SafetyCoordinator.OUT_KEYS),
    (_stalled, SafetyCoordinator.OUT_KEYS + SafetyCoordinator.STALL_OUT_KEYS),
    (pendulum_env, SafetyCoordinator.OUT_KEYS),
], ids=["one-robot", "batched", "stall", "gym"])
def test_renamed_out_keys_carry_what_the_default_keys_carry(make, keys):
    """The same env, seed and actions with the default and with renamed keys: the specs hold
    for the renamed keys, every renamed key carries its default's values, and no default key
    is written."""
    renamed = _renamed(keys)
    names = ["rational", "rational_fraction", "fault", "emergency", "action_learning",
             "action_applied", "reward_term", "stall", "stall_fraction"][:len(keys)]
    default_env, env = make(), make(keys=dict(zip(names, renamed, strict=True)))
    coordinators = [t for e in (default_env, env) for t in ([*e.transform] if isinstance(
        e.transform, Compose) else [e.transform]) if isinstance(t, SafetyCoordinator)]
    assert [list(c.out_keys) for c in coordinators] == [list(keys), renamed]
    check_env_specs(env, seed=0)
    rollouts = []
    for e in (default_env, env):
        e.set_seed(3)
        push = torch.full(e.action_spec.shape, 3.0, dtype=e.action_spec.dtype)
        rollouts.append(e.rollout(12, _constant(push), break_when_any_done=False))
    plain, moved = rollouts
    assert bool(plain["next", "rational"].any()), "the Rational-Agent must act at some step"
    for old, new in zip(keys, renamed, strict=True):
        for where in ((), ("next",)):
            assert torch.equal(plain[(*where, *((old,) if isinstance(old, str) else old))],
                               moved[(*where, *new)]), (where, old)
    assert torch.equal(plain["next", "reward"], moved["next", "reward"])
    written = set(moved.keys(True, True)) | set(moved["next"].keys(True, True))
    assert not written & {unravel_key(k) for k in keys}
    if "stall" in keys:
        assert bool(plain["next", "stall"].any()), "the stall rule must act at some step"


def test_renamed_read_keys_carry_what_the_default_keys_carry():
    """A gym env (decided once per step from the tensordict) whose state and safety state sit
    under other keys: the coordinator told so with set_keys decides as with the defaults."""
    plain = pendulum_env(trigger=SetTrigger(hysteresis=0.01))
    moved = pendulum_env(trigger=SetTrigger(hysteresis=0.01),
                         keys={"state": ("robot", "state"), "safety_state": "y"})
    outs = []
    for e in (plain, moved):
        e.set_seed(1)
        outs.append(e.rollout(15, _constant(torch.full((1,), 2.5)), break_when_any_done=False))
    assert bool(outs[0]["next", "rational"].any()), "the Rational-Agent must act at some step"
    for key in ("rational", "action_applied", "reward"):
        assert torch.equal(outs[0]["next", key], outs[1]["next", key]), key
    assert "state" not in outs[1] and ("robot", "state") in outs[1].keys(True)


def test_set_keys_names_what_is_wrong_and_out_keys_follow():
    coordinator = SafetyCoordinator(cart_rational(), BOX)
    with pytest.raises(ValueError, match=r"has no key 'rationale'; its keys: .*'rational'"):
        coordinator.set_keys(rationale="r")
    with pytest.raises(ValueError, match=r"must differ, got \['fault'\] more than once"):
        coordinator.set_keys(emergency="fault")
    with pytest.raises(ValueError, match=r"got \['reward'\] more than once"):
        coordinator.set_keys(rational="reward")
    with pytest.raises(ValueError, match="key 'rational' cannot be None"):
        coordinator.set_keys(rational=None)
    assert coordinator.out_keys[0] == "rational"  # a refused rename changes nothing
    coordinator.set_keys(rational=("coordinator", "rational"))
    assert coordinator.out_keys[0] == ("coordinator", "rational")
    assert coordinator.tensor_keys.rational == ("coordinator", "rational")
    stall = SafetyCoordinator(cart_rational(), BOX,
                              trigger=StallTrigger("set", lambda s: s[..., 0]))
    assert stall.set_keys(stall="stuck").out_keys[-2:] == ["stuck", "stall_fraction"]
    assert SafetyCoordinator(cart_rational(), BOX).out_keys == [
        "rational", "rational_fraction", "fault", "emergency", "action_learning",
        "action_applied", REWARD_TERM]
