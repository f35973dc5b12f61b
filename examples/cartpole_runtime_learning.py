"""Runtime learning on Real-DRL's cart-pole, top to bottom: CogRun's four pieces, stock TorchRL.

The cart-pole (MuJoCo, 30 Hz learning, 300 Hz fast loop) faces unknown unknowns: a friction
shift drawn per episode, actuator noise and a Beta-difference disturbance on the learning
action. Each episode starts from one of the fixed unsafe initial conditions. The
SafetyCoordinator hands control to the PHY-teacher (the envelope's robust gain, patch centre set
at hand-over) at every fast step outside the switching set; the DDPG actor is blended with the
teacher's experience by η(s); the dual buffers rank experience cognitively; a stock TorchRL
``Collector`` gathers the data and stock ``DDPGLoss`` learns, one update per frame collected.
`cogrun train --env cartpole` runs the same composition with checkpoints and recordings.

    python examples/cartpole_runtime_learning.py --episodes 5
"""

from __future__ import annotations

import argparse
import logging

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from cogrun.envs import SafeCartPole, SafetyCoordinator
from cogrun.envs.cartpole import Unknowns
from cogrun.modules import BlendedActor, make_ddpg_actor_critic
from cogrun.replay import CognitiveSampler, DualReplayBuffer

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--episodes", type=int, default=5)
parser.add_argument("--steps", type=int, default=300, help="learning steps per episode (30 Hz)")
parser.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
parser.add_argument("--batch", type=int, default=256)
parser.add_argument("--warmup", type=int, default=256)
parser.add_argument("--frames-per-batch", type=int, default=30, help="collected per update round")
parser.add_argument("--seed", type=int, default=0)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    logging.getLogger("torchrl").setLevel(logging.WARNING)

    # 1. The robot and its unknown unknowns, from the fixed unsafe initial conditions, guarded
    #    by the coordinator: the PHY-teacher acts at every fast step outside the switching set.
    base = SafeCartPole(max_steps=args.steps, reset_mode="unsafe", seed=args.seed,
                        unknowns=Unknowns(friction_shift=(10.0, 40.0), actuator_noise=1.0,
                                          disturbance=5.0))
    env = TransformedEnv(base, SafetyCoordinator(base.rational_agent("phy"),
                                                 base.switching_set()))

    # 2. The two dedicated buffers, a cognitive sampler in each (F = 10, c = 1, λ = 0.5).
    rb = DualReplayBuffer(capacity=100_000, k_learning=args.batch * 3 // 4,
                          k_rational=args.batch // 4,
                          sampler=lambda: CognitiveSampler(num_families=10, family_criterion=1.0,
                                                           decay=0.5))

    # 3. The Learning-Agent: the paper's DDPG networks; the collection policy blends the actor
    #    with the teacher's experience (η from the envelope P) and explores.
    actor, critic = make_ddpg_actor_critic(env.observation_spec, env.action_spec,
                                           hidden=args.hidden)
    half_range = (env.action_spec.space.high - env.action_spec.space.low) / 2
    policy = TensorDictSequential(
        BlendedActor(actor, memory=rb, envelope=base.envelope, k=8,
                     action_spec=env.action_spec),
        AdditiveGaussianModule(spec=env.action_spec, sigma_init=1.0, sigma_end=1.0,
                               std=(0.1 * half_range).tolist()),
    )

    # 4. Stock TorchRL learning: DDPGLoss on the pure actor, TD(0), target networks, Adam.
    loss = DDPGLoss(actor_network=actor, value_network=critic)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    targets = SoftUpdate(loss, tau=0.005)
    optim = torch.optim.Adam([
        {"params": list(loss.actor_network_params.values(True, True)), "lr": 1e-4},
        {"params": list(loss.value_network_params.values(True, True)), "lr": 1e-3},
    ])

    # 5. The life: a stock Collector steps the guarded env; every frame is stored (routed by
    #    ("next", "rational")) and followed by one update once the warm-up is stored.
    collector = Collector(env, policy, frames_per_batch=args.frames_per_batch,
                          total_frames=-1, auto_register_policy_transforms=True)
    episodes: list[dict] = []
    current = {"return": 0.0, "rational": 0.0, "steps": 0, "max_theta": 0.0, "max_x": 0.0}
    for data in collector:
        rb.extend(data)
        for _ in range(data.numel()):
            if len(rb) >= args.warmup:
                out = loss(rb.sample())
                optim.zero_grad()
                (out["loss_actor"] + out["loss_value"]).backward()
                optim.step()
                targets.step()
        for t in range(data.numel()):  # per-episode bookkeeping from the collected frames
            nxt = data[t]["next"]
            current["return"] += float(nxt["reward"])
            current["rational"] += float(nxt["rational_fraction"])
            current["steps"] += 1
            current["max_x"] = max(current["max_x"], abs(float(nxt["state"][0])))
            current["max_theta"] = max(current["max_theta"], abs(float(nxt["state"][2])))
            if bool(nxt["done"]):
                current["failure"] = bool(nxt["failure"])
                current["rational"] /= current["steps"]
                episodes.append(current)
                print(f"episode {len(episodes)}: {current['steps']} steps, return "
                      f"{current['return']:.1f}, PHY-teacher {100 * current['rational']:.0f}% "
                      f"of fast steps, failure {int(current['failure'])}, max |x| "
                      f"{current['max_x']:.2f} m, max |θ| {current['max_theta']:.2f} rad",
                      flush=True)
                current = {"return": 0.0, "rational": 0.0, "steps": 0, "max_theta": 0.0,
                           "max_x": 0.0}
        if len(episodes) >= args.episodes:
            break
    collector.shutdown()
    print(f"{len(episodes)} episodes: {sum(e['failure'] for e in episodes)} failures; B_L "
          f"{len(rb.learning)} / B_R {len(rb.rational)} transitions")
    return episodes


if __name__ == "__main__":
    main()
