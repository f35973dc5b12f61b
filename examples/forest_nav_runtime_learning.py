"""Runtime learning in an unknown forest, top to bottom: CogRun's four pieces on stock TorchRL.

An off-road vehicle (or the quadruped) learns to drive from home to a goal 30 m away during its
trips. The SafetyCoordinator hands control to the CBF navigator whenever the safety set
(d_min >= 0.55 m, |pitch rate|, |roll rate| <= 1 rad/s) is left, at every 200 Hz fast step; the
Learning-Agent is the paper's DDPG actor, blended with the navigator's experience by η(s); the
dual buffers rank their experience cognitively; stock DDPGLoss learns. `cogrun train` runs the
same composition (cogrun.runtime.RuntimeLife) with checkpoints and recordings.

    python examples/forest_nav_runtime_learning.py --trips 3 --steps 600
"""

from __future__ import annotations

import argparse
import logging

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from cogrun.envs import ForestNav, SafetyCoordinator
from cogrun.envs.forest import WorldDraw
from cogrun.modules import BlendedActor, make_ddpg_actor_critic
from cogrun.replay import CognitiveSampler, DualReplayBuffer

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--robot", default="vehicle", choices=["vehicle", "quadruped"])
parser.add_argument("--world", default="stones", choices=["stones", "leaves", "rocky_path"])
parser.add_argument("--trips", type=int, default=3)
parser.add_argument("--steps", type=int, default=600, help="learning steps per trip (20 Hz)")
parser.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
parser.add_argument("--batch", type=int, default=256)
parser.add_argument("--warmup", type=int, default=256)
parser.add_argument("--seed", type=int, default=0)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    logging.getLogger("torchrl").setLevel(logging.WARNING)

    # 1. The robot in its forest (one world for the whole life), guarded by the coordinator:
    #    the CBF navigator reads the robot's own rangefinder, the rational-activation reward
    #    term gets the paper's weight ξ₄.
    base = ForestNav(robot=args.robot, world=args.world, max_steps=args.steps, seed=args.seed,
                     draw=WorldDraw(per_episode=False))
    env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set,
                                                 activation_weight=base.activation_weight))

    # 2. The two dedicated buffers, a cognitive sampler in each (F = 10, c = 1, λ = 0.5).
    rb = DualReplayBuffer(capacity=100_000, k_learning=args.batch * 3 // 4,
                          k_rational=args.batch // 4,
                          sampler=lambda: CognitiveSampler(num_families=10, family_criterion=1.0,
                                                           decay=0.5))

    # 3. The Learning-Agent: the paper's DDPG networks; the collection policy blends the actor
    #    with the rational experience (η from the safety set's envelope) and explores.
    actor, critic = make_ddpg_actor_critic(env.observation_spec, env.action_spec,
                                           hidden=args.hidden)
    half_range = (env.action_spec.space.high - env.action_spec.space.low) / 2
    policy = TensorDictSequential(
        BlendedActor(actor, memory=rb, envelope=base.blending_envelope(), k=8,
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

    # 5. The life: trips of acting, storing (routed by ("next", "rational")) and learning.
    trips = []
    for trip in range(1, args.trips + 1):
        td = env.reset()
        ret, rational = 0.0, 0.0
        for _ in range(args.steps):
            with torch.no_grad():
                td = policy(td)
            td = env.step(td)
            rb.extend(td.unsqueeze(0))
            ret += float(td["next", "reward"])
            rational += float(td["next", "rational_fraction"])
            if len(rb) >= args.warmup:
                out = loss(rb.sample())
                optim.zero_grad()
                (out["loss_actor"] + out["loss_value"]).backward()
                optim.step()
                targets.step()
            if bool(td["next", "done"]):
                break
            td = step_mdp(td)
        summary = base.summary()
        summary.update({"trip": trip, "return": ret, "rational": rational / summary["steps"]})
        trips.append(summary)
        print(f"trip {trip}: {summary['steps']} steps, return {ret:.1f}, Rational-Agent "
              f"{100 * summary['rational']:.0f}% of fast steps, collisions "
              f"{summary['collisions']}, fell {int(summary['loss_of_balance'])}, goal "
              f"{int(summary['goal_reached'])}, min obstacle distance "
              f"{summary['min_obstacle_distance']:.2f} m, B_L {len(rb.learning)} / B_R "
              f"{len(rb.rational)}", flush=True)
    env.close()
    return trips


if __name__ == "__main__":
    main()
