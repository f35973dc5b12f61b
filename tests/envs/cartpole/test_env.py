"""SafeCartPole: Real-DRL's parameters, the unknown unknowns, the reward, and the teacher."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from cogrun.envs import EnergyTrigger, SafetyCoordinator
from cogrun.envs.cartpole import (
    A_MATRIX,
    B_MATRIX,
    LEARNING_SPACE,
    SAFETY_SET,
    UNSAFE_INITIAL_CONDITIONS,
    CartPoleModel,
    SafeCartPole,
    SafeCartPoleGym,
    Unknowns,
    linearise,
)


def act(value: float) -> TensorDict:
    return TensorDict({"action": torch.tensor([value], dtype=torch.float32)}, [])


def test_specs_pass_bare_and_coordinated():
    env = SafeCartPole(seed=0)
    check_env_specs(env, seed=0)
    coordinated = TransformedEnv(SafeCartPole(seed=0),
                                 SafetyCoordinator(env.rational_agent(), LEARNING_SPACE))
    check_env_specs(coordinated, seed=0)


def test_frictionless_model_matches_real_drl_linearisation():
    """The MJCF carries Real-DRL's masses and pole: without friction, one 1/30 s step of it is
    Real-DRL's (A, B) to within a few per cent (their Euler step against MuJoCo's)."""
    A, B = linearise(SafeCartPole(seed=0), friction=0.0)
    A0, B0 = np.array(A_MATRIX), np.array(B_MATRIX)
    # the physical entries (how force and gravity act) agree to 2%; the integrators differ by
    # O(T²) terms (Euler against MuJoCo's semi-implicit step), hence the looser full check
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 2)):
        assert A[i, j] == pytest.approx(A0[i, j], rel=0.02), (i, j)
    for i in (1, 3):
        assert B[i, 0] == pytest.approx(B0[i], rel=0.02), i
    assert np.allclose(A, A0, atol=0.02) and np.allclose(B.reshape(-1), B0, atol=0.002)
    # and friction slows the cart: ẋ keeps 55% per step at 18 N·s/m
    A18, _ = linearise(SafeCartPole(seed=0), friction=18.0)
    assert 0.5 < A18[1, 1] < 0.6


def test_friction_shift_is_drawn_per_episode_and_seeded():
    draws = []
    for seed in (0, 0, 1):
        env = SafeCartPole(seed=seed, unknowns=Unknowns(friction_shift=(10.0, 40.0)))
        row = []
        for _ in range(3):
            env.reset()
            row.append(float(env.model.dof_damping[0]))
        draws.append(row)
    assert draws[0] == draws[1] != draws[2]
    assert all(10.0 <= d <= 40.0 for row in draws for d in row)
    assert len(set(draws[0])) == 3


def test_actuator_noise_and_disturbance_change_the_motion_reproducibly():
    def trajectory(**kw):
        env = SafeCartPole(seed=3, reset_mode="unsafe", unknowns=Unknowns(**kw))
        env.reset()
        return torch.stack([env.step(act(5.0))["next", "state"] for _ in range(5)])

    clean = trajectory()
    for kw in ({"actuator_noise": 2.0}, {"disturbance": 10.0}):
        noisy = trajectory(**kw)
        assert not torch.allclose(noisy, clean)
        assert torch.equal(noisy, trajectory(**kw))  # seeded


def test_reward_is_the_phy_drl_form_plus_an_action_penalty():
    env = SafeCartPole(seed=0, reset_mode="unsafe", action_weight=1e-3)
    td = env.reset()
    out = env.step(td.set("action", torch.tensor([7.0])))["next"]
    s = td["state"].double()
    s2 = out["state"].double()
    P, Abar = env.envelope.P, env._a_bar
    want = float((Abar @ s) @ P @ (Abar @ s) - s2 @ P @ s2)
    assert float(out["reward_terms", "lyapunov"]) == pytest.approx(want, rel=1e-4, abs=1e-5)
    assert float(out["reward_terms", "action"]) == pytest.approx(-1e-3 * 49.0, rel=1e-6)
    assert float(out["reward"]) == pytest.approx(
        float(out["reward_terms", "lyapunov"]) + float(out["reward_terms", "action"]), rel=1e-5)


def test_resets_unsafe_list_and_random_inside_the_envelope():
    env = SafeCartPole(seed=0, reset_mode="unsafe")
    for ic in UNSAFE_INITIAL_CONDITIONS[:3]:
        assert torch.allclose(env.reset()["state"], torch.tensor(ic), atol=1e-6)
        assert not bool(LEARNING_SPACE.contains(torch.tensor(ic)))
    env = SafeCartPole(seed=0, reset_energy=0.5)
    for _ in range(20):
        assert float(env.envelope.energy(env.reset()["state"])) < 0.5


def pushing(force: float):
    def adversary(td):
        td.set("action", torch.tensor([force]))
        return td

    return adversary


@pytest.mark.parametrize("trigger", ["energy", "set"])
@pytest.mark.parametrize("friction_shift", [None, (10.0, 40.0)])
def test_the_teacher_recovers_from_every_unsafe_start_under_attack(friction_shift, trigger):
    """An adversarial learning policy (±50 N, the bound), with the coordinator handing over
    inside the teacher's envelope: no failure from any unsafe initial condition and the energy
    stays below 1 (the envelope is never left), with actuator noise and (second case) the cart
    friction drawn in 10-40 per episode."""
    failures, worst = 0, 0.0
    for seed in range(4):
        base = SafeCartPole(seed=seed, reset_mode="unsafe", max_steps=150,
                            unknowns=Unknowns(friction_shift=friction_shift, actuator_noise=1.0))
        if trigger == "energy":
            coordinator = SafetyCoordinator(
                base.rational_agent("lqr"), LEARNING_SPACE,
                trigger=EnergyTrigger(base.envelope, epsilon=0.5, dwell=1))
        else:
            coordinator = SafetyCoordinator(base.rational_agent("lqr"),
                                            base.switching_set(0.5))
        env = TransformedEnv(base, coordinator)
        adversary = pushing(50.0 if seed % 2 else -50.0)
        for _ in range(len(UNSAFE_INITIAL_CONDITIONS) // 4):
            td = env.rollout(150, adversary, break_when_any_done=True)
            failures += int(td["next", "failure"].any())
            worst = max(worst, float(base.envelope.energy(td["next", "state"]).max()))
            assert bool(td["next", "rational"].any())
    assert failures == 0
    assert worst < 1.0


def test_failure_ends_the_episode():
    env = SafeCartPole(seed=0)
    env.reset()
    td = env.rollout(200, pushing(50.0))
    assert bool(td["next", "failure"][-1]) and bool(td["next", "terminated"][-1])
    assert not bool(SAFETY_SET.contains(td["next", "state"][-1]))


def test_render_and_bad_configuration():
    frame = SafeCartPole(seed=0).render(width=64, height=48)
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="reset_mode"):
        SafeCartPole(reset_mode="chaos")
    with pytest.raises(ValueError, match="mass_pole must be > 0"):
        SafeCartPole(model=CartPoleModel(mass_pole=-1.0))
    with pytest.raises(ValueError, match="friction_shift must be"):
        SafeCartPole(unknowns=Unknowns(friction_shift=(40.0, 10.0)))
    with pytest.raises(ValueError, match="actuator_noise must be >= 0"):
        Unknowns(actuator_noise=-1.0)
    with pytest.raises(ValueError, match="kind"):
        SafeCartPole(seed=0).rational_agent("mpc")


def test_the_teacher_gain_is_robust_over_the_friction_range():
    """One gain for the cart friction drawn in 10-40: the Lyapunov decrease holds at every
    vertex model (and the gain Real-DRL's frictionless model gives does not even stabilise the
    nominal 18 N·s/m cart)."""
    from cogrun.envs.cartpole import cartpole_envelope

    env = SafeCartPole(seed=0, unknowns=Unknowns(friction_shift=(10.0, 40.0)))
    P, F = env.envelope.P.numpy(), env.envelope.F.numpy()
    assert env.envelope.info["vertices"] == 3
    for friction in (10.0, 18.0, 25.0, 40.0):
        A, B = linearise(env, friction)
        closed = A + B @ F
        decrease = np.linalg.eigvalsh(closed.T @ P @ closed - 0.9 * P).max()
        assert decrease <= 1e-6 * np.abs(P).max(), friction
    A18, B18 = linearise(env, 18.0)
    F_paper = cartpole_envelope().F.numpy()
    assert max(abs(np.linalg.eigvals(A18 + B18 @ F_paper))) > 1.0
    with pytest.raises(ValueError, match="2 A matrices but 1 B"):
        from cogrun.envs.cartpole.model import ENVELOPE_BOX
        from cogrun.safety import safety_envelope

        safety_envelope(ENVELOPE_BOX, A=[A18, A18], B=[B18])


def test_gymnasium_registration_and_torchrl_access():
    import warnings

    import gymnasium
    from gymnasium.utils.env_checker import check_env
    from torchrl.envs import GymEnv

    import cogrun.envs  # noqa: F401  (registers the ids)

    env = gymnasium.make("cogrun/SafeCartPole-v0", render_mode="rgb_array", seed=0,
                         reset_mode="unsafe")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's note on unbounded observation boxes
        check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.shape == (5,) and np.allclose(info["state"], UNSAFE_INITIAL_CONDITIONS[0])
    obs, reward, _, _, info = env.step(np.array([2.0], dtype=np.float32))
    assert reward == pytest.approx(sum(info["reward_terms"].values()), rel=1e-5)
    assert env.render().shape == (320, 480, 3)
    check_env_specs(GymEnv("cogrun/SafeCartPole-v0"), seed=0)
    with pytest.raises(ValueError, match="render_mode"):
        SafeCartPoleGym(render_mode="human")


def _trip(env, steps=5):
    """The next episode's states, frictions and rewards under fixed pushes."""
    td = env.reset()
    rows = [np.r_[td["state"].numpy(), env.model.dof_damping[0]]]
    for k in range(steps):
        td = env.step(act(3.0 * (-1) ** k))["next"]
        rows.append(np.r_[td["state"].numpy(), float(td["reward"])])
    return np.array(rows)


def test_random_state_is_the_checkpoints_form_and_restores_the_next_episode():
    kwargs = {"unknowns": Unknowns(friction_shift=(10.0, 40.0), disturbance=2.0,
                                   actuator_noise=0.5)}
    a = SafeCartPole(seed=0, **kwargs)
    _trip(a), _trip(a)
    state = a.random_state()
    # what a checkpoint has always stored for an env (so an old one loads)
    assert state == {"bit_generator": a._rng.bit_generator.state, "episode": a._episode}
    assert state["episode"] == 1
    expected = _trip(a)
    # another seed without the state: another episode; with it: the same, to the bit
    assert not np.array_equal(_trip(SafeCartPole(seed=7, **kwargs)), expected)
    b = SafeCartPole(seed=7, **kwargs)
    b.set_random_state(state)
    assert np.array_equal(_trip(b), expected)
    assert b.random_state() == a.random_state()
    # the dict is a snapshot: ``a`` moved on, and it still replays the same episode
    c = SafeCartPole(seed=3, **kwargs)
    c.set_random_state(state)
    assert np.array_equal(_trip(c), expected)


def test_set_random_state_takes_a_partial_state_and_names_bad_ones():
    a = SafeCartPole(seed=0, reset_mode="unsafe")
    b = SafeCartPole(seed=0, reset_mode="unsafe")
    b.set_random_state({"episode": 3})  # the unsafe starts cycle with the episode counter
    assert np.allclose(b.reset()["state"], UNSAFE_INITIAL_CONDITIONS[4])
    generator = a.random_state()["bit_generator"]
    a.set_random_state({"bit_generator": generator})  # the episode counter stays
    assert a.random_state()["episode"] == -1
    with pytest.raises(ValueError, match="unknown random-state keys"):
        a.set_random_state({"episode": 0, "seed": 1})
    with pytest.raises(ValueError, match="episode must be an integer >= -1"):
        a.set_random_state({"episode": -2})
    with pytest.raises(TypeError, match="dict from random_state"):
        a.set_random_state([("episode", 0)])
