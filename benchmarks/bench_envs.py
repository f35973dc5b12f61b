"""Simulation speed of CogRun's MuJoCo envs as real-time factors (simulated seconds per wall
second), one core, learning-rate steps with the coordinator's fast loop inside.

Issue 4 targets >= 20x for ForestNav's vehicle; ForestNav is not built yet, so this prints the
cart-pole rows: bare, with the coordinator checking every fast sub-step (300 Hz), and with the
unknown unknowns on.

    python benchmarks/bench_envs.py
"""

from __future__ import annotations

import argparse
import logging
import time

import torch
from torchrl.envs import TransformedEnv

from cogrun.envs import SafetyCoordinator
from cogrun.envs.cartpole import SafeCartPole

parser = argparse.ArgumentParser(description="env speed benchmark")
parser.add_argument("--steps", type=int, default=600, help="learning-rate steps per row")


def real_time_factor(env, frequency: float, steps: int) -> float:
    td = env.reset()
    start = time.perf_counter()
    done_steps = 0
    while done_steps < steps:
        td.set("action", torch.zeros(1))  # the teacher or the passive cart does the work
        td = env.step(td)
        nxt = td["next"]
        td = env.reset() if bool(nxt["done"]) else nxt
        done_steps += 1
    return steps / frequency / (time.perf_counter() - start)


def main(argv=None) -> dict[str, float]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = {}
    bare = SafeCartPole(seed=0, reset_mode="unsafe")
    rows["cartpole bare"] = real_time_factor(bare, bare.frequency, args.steps)
    for name, kwargs in (("cartpole + coordinator", {}),
                         ("cartpole + coordinator, unknown unknowns",
                          {"friction_shift": (10.0, 40.0), "actuator_noise": 1.0,
                           "disturbance": 5.0})):
        base = SafeCartPole(seed=0, reset_mode="unsafe", **kwargs)
        env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.switching_set()))
        rows[name] = real_time_factor(env, base.frequency, args.steps)
    torch.set_num_threads(threads)
    for name, rtf in rows.items():
        print(f"{name:45s} {rtf:8.1f}x real time (30 Hz learning, 300 Hz fast loop)")
    return rows


if __name__ == "__main__":
    main()
