"""The paper's DDPG networks under stock TorchRL DDPGLoss, fed by a DualReplayBuffer."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from cogrun.modules.networks import PAPER_HIDDEN, make_ddpg_actor_critic
from cogrun.replay import CognitiveSampler, DualReplayBuffer


def transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 4, generator=g)
    flags = torch.rand(n, 1, generator=g) < 0.3
    return TensorDict({
        "observation": obs,
        "action": torch.rand(n, 1, generator=g) * 6 - 3,
        "next": {
            "observation": obs + 0.05 * torch.randn(n, 4, generator=g),
            "reward": -obs.square().sum(-1, keepdim=True),
            "done": torch.zeros(n, 1, dtype=torch.bool),
            "terminated": torch.zeros(n, 1, dtype=torch.bool),
            "rational": flags,
        },
    }, [n])


def test_paper_architecture():
    obs = Composite(observation=Unbounded(shape=(4,)))
    act = Bounded(low=-3.0, high=3.0, shape=(1,))
    actor, critic = make_ddpg_actor_critic(obs, act)
    linear = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linear] == [*PAPER_HIDDEN, 1]
    linear = [m for m in critic.modules() if isinstance(m, torch.nn.Linear)]
    assert linear[0].in_features == 5 and [m.out_features for m in linear] == [*PAPER_HIDDEN, 1]


def test_ddpg_update_on_a_dual_buffer_batch_trains_the_pure_actor():
    torch.manual_seed(0)
    obs = Composite(observation=Unbounded(shape=(4,)))
    act = Bounded(low=-3.0, high=3.0, shape=(1,))
    actor, critic = make_ddpg_actor_critic(obs, act, hidden=(64, 64))
    loss = DDPGLoss(actor_network=actor, value_network=critic, delay_actor=True,
                    delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    updater = SoftUpdate(loss, eps=0.995)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    rb = DualReplayBuffer(capacity=1000, k_learning=48, k_rational=16,
                          sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    rb.extend(transitions(500))
    before = [p.detach().clone() for p in actor.parameters()]
    target_before = [p.detach().clone() for p in loss.target_value_network_params.values(
        True, True)]
    losses = []
    for _ in range(30):
        batch = rb.sample()
        assert batch["source"].tolist() == [0] * 48 + [1] * 16
        out = loss(batch)
        total = out["loss_actor"] + out["loss_value"]
        optim.zero_grad()
        total.backward()
        optim.step()
        updater.step()
        losses.append(float(out["loss_value"].detach()))
    assert all(torch.isfinite(torch.tensor(losses)))
    assert any(not torch.equal(a, b) for a, b in zip(before, actor.parameters(), strict=True))
    after = list(loss.target_value_network_params.values(True, True))
    assert any(not torch.equal(a, b) for a, b in zip(target_before, after, strict=True))
    assert losses[-1] < losses[0]  # the critic fits the rewards of the batches it sees
