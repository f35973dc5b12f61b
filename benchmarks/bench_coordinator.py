"""The safety layer's costs, as a printed table (issue 3): one fast sub-step's safety check and
rational action, the coordinator's overhead over the bare env step, BlendedActor's forward
latency with 1e5 rational instances, and the envelope solve time.

Targets: a fast sub-step <= 0.5 ms (the paper's 1000 Hz with 2x headroom, one core);
BlendedActor <= 5 ms (a tenth of the 20 Hz budget; issue 17: <= 2 ms); the coordinated
InvertedPendulum step <= 1.3x the bare one (issue 17).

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
from torchrl.envs.transforms import RenameTransform, Transform

from cogrun.envs import SafetyCoordinator
from cogrun.envs.transforms.coordinator import REWARD_TERM
from cogrun.modules import BlendedActor, LQRPolicy
from cogrun.replay import CognitiveSampler, DualReplayBuffer
from cogrun.safety import SafetySet, safety_envelope

ROUNDS = 5  # interleaved rounds of the env-step rows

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


class _KeysOnly(Transform):
    """Writes the coordinator's per-step output keys (constants) and decides nothing: what
    those keys alone cost in TorchRL's step, step_mdp and reset."""

    def _step(self, tensordict, next_tensordict):
        zero, flag = torch.zeros(1), torch.zeros(1, dtype=torch.bool)
        action = tensordict.get("action")
        next_tensordict.update({"rational": flag, "rational_fraction": zero, "fault": flag,
                                "emergency": flag, REWARD_TERM: zero,
                                "action_learning": action.clone(), "action_applied": action})
        return next_tensordict


def pendulum(with_coordinator: bool | str) -> TransformedEnv:
    env = TransformedEnv(GymEnv("InvertedPendulum-v5"),
                         RenameTransform(["observation"], ["state"], create_copy=True))
    env.append_transform(RenameTransform(["observation"], ["safety_state"], create_copy=True))
    if with_coordinator == "keys":
        env.append_transform(_KeysOnly())
    elif with_coordinator:
        S = SafetySet([[0.0, 1.0, 0.0, 0.0]], [-0.05], [0.05])
        env.append_transform(SafetyCoordinator(
            LQRPolicy([[0.5, 20.0, 0.5, 3.0]], low=-3.0, high=3.0), S))
    return env


def blended_forward_ms(n: int, kind: str, envelope, repeats: int = 30) -> float:
    """Median BlendedActor forward with ``n`` rational instances of 76 floats, one new
    (learning) transition written before each forward, as at every step of a life."""
    g = torch.Generator().manual_seed(0)
    total = n + repeats + 1
    if kind == "drive":  # a robot's experience: observations and commands change by a step
        obs = torch.cumsum(0.3 * torch.randn(total, 36, generator=g), 0)
        walk = torch.cumsum(0.05 * torch.randn(total, 4, generator=g), 0)
        action, reward = walk[:, :3].sin(), walk[:, 3:].cos()
    else:
        obs = torch.randn(total, 36, generator=g)
        action, reward = torch.rand(total, 3, generator=g), torch.randn(total, 1, generator=g)
    rational = torch.zeros(total, 1, dtype=torch.bool)
    rational[:n] = True
    data = TensorDict({"observation": obs, "action": action,
                       "next": {"observation": obs + 0.01, "reward": reward,
                                "rational": rational}}, [total])
    rb = DualReplayBuffer(capacity=n + repeats + 10, k_learning=1, k_rational=64,
                          sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    rb.extend(data[:n])
    actor = TensorDictModule(torch.nn.Linear(36, 3), in_keys=["observation"],
                             out_keys=["action"])
    blended = BlendedActor(actor, memory=rb, envelope=envelope, k=64)
    td = TensorDict({"observation": torch.randn(36), "safety_state": torch.rand(4) * 0.1}, [])
    blended(td.clone())
    times = []
    for i in range(n, n + repeats):
        rb.extend(data[i:i + 1])
        start = time.perf_counter()
        blended(td.clone())
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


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

    # overhead over the bare env step (InvertedPendulum, one decision per env step), in
    # interleaved rounds (the machine's speed drifts): the medians over the rounds
    steppers = {}
    for name, flag in (("bare", False), ("coordinated", True), ("keys", "keys")):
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

        steppers[name] = step
    rounds = {name: [] for name in steppers}
    for _ in range(ROUNDS):
        for name, step in steppers.items():
            rounds[name].append(median_ms(step, args.repeats))
    rates = {name: statistics.median(times) for name, times in rounds.items()}
    out["env_step_ratio"] = statistics.median(
        c / b for c, b in zip(rounds["coordinated"], rounds["bare"], strict=True))
    out["env_step_keys_ratio"] = statistics.median(
        k / b for k, b in zip(rounds["keys"], rounds["bare"], strict=True))
    out["env_step_bare_ms"], out["env_step_coordinated_ms"] = rates["bare"], rates["coordinated"]
    out["env_step_keys_only_ms"] = rates["keys"]

    # BlendedActor forward with B_R = 1e5, one transition written before each forward (the
    # query, the newest transition, moves): along a drive, and on isotropic data (the worst
    # case: the query jumps, every draw reads the whole memory)
    torch.set_num_threads(threads)  # the learning agent's side of the machine
    for kind in ("drive", "isotropic"):
        out[f"blended_forward_{kind}_ms"] = blended_forward_ms(args.rational, kind, env_p)
    out["blended_forward_ms"] = out["blended_forward_drive_ms"]

    print(f"envelope (cart-pole LMIs, Clarabel): first call {out['envelope_first_s']:.2f} s "
          f"(cvxpy set-up), then {1e3 * out['envelope_solve_s']:.1f} ms")
    print(f"fast sub-step, one core: {out['substep_outside_ms']:.3f} ms with the rational agent "
          f"acting, {out['substep_inside_ms']:.3f} ms inside S (target <= 0.5 ms)")
    print(f"env step InvertedPendulum: bare {out['env_step_bare_ms']:.3f} ms, with the "
          f"coordinator {out['env_step_coordinated_ms']:.3f} ms "
          f"(x{out['env_step_ratio']:.2f}, median of {ROUNDS} interleaved rounds; target <= "
          f"x1.3, issue 17; before 1.42 ms against 0.75 ms); writing the coordinator's output "
          f"keys alone, deciding nothing: {out['env_step_keys_only_ms']:.3f} ms "
          f"(x{out['env_step_keys_ratio']:.2f})")
    print(f"BlendedActor forward, B_R = {args.rational}, a write before each: "
          f"{out['blended_forward_drive_ms']:.2f} ms along a drive, "
          f"{out['blended_forward_isotropic_ms']:.2f} ms on isotropic data "
          f"(target <= 2 ms, issue 17; before 7.7 ms)")
    return out


if __name__ == "__main__":
    main()
