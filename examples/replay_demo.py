"""Cognitive replay on gymnasium's InvertedPendulum-v5, top to bottom.

A random "learning" policy drives the cart; a toy safety rule (|pole angle| <= 0.03 rad) hands
control to a PD "rational" controller whenever the pole leaves the safe band, exactly the switch
of the paper's Coordinator (eq. terminalaction). Every transition carries the boolean
("next", "rational"), so a DualReplayBuffer routes it to the learning buffer B_L or the
rational buffer B_R, and a CognitiveSampler in each retrieves the top-K instances by
similarity + frequency + recency (eq. rank) against the newest transition.

Later issues replace the toy rule and PD controller by SafetyCoordinator and LQR/PHY-teacher.

    python examples/replay_demo.py --steps 3000
"""

from __future__ import annotations

import argparse
import logging
import time

import torch
from tensordict import TensorDict
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from cogrun.replay import CognitiveSampler, DualReplayBuffer

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--steps", type=int, default=3000, help="environment steps to collect")
parser.add_argument("--batches", type=int, default=3, help="cognitive batches to print")
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--safe-angle", type=float, default=0.03, help="toy safety set |θ| <= this")


def main(argv: list[str] | None = None) -> DualReplayBuffer:
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # no storage-allocation chatter

    # 1. The environment: MuJoCo's inverted pendulum through TorchRL (observations as float32).
    env = TransformedEnv(GymEnv("InvertedPendulum-v5"), DoubleToFloat())
    env.set_seed(args.seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high

    # 2. The policy: random learning action, PD rational action, switched by the toy safety rule.
    #    obs = [cart x, pole angle θ, cart velocity, pole angular velocity]
    gains = torch.tensor([0.5, 20.0, 0.5, 3.0])

    def policy(td: TensorDict) -> TensorDict:
        obs = td["observation"]
        a_learning = low + (high - low) * torch.rand_like(low)
        a_rational = (obs * gains).sum(-1, keepdim=True).clamp(low, high)
        unsafe = obs[..., 1:2].abs() > args.safe_angle
        td["action"] = torch.where(unsafe, a_rational, a_learning)
        td["rational"] = unsafe
        return td

    # 3. Collect: the flag describes the step just taken, so it goes under "next" like a reward.
    start = time.perf_counter()
    rollout = env.rollout(args.steps, policy, break_when_any_done=False)
    rollout["next", "rational"] = rollout["rational"]
    collect_s = time.perf_counter() - start

    # 4. The two dedicated buffers, each with its own cognitive sampler (F = 10, c = 1, λ = 0.5).
    rb = DualReplayBuffer(
        capacity=100_000,
        k_learning=48,
        k_rational=16,
        sampler=lambda: CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5),
    )
    rb.extend(rollout)
    episodes = int(rollout["next", "done"].sum())
    print(f"collected {args.steps} steps ({episodes} episodes ended) in {collect_s:.1f} s")
    print(f"learning buffer B_L: {len(rb.learning)} transitions, "
          f"rational buffer B_R: {len(rb.rational)} transitions "
          f"(rational share {len(rb.rational) / len(rb):.1%})")

    # 5. Cognitive batches: K_L from B_L then K_R from B_R, ranked against the newest transition.
    for b in range(args.batches):
        if b:  # the robot moves on: new experience changes the query and the recency terms
            more = env.rollout(50, policy, break_when_any_done=False)
            more["next", "rational"] = more["rational"]
            rb.extend(more)
        start = time.perf_counter()
        batch = rb.sample()
        ms = 1e3 * (time.perf_counter() - start)
        src = batch["source"]
        print(f"\nbatch {b}: {batch.shape[0]} items "
              f"({int((src == 0).sum())} learning + {int((src == 1).sum())} rational), "
              f"sampled in {ms:.1f} ms")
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
    env.close()
    return rb


if __name__ == "__main__":
    main()
