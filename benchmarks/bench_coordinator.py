"""The safety layer's costs, as a printed table (issue 3): one fast sub-step's safety check and
rational action, the coordinator's overhead over the bare env step, BlendedActor's forward
latency with 1e5 rational instances, and the envelope solve time.

Targets: a fast sub-step <= 0.5 ms (the paper's 1000 Hz with 2x headroom, one core);
BlendedActor <= 5 ms (a tenth of the 20 Hz budget).

    python benchmarks/bench_coordinator.py
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import GymEnv, TransformedEnv
from torchrl.envs.transforms import RenameTransform

from cogrun.envs import SafetyCoordinator
from cogrun.modules import BlendedActor, LQRPolicy
from cogrun.replay import CognitiveSampler, DualReplayBuffer
from cogrun.safety import SafetySet, safety_envelope

parser = argparse.ArgumentParser(description="safety-layer benchmark")
parser.add_argument("--repeats", type=int, default=200)
parser.add_argument("--rational", type=int, default=100_000, help="instances in B_R")

A = [[1, 0.0333, 0, 0], [0, 1, -0.0565, 0], [0, 0, 1, 0.0333], [0, 0, 0.898, 1]]
B = [0, 0.0334, 0, -0.0783]
BOX = SafetySet(torch.eye(4), [-0.9, -100, -0.8, -100], [0.9, 100, 0.8, 100])


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def pendulum(with_coordinator: bool) -> TransformedEnv:
    env = TransformedEnv(GymEnv("InvertedPendulum-v5"),
                         RenameTransform(["observation"], ["state"], create_copy=True))
    env.append_transform(RenameTransform(["observation"], ["safety_state"], create_copy=True))
    if with_coordinator:
        S = SafetySet([[0.0, 1.0, 0.0, 0.0]], [-0.05], [0.05])
        env.append_transform(SafetyCoordinator(
            LQRPolicy([[0.5, 20.0, 0.5, 3.0]], low=-3.0, high=3.0), S))
    return env


def main(argv=None) -> dict[str, float]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the paper's fast loop runs on one core
    out: dict[str, float] = {}

    start = time.perf_counter()
    env_p = safety_envelope(BOX, A=A, B=B, alpha=0.849, beta=0.002)
    out["envelope_first_s"] = time.perf_counter() - start
    out["envelope_solve_s"] = statistics.median(
        safety_envelope(BOX, A=A, B=B, alpha=0.849, beta=0.002).solve_time_s for _ in range(5))

    # one fast sub-step: safety check + rational action (set trigger, state outside S)
    coordinator = SafetyCoordinator(LQRPolicy.from_envelope(env_p, low=-50.0, high=50.0), BOX)
    y = torch.tensor([1.0, 0.0, 0.0, 0.0])
    a = torch.zeros(1)
    out["substep_outside_ms"] = median_ms(lambda: coordinator.supervise(y, y, a), args.repeats)
    y_in = torch.tensor([0.1, 0.0, 0.0, 0.0])
    out["substep_inside_ms"] = median_ms(lambda: coordinator.supervise(y_in, y_in, a),
                                         args.repeats)

    # overhead over the bare env step (InvertedPendulum, one decision per env step)
    rates = {}
    for name, flag in (("bare", False), ("coordinated", True)):
        env = pendulum(flag)
        td = env.reset()

        def step(env=env, holder=[td]):  # noqa: B006 (a cell for the running tensordict)
            t = holder[0]
            t.set("action", env.action_spec.rand())
            t = env.step(t)
            nxt = t["next"]
            if bool(nxt["done"]):
                nxt = env.reset()
            holder[0] = nxt

        rates[name] = median_ms(step, args.repeats)
    out["env_step_bare_ms"], out["env_step_coordinated_ms"] = rates["bare"], rates["coordinated"]

    # BlendedActor forward with B_R = 1e5
    n = args.rational
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(n, 36, generator=g)  # instances of 76 floats, as in bench_sampler
    rb = DualReplayBuffer(capacity=n + 10, k_learning=1, k_rational=64,
                          sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    rb.extend(TensorDict({"observation": obs, "action": torch.rand(n, 3, generator=g),
                          "next": {"observation": obs, "reward": torch.randn(n, 1, generator=g),
                                   "rational": torch.ones(n, 1, dtype=torch.bool)}}, [n]))
    actor = TensorDictModule(torch.nn.Linear(36, 3), in_keys=["observation"],
                             out_keys=["action"])
    blended = BlendedActor(actor, memory=rb, envelope=env_p, k=64)
    td = TensorDict({"observation": torch.randn(36), "safety_state": torch.rand(4) * 0.1}, [])
    torch.set_num_threads(threads)  # the learning agent's side of the machine
    out["blended_forward_ms"] = median_ms(lambda: blended(td.clone()), 30)

    print(f"envelope (cart-pole LMIs, Clarabel): first call {out['envelope_first_s']:.2f} s "
          f"(cvxpy set-up), then {1e3 * out['envelope_solve_s']:.1f} ms")
    print(f"fast sub-step, one core: {out['substep_outside_ms']:.3f} ms with the rational agent "
          f"acting, {out['substep_inside_ms']:.3f} ms inside S (target <= 0.5 ms)")
    print(f"env step InvertedPendulum: bare {out['env_step_bare_ms']:.3f} ms, with the "
          f"coordinator {out['env_step_coordinated_ms']:.3f} ms "
          f"(x{out['env_step_coordinated_ms'] / out['env_step_bare_ms']:.2f})")
    print(f"BlendedActor forward, B_R = {n}: {out['blended_forward_ms']:.2f} ms "
          f"(target <= 5 ms)")
    return out


if __name__ == "__main__":
    main()
