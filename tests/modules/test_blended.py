"""BlendedActor against closed forms: η = 0, η = 1, the softmax weights, clipping, exploration."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate

from cogrun.modules import BlendedActor, blend, experience_action, make_ddpg_actor_critic
from cogrun.replay import CognitiveSampler, DualReplayBuffer
from cogrun.safety import SafetySet, safety_envelope

SPEC = Bounded(low=-2.0, high=2.0, shape=(1,))
ENVELOPE = safety_envelope(SafetySet(torch.eye(2), [-1.0, -1.0], [1.0, 1.0]))  # energy = ‖y‖²


def constant_actor(value: float):
    return TensorDictModule(lambda o: torch.full((*o.shape[:-1], 1), value),
                            in_keys=["observation"], out_keys=["action"])


def filled_buffer(n: int = 200, seed: int = 0) -> DualReplayBuffer:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    rb = DualReplayBuffer(capacity=1000, k_learning=8, k_rational=8,
                          sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    rb.extend(TensorDict({
        "observation": obs,
        "action": torch.rand(n, 1, generator=g) * 4 - 2,
        "next": {"observation": obs + 0.1, "reward": torch.randn(n, 1, generator=g),
                 "rational": (torch.arange(n) % 2 == 0).reshape(n, 1)},
    }, [n]))
    return rb


def query(y) -> TensorDict:
    return TensorDict({"observation": torch.zeros(3),
                       "safety_state": torch.as_tensor(y, dtype=torch.float32)}, [])


def test_pure_functions():
    ranks = torch.tensor([1.0, 2.0, 0.5])
    actions = torch.tensor([[1.0], [-1.0], [0.5]])
    w = [math.exp(r) for r in ranks.tolist()]
    want = sum(wi * a for wi, a in zip(w, [1.0, -1.0, 0.5], strict=True)) / sum(w)
    assert experience_action(ranks, actions).item() == pytest.approx(want, rel=1e-6)
    assert blend(torch.tensor([[1.0]]), torch.tensor([[3.0]]), torch.tensor([0.5])).item() == 2.0


def test_eta_zero_gives_the_actor_and_eta_one_the_experience():
    rb = filled_buffer()
    policy = BlendedActor(constant_actor(0.7), memory=rb, envelope=ENVELOPE, k=16)
    at_centre = policy(query([0.0, 0.0]))
    assert float(at_centre["eta"]) == 0.0
    assert float(at_centre["action"]) == pytest.approx(0.7)
    far = policy(query([3.0, 0.0]))  # energy 9, clamped to 1
    assert float(far["eta"]) == 1.0
    assert float(far["action"]) == pytest.approx(float(far["action_experience"]))
    # the experience action is the softmax-of-rank average of the top-16 rational instances
    rb.rational.sampler.set_query(rb.latest)
    top = rb.rational.sample(16)
    weights = torch.softmax(top["rank"].double(), 0)
    want = float((weights * top["action"].double().reshape(-1)).sum())
    assert float(far["action_experience"]) == pytest.approx(want, rel=1e-5)
    half = policy(query([math.sqrt(0.5), 0.0]))  # energy 0.5
    assert float(half["eta"]) == pytest.approx(0.5, rel=1e-5)
    assert float(half["action"]) == pytest.approx(0.5 * 0.7 + 0.5 * want, rel=1e-5)


def test_experience_is_ranked_against_the_buffers_query():
    # an evaluation stores nothing: it sets the newest transition as the query instead, and the
    # experience action follows it (never a stale ranking against the last stored transition)
    rb = filled_buffer()
    policy = BlendedActor(constant_actor(0.0), memory=rb, envelope=ENVELOPE, k=4)
    stored = rb.rational.storage.get(slice(0, len(rb.rational)))
    far = query([3.0, 0.0])
    seen = set()
    for i in (0, 10, 20):
        instance = stored[i].clone()
        rb.set_query(instance)
        assert rb.query is not None and torch.equal(rb.query["observation"],
                                                    instance["observation"])
        a = float(policy(far.clone())["action_experience"])
        rb.rational.sampler.set_query(instance)
        top = rb.rational.sample(4)
        want = float((torch.softmax(top["rank"].double(), 0) *
                      top["action"].double().reshape(-1)).sum())
        assert a == pytest.approx(want, rel=1e-5)
        assert i in top["index"].tolist()  # the instance itself is the most similar
        seen.add(round(a, 6))
    assert len(seen) == 3
    rb.set_query(None)
    assert rb.query is rb.latest


def test_empty_rational_memory_means_eta_zero():
    rb = DualReplayBuffer(capacity=10, k_learning=2, k_rational=2,
                          sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    td = BlendedActor(constant_actor(0.3), memory=rb, envelope=ENVELOPE)(query([5.0, 5.0]))
    assert float(td["eta"]) == 0.0 and float(td["action"]) == pytest.approx(0.3)


def test_clipped_to_the_spec_and_composes_with_exploration():
    rb = filled_buffer()
    policy = BlendedActor(constant_actor(5.0), memory=rb, envelope=ENVELOPE, action_spec=SPEC)
    assert float(policy(query([0.0, 0.0]))["action"]) == 2.0
    torch.manual_seed(0)
    explore = TensorDictSequential(policy, AdditiveGaussianModule(spec=SPEC, sigma_init=0.5,
                                                                  sigma_end=0.5))
    actions = torch.stack([explore(query([0.5, 0.0]))["action"] for _ in range(50)])
    assert float(actions.std()) > 0 and bool((actions.abs() <= 2.0).all())


def test_ddpg_loss_trains_the_pure_actor_inside():
    from torchrl.data import Composite, Unbounded

    actor, critic = make_ddpg_actor_critic(Composite(observation=Unbounded(shape=(3,))), SPEC,
                                           hidden=(16,))
    rb = filled_buffer()
    policy = BlendedActor(actor, memory=rb, envelope=ENVELOPE, action_spec=SPEC)
    loss = DDPGLoss(actor_network=policy.actor, value_network=critic)
    SoftUpdate(loss, eps=0.99)
    batch = rb.sample()
    batch["next", "done"] = torch.zeros(batch.shape[0], 1, dtype=torch.bool)
    batch["next", "terminated"] = torch.zeros(batch.shape[0], 1, dtype=torch.bool)
    out = loss(batch)
    out["loss_actor"].backward()
    assert all(p.grad is not None for p in policy.actor.parameters())
    td = policy(query([0.9, 0.0]))
    assert set(policy.out_keys) <= set(td.keys())


def test_bad_arguments():
    with pytest.raises(ValueError, match="k must be"):
        BlendedActor(constant_actor(0.0), memory=filled_buffer(), envelope=ENVELOPE, k=0)
    with pytest.raises(TypeError, match="memory"):
        BlendedActor(constant_actor(0.0), memory=[], envelope=ENVELOPE)
    with pytest.raises(KeyError, match="safety state"):
        BlendedActor(constant_actor(0.0), memory=filled_buffer(), envelope=ENVELOPE)(
            TensorDict({"observation": torch.zeros(3)}, []))


def experience_of(rb: DualReplayBuffer, instance, k: int) -> float:
    """The experience action for one query, computed from a bare draw (eq. 11)."""
    rb.rational.sampler.set_query(instance)
    top = rb.rational.sample(k)
    weights = torch.softmax(top["rank"].double(), 0)
    return float((weights * top["action"].double().reshape(-1)).sum())


def test_a_batch_of_envs_gets_one_experience_action_per_env():
    rb = filled_buffer()
    policy = BlendedActor(constant_actor(0.7), memory=rb, envelope=ENVELOPE, k=16)
    stored = rb.rational.storage.get(slice(0, len(rb.rational)))
    queries = stored[torch.tensor([3, 40, 77])].clone()  # each env's newest transition
    y = torch.tensor([[3.0, 0.0], [0.0, 0.0], [math.sqrt(0.5), 0.0]])  # η = 1, 0, 0.5
    batch = TensorDict({"observation": torch.zeros(3, 3), "safety_state": y}, [3])
    policy.set_query(queries)
    out = policy(batch)
    assert out["action_experience"].shape == (3, 1) and out["eta"].shape == (3, 1)
    assert out["eta"].reshape(-1).tolist() == pytest.approx([1.0, 0.0, 0.5], rel=1e-5)
    rows = out["action_experience"].reshape(-1).tolist()
    assert len({round(r, 6) for r in rows}) == 3  # not one robot's experience broadcast
    # the rational sampler ranks against the memory's query again afterwards
    after = rb.rational.sample(16)["index"]
    rb.rational.sampler.set_query(rb.query)
    assert torch.equal(after, rb.rational.sample(16)["index"])
    single = BlendedActor(constant_actor(0.7), memory=rb, envelope=ENVELOPE, k=16)
    for i in range(3):
        # row i is, to the bit, what one robot ranked against env i's query gets, whether
        # the query is the memory's (today's one-robot path) or the actor's own
        rb.set_query(queries[i])
        alone = single(batch[i].clone())
        rb.set_query(None)
        assert torch.equal(alone["action_experience"], out["action_experience"][i])
        single.set_query(queries[i])
        assert torch.equal(single(batch[i].clone())["action_experience"],
                           out["action_experience"][i])
        single.set_query(None)
        assert rows[i] == pytest.approx(experience_of(rb, queries[i], 16), rel=1e-5)
        eta = float(out["eta"][i])
        assert float(out["action"][i]) == pytest.approx((1 - eta) * 0.7 + eta * rows[i],
                                                        rel=1e-5)
    # a [2, 2] batch: the same rows, in the batch's order
    grid = stored[torch.tensor([3, 40, 77, 5])].clone()
    policy.set_query(grid.reshape(2, 2))
    two = policy(TensorDict({"observation": torch.zeros(2, 2, 3),
                             "safety_state": torch.full((2, 2, 2), 3.0)}, [2, 2]))
    policy.set_query(grid)
    flat = policy(TensorDict({"observation": torch.zeros(4, 3),
                              "safety_state": torch.full((4, 2), 3.0)}, [4]))
    assert torch.equal(two["action_experience"].reshape(4, 1), flat["action_experience"])
    assert torch.equal(flat["action_experience"][:3], out["action_experience"])


def test_a_batch_needs_one_query_per_env():
    rb = filled_buffer()
    policy = BlendedActor(constant_actor(0.0), memory=rb, envelope=ENVELOPE, k=4)
    batch = TensorDict({"observation": torch.zeros(2, 3), "safety_state": torch.ones(2, 2)}, [2])
    empty = DualReplayBuffer(capacity=10, k_learning=2, k_rational=2,
                             sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    first = BlendedActor(constant_actor(0.3), memory=empty, envelope=ENVELOPE)(batch.clone())
    assert first["eta"].reshape(-1).tolist() == [0.0, 0.0]  # a life's first step: no query yet
    with pytest.raises(ValueError, match="batch of 2 envs"):
        policy(batch.clone())
    stored = rb.rational.storage.get(slice(0, 3))
    policy.set_query(stored)
    with pytest.raises(ValueError, match=r"queries for batch size \[3\]"):
        policy(batch.clone())
    bad = stored[:2].clone()
    bad["observation"][1, 0] = float("nan")
    policy.set_query(bad)
    with pytest.raises(ValueError, match="query of env 1"):
        policy(batch.clone())
    with pytest.raises(TypeError, match="TensorDict"):
        policy.set_query({"observation": torch.zeros(3)})
    with pytest.raises(ValueError, match="one query instance"):
        policy.experience(stored[:2])
    policy.set_query(stored[:1])  # one robot: [1] queries for a [] input
    assert policy.query is not None and policy.query.batch_size == (1,)
    assert float(policy(query([3.0, 0.0]))["action_experience"]) == pytest.approx(
        experience_of(rb, stored[0], 4), rel=1e-5)
    policy.set_query(None)
    assert policy.query is rb.query


def test_a_serial_env_of_cart_poles_blends_each_robot_with_its_own_experience():
    from torchrl.envs import SerialEnv, TransformedEnv
    from torchrl.envs.utils import step_mdp

    from cogrun.envs import SafetyCoordinator
    from cogrun.envs.cartpole import SafeCartPole

    base = SafeCartPole(max_steps=50)
    env = TransformedEnv(SerialEnv(2, lambda: SafeCartPole(max_steps=50)),
                         SafetyCoordinator(base.rational_agent(), base.switching_set()))
    env.set_seed(0)
    rational = DualReplayBuffer(capacity=1000, k_learning=4, k_rational=4,
                                sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    actor = TensorDictModule(lambda o: 0.5 * o[..., :1], in_keys=["observation"],
                             out_keys=["action"])
    policy = BlendedActor(actor, memory=rational, envelope=base.envelope, k=8)
    single = BlendedActor(actor, memory=rational, envelope=base.envelope, k=8)
    td = env.reset()
    seen = 0
    for step in range(12):
        td = policy(td)
        if step >= 4:  # B_R has instances: each row is that robot's own blend
            for i in range(2):
                single.set_query(policy.query[i])
                alone = single(td[i].exclude(*policy.out_keys))
                assert torch.equal(alone["action_experience"], td["action_experience"][i])
                assert torch.allclose(alone["action"], td["action"][i], rtol=1e-6, atol=1e-7)
            seen += int(not torch.equal(td["action_experience"][0], td["action_experience"][1]))
        td = env.step(td)
        data = td.exclude("collector")
        data["next", "rational"] = torch.ones(2, 1, dtype=torch.bool)  # every step in B_R
        rational.extend(data)
        policy.set_query(data)  # each robot's newest transition
        td = step_mdp(td)
        if bool(td["done"].any()):
            td = env.reset(td)
    assert seen > 0 and len(rational.rational) == 24


def test_each_query_and_its_draw_hold_the_memorys_lock():
    """A learner thread's draw (it takes ``DualReplayBuffer.lock``) can never fall between an
    env's query and the draw ranked against it: at every ``set_query`` and every draw of the
    rational sampler, another thread cannot take the lock."""
    import threading

    rb = filled_buffer()
    policy = BlendedActor(constant_actor(0.7), memory=rb, envelope=ENVELOPE, k=8)
    sampler = rb.rational.sampler
    free: list[bool] = []

    def lock_is_free() -> bool:
        got: list[bool] = []

        def attempt():
            taken = rb.lock.acquire(blocking=False)
            got.append(taken)
            if taken:
                rb.lock.release()

        thread = threading.Thread(target=attempt)
        thread.start()
        thread.join()
        return got[0]

    set_query, sample = sampler.set_query, sampler.sample

    def watched_set_query(instance):
        free.append(lock_is_free())
        return set_query(instance)

    def watched_sample(storage, batch_size):
        free.append(lock_is_free())
        return sample(storage, batch_size)

    sampler.set_query, sampler.sample = watched_set_query, watched_sample
    stored = rb.rational.storage.get(slice(0, len(rb.rational)))
    policy.set_query(stored[torch.tensor([3, 40])].clone())
    policy(TensorDict({"observation": torch.zeros(2, 3),
                       "safety_state": torch.full((2, 2), 3.0)}, [2]))
    policy.set_query(None)
    policy(query([3.0, 0.0]))  # one robot, the memory's query
    assert len(free) >= 6 and not any(free)
    assert lock_is_free()  # and it is let go


def test_renamed_keys_carry_what_the_default_keys_carry():
    """The actor writing ``u``, the safety state under ``("robot", "y")``, the outputs nested:
    every renamed key holds its default's value, and no default key is written."""
    rb = filled_buffer()
    plain = BlendedActor(constant_actor(0.7), memory=rb, envelope=ENVELOPE, k=16)
    actor = TensorDictModule(lambda o: torch.full((*o.shape[:-1], 1), 0.7),
                             in_keys=["observation"], out_keys=["u"])
    names = {"safety_state": ("robot", "y"), "action": "u", "action_actor": ("blend", "actor"),
             "action_experience": ("blend", "experience"), "eta": ("blend", "eta")}
    moved = BlendedActor(actor, memory=rb, envelope=ENVELOPE, k=16).set_keys(**names)
    assert moved.in_keys == ["observation", ("robot", "y")]
    assert moved.out_keys == ["u", ("blend", "actor"), ("blend", "experience"), ("blend", "eta")]
    for y in ([0.0, 0.0], [math.sqrt(0.5), 0.0], [3.0, 0.0]):
        a = plain(query(y))
        b = moved(TensorDict({"observation": torch.zeros(3),
                              "robot": {"y": torch.as_tensor(y, dtype=torch.float32)}}, []))
        for name, key in names.items():
            if name != "safety_state":
                assert torch.equal(a[name], b[key]), name
        assert not {"action", "eta", "action_actor", "action_experience"} & set(b.keys())


def test_set_keys_names_what_is_wrong():
    policy = BlendedActor(constant_actor(0.0), memory=filled_buffer(), envelope=ENVELOPE)
    with pytest.raises(ValueError, match="has no key 'etta'; its keys"):
        policy.set_keys(etta="e")
    with pytest.raises(ValueError, match=r"keys must differ, got \['action'\] more than once"):
        policy.set_keys(eta="action")
    policy.set_keys(action="u")  # the actor writes "action": named at the first call
    with pytest.raises(KeyError, match=r"actor wrote no 'u' \(its out_keys: \['action'\]"):
        policy(query([0.0, 0.0]))
