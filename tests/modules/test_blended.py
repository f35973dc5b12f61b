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
