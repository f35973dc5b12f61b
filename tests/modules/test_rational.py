"""Rational controllers: the Riccati gain, the envelope gain, saturation and faults."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from cogrun.modules import LQRPolicy, PHYTeacher, RationalPolicyError, dlqr_gain
from cogrun.safety import safety_envelope
from tests.safety.test_safety import A_CARTPOLE, B_CARTPOLE, CARTPOLE_BOX

A_DI = np.array([[1.0, 0.1], [0.0, 1.0]])  # double integrator, dt = 0.1
B_DI = np.array([[0.005], [0.1]])


def test_riccati_gain_satisfies_the_riccati_equation_and_stabilises():
    Q, R = np.diag([1.0, 0.1]), np.array([[0.01]])
    K = dlqr_gain(A_DI, B_DI, Q, R).numpy()
    # independent check: iterate the Riccati recursion to its fixed point
    X = Q.copy()
    for _ in range(5000):
        X = Q + A_DI.T @ X @ A_DI - A_DI.T @ X @ B_DI @ np.linalg.solve(
            R + B_DI.T @ X @ B_DI, B_DI.T @ X @ A_DI)
    K_iter = -np.linalg.solve(R + B_DI.T @ X @ B_DI, B_DI.T @ X @ A_DI)
    assert np.allclose(K, K_iter, rtol=1e-6)
    assert max(abs(np.linalg.eigvals(A_DI + B_DI @ K))) < 1


def test_lqr_policy_in_a_tensordict_with_a_spec():
    spec = Bounded(low=-2.0, high=2.0, shape=(1,))
    pi = LQRPolicy.from_riccati(A_DI, B_DI, np.eye(2), [[1.0]], action_spec=spec)
    td = TensorDict({"state": torch.tensor([[0.1, 0.0], [100.0, 0.0]])}, [2])
    out = pi(td)["action"]
    assert out.shape == (2, 1) and out.dtype == torch.float32
    K = dlqr_gain(A_DI, B_DI, np.eye(2), [[1.0]])
    assert out[0].item() == pytest.approx(float(K[0, 0] * 0.1), rel=1e-5)
    assert out[1].item() == -2.0  # saturated at the spec's bound
    strict = LQRPolicy(K, low=-2.0, high=2.0, on_violation="raise")
    with pytest.raises(RationalPolicyError, match="outside"):
        strict.control(torch.tensor([100.0, 0.0]))


def test_envelope_gain_keeps_the_cartpole_in_its_envelope():
    env = safety_envelope(CARTPOLE_BOX, A=A_CARTPOLE, B=B_CARTPOLE)
    pi = LQRPolicy.from_envelope(env)
    A = torch.tensor(A_CARTPOLE, dtype=torch.float64)
    B = torch.tensor(B_CARTPOLE, dtype=torch.float64).reshape(4, 1)
    s = torch.tensor([0.3, 0.5, -0.3, 0.2], dtype=torch.float64)
    assert float(env.energy(s)) < 1
    for _ in range(100):
        s = A @ s + B @ pi.control(s)
        assert float(env.energy(s)) < 1
    assert float(s.abs().max()) < 1e-2  # and converges
    with pytest.raises(ValueError, match="no gain"):
        LQRPolicy.from_envelope(safety_envelope(CARTPOLE_BOX))


def test_phy_teacher_patch_centre():
    F = torch.tensor([[-1.0, -0.5]])
    t = PHYTeacher(F, chi=0.25)
    s = torch.tensor([2.0, 1.0])
    u = t.control(s)  # first call sets the patch centre s* = s
    assert u.tolist() == pytest.approx((F @ (s - 0.25 * s)).tolist())
    s2 = torch.tensor([1.0, 0.0])
    assert t.control(s2).tolist() == pytest.approx((F @ (s2 - 0.25 * s)).tolist())
    t.activate(s2)
    assert t.control(s2).tolist() == pytest.approx((F @ (0.75 * s2)).tolist())
    t.deactivate()
    assert t.patch_state is None
    with pytest.raises(ValueError, match="chi"):
        PHYTeacher(F, chi=1.5)


def test_faults_are_named():
    pi = LQRPolicy([[1.0, 1.0]])
    with pytest.raises(RationalPolicyError, match="non-finite"):
        pi.control(torch.tensor([float("nan"), 0.0]))
    with pytest.raises(ValueError, match="2-dim state"):
        pi.control(torch.zeros(3))
    with pytest.raises(KeyError, match="state"):
        pi(TensorDict({"observation": torch.zeros(2)}, []))
    with pytest.raises(ValueError, match="finite"):
        LQRPolicy([[float("inf"), 0.0]])


def test_one_state_takes_the_numpy_path_and_agrees_with_the_batched_one():
    """control() of one state (the fast loop's call) runs in numpy: the same action, dtype and
    errors as the same state in a batch of one, in both violation modes."""
    K = dlqr_gain(A_DI, B_DI, np.eye(2), [[1.0]])
    g = torch.Generator().manual_seed(3)
    for mode in ("clip", "raise"):
        pi = LQRPolicy(K, setpoint=[0.2, -0.1], low=-2.0, high=2.0, on_violation=mode)
        for dtype in (torch.float32, torch.float64):
            for s in torch.randn(50, 2, generator=g, dtype=dtype) * 3:
                try:
                    batched = pi.control(s.unsqueeze(0))[0]
                except RationalPolicyError:
                    with pytest.raises(RationalPolicyError, match="outside"):
                        pi.control(s)
                    continue
                one = pi.control(s)
                assert one.dtype == s.dtype and one.shape == batched.shape
                assert torch.allclose(one, batched, rtol=1e-6, atol=1e-7)
    with pytest.raises(RationalPolicyError, match="non-finite"):
        LQRPolicy(K).control(torch.tensor([float("nan"), 0.0]))


@pytest.mark.parametrize("shape", [(1, 2), (3, 4), (9, 8)])  # (9, 8): past the plain-float size
def test_a_numpy_state_gives_a_numpy_action_equal_to_the_batched_one(shape):
    """control() of one numpy state (what the coordinator's fast loop passes): a float64 numpy
    action, the batched path's value, in both violation modes and with a setpoint; a gain of
    more than 64 entries takes numpy's product instead of plain floats."""
    rng = np.random.default_rng(sum(shape))
    m, n = shape
    K = rng.normal(size=(m, n))
    for mode in ("clip", "raise"):
        pi = LQRPolicy(K, setpoint=rng.normal(size=n), low=-2.0, high=2.0, on_violation=mode)
        for _ in range(40):
            x = rng.normal(size=n)
            try:
                batched = pi.control(torch.as_tensor(x)[None])[0].numpy()
            except RationalPolicyError:
                with pytest.raises(RationalPolicyError, match="outside"):
                    pi.control(x)
                continue
            one = pi.control(x)
            assert isinstance(one, np.ndarray) and one.dtype == np.float64
            assert one.shape == (m,) and np.allclose(one, batched, rtol=1e-12, atol=1e-12)
        bad = np.zeros(n)
        bad[0] = np.nan
        with pytest.raises(RationalPolicyError, match="non-finite"):
            pi.control(bad)
        with pytest.raises(ValueError, match=f"{n}-dim state"):
            pi.control(np.zeros(n + 1))


def test_every_rational_agent_writes_its_action_key_and_names_a_missing_state_key():
    from cogrun.modules.state_policy import StatePolicy
    from cogrun.navigation import CBFNavigator
    from tests.navigation.test_cbf import _Scene

    lqr = LQRPolicy([[1.0, 2.0]], in_keys=["s"], out_keys=["u"])
    nav = CBFNavigator(_Scene(np.zeros((0, 2)), [10.0, 0.0]), speed=0.5, clearance=0.5,
                       in_keys="s", out_keys="u")
    for policy, state in [(lqr, torch.tensor([1.0, -1.0])), (nav, torch.zeros(12))]:
        assert isinstance(policy, StatePolicy)
        out = policy(TensorDict({"s": state}))
        torch.testing.assert_close(out["u"], policy.control(state))
        with pytest.raises(KeyError, match=rf"{type(policy).__name__} needs 's'"):
            policy(TensorDict({"state": state}))


def test_a_rational_agent_reads_one_state_and_writes_one_action():
    with pytest.raises(ValueError, match="LQRPolicy reads one state and writes one action: "
                                         "in_keys must hold one key"):
        LQRPolicy([[1.0, 2.0]], in_keys=["s", "t"])
    nested = LQRPolicy([[1.0, 2.0]], in_keys=("robot", "s"), out_keys=["u"])
    assert nested.in_keys == [("robot", "s")] and nested.out_keys == ["u"]
    out = nested(TensorDict({"robot": {"s": torch.tensor([1.0, -1.0])}}))
    torch.testing.assert_close(out["u"], nested.control(torch.tensor([1.0, -1.0])))
