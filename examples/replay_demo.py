"""CogRun's four pieces on gymnasium's InvertedPendulum-v5, top to bottom.

An untrained DDPG actor (the paper's MLP) drives the cart, blended with the experience of the
Rational-Agent (BlendedActor); the SafetyCoordinator hands control to an LQR Rational-Agent
whenever the pole leaves the safety set |θ| <= 0.05 rad and back when it returns. Every
transition carries ("next", "rational"), so a DualReplayBuffer routes it to the learning buffer
B_L or the rational buffer B_R, and a CognitiveSampler in each retrieves the top-K instances by
similarity + frequency + recency (eq. 5) against the newest transition. Stock TorchRL does
the rest: a Collector gathers the data and DDPGLoss learns from the cognitive batches.

The MuJoCo robots of the paper and the full runtime-learning loop come with later issues.

    python examples/replay_demo.py --frames 3000
"""

from __future__ import annotations

import argparse
import logging
import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.transforms import RenameTransform
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from cogrun.envs import SafetyCoordinator
from cogrun.modules import BlendedActor, LQRPolicy, make_ddpg_actor_critic
from cogrun.replay import CognitiveSampler, DualReplayBuffer
from cogrun.safety import SafetySet, safety_envelope

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--frames", type=int, default=3000, help="environment steps to collect")
parser.add_argument("--frames-per-batch", type=int, default=500)
parser.add_argument("--batches", type=int, default=3, help="cognitive batches to print")
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--safe-angle", type=float, default=0.05, help="safety set |θ| <= this")


def main(argv: list[str] | None = None) -> DualReplayBuffer:
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # no storage-allocation chatter

    # 1. The safety set on the pole angle, its envelope (η), and the Rational-Agent.
    #    obs = [cart x, pole angle θ, cart velocity, pole angular velocity]
    S = SafetySet([[0.0, 1.0, 0.0, 0.0]], [-args.safe_angle], [args.safe_angle],
                  names=["theta"])
    envelope = safety_envelope(S)  # P on θ; the free directions get P = 0
    teacher = LQRPolicy([[0.5, 20.0, 0.5, 3.0]], low=-3.0, high=3.0)

    # 2. The environment: the state and the safety state are the observation here.
    env = TransformedEnv(GymEnv("InvertedPendulum-v5"), DoubleToFloat())
    env.append_transform(RenameTransform(["observation"], ["state"], create_copy=True))
    env.append_transform(RenameTransform(["observation"], ["safety_state"], create_copy=True))
    env.append_transform(SafetyCoordinator(teacher, S, trigger="set", activation_weight=1.0))
    env.set_seed(args.seed)

    # 3. The two dedicated buffers, each with its own cognitive sampler (F = 10, c = 1, λ = 0.5).
    rb = DualReplayBuffer(
        capacity=100_000, k_learning=48, k_rational=16,
        sampler=lambda: CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5),
    )

    # 4. The learning agent: the paper's DDPG networks, blended with the rational experience,
    #    plus exploration noise. DDPGLoss trains the pure actor.
    actor, critic = make_ddpg_actor_critic(env.observation_spec, env.action_spec)
    policy = TensorDictSequential(
        BlendedActor(actor, memory=rb, envelope=envelope, k=16, action_spec=env.action_spec),
        AdditiveGaussianModule(spec=env.action_spec, sigma_init=1.0, sigma_end=1.0),
    )
    loss = DDPGLoss(actor_network=actor, value_network=critic)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    updater = SoftUpdate(loss, eps=0.995)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-4)

    # 5. Collect with a stock TorchRL collector; learn from one cognitive batch per data batch.
    collector = Collector(env, policy, frames_per_batch=args.frames_per_batch,
                          total_frames=args.frames, auto_register_policy_transforms=True)
    start = time.perf_counter()
    printed = 0
    for data in collector:
        rb.extend(data)
        batch = rb.sample()
        out = loss(batch)
        optim.zero_grad()
        (out["loss_actor"] + out["loss_value"]).backward()
        optim.step()
        updater.step()
        if printed < args.batches:
            printed += 1
            src = batch["source"]
            share = float(data["next", "rational"].float().mean())
            print(f"\nbatch {printed}: {batch.shape[0]} items "
                  f"({int((src == 0).sum())} learning + {int((src == 1).sum())} rational); "
                  f"rational share of this data {share:.0%}, mean η "
                  f"{float(data['eta'].mean()):.2f}, loss_value "
                  f"{float(out['loss_value'].detach()):.3f}")
            for name, s in (("learning", 0), ("rational", 1)):
                part = batch[src == s]
                if part.shape[0] == 0:
                    continue
                top = ", ".join(
                    f"#{int(i)} rank {r:.3f} (S {si:.3f} + F+R {a:.3f})"
                    for i, r, si, a in zip(part["index"][:3], part["rank"][:3].tolist(),
                                           part["similarity"][:3].tolist(),
                                           part["activation"][:3].tolist(), strict=True)
                )
                print(f"  top {name}: {top}")
    collector.shutdown()
    elapsed = time.perf_counter() - start
    stored = rb.rational.storage.get(slice(0, len(rb.rational))) if len(rb.rational) else None
    print(f"\n{args.frames} steps in {elapsed:.1f} s: B_L {len(rb.learning)} transitions, "
          f"B_R {len(rb.rational)} (rational share {len(rb.rational) / len(rb):.1%})")
    if stored is not None:
        outside = float((stored["observation"][:, 1].abs() > args.safe_angle).float().mean())
        print(f"every B_R transition started outside the safety set: {outside:.0%}; the stored "
              f"action is the one applied (the actor's proposal kept as action_learning)")
    env.close()
    return rb


if __name__ == "__main__":
    main()
