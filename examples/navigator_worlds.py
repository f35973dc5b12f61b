"""Runs the CBF navigator alone (no learning) over seeded forest worlds and counts what happened.

The forest's Rational-Agent must be verifiably collision-free: this drives it from home to goal
in ``--worlds`` worlds per preset (seeds 0, 1, ...) and prints, per robot and preset, the
collisions, losses of balance, dead-zone encounters, goals reached and the mean time to goal.
One JSON file per run under ``--out`` (skipped when present), so an interrupted sweep resumes.

    python examples/navigator_worlds.py --robot vehicle --worlds 50
    python examples/navigator_worlds.py --robot quadruped --presets stones --worlds 5
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch

from cogrun.envs.forest import ForestNav
from cogrun.envs.forest_world import PRESETS

parser = argparse.ArgumentParser(description="CBF navigator over seeded forest worlds")
parser.add_argument("--robot", default="vehicle", choices=["vehicle", "quadruped"])
parser.add_argument("--presets", nargs="+", default=sorted(PRESETS))
parser.add_argument("--worlds", type=int, default=50)
parser.add_argument("--max-seconds", type=float, default=240.0, help="episode time limit")
parser.add_argument("--out", default="results/navigator")
parser.add_argument("--shard", type=int, nargs=2, default=(0, 1), metavar=("I", "N"),
                    help="run only worlds with index %% N == I (for parallel processes)")


def run_world(robot: str, preset: str, seed: int, max_seconds: float) -> dict:
    env = ForestNav(robot=robot, world=preset, seed=seed, max_steps=int(max_seconds * 20))
    navigator = env.rational_agent()
    env.set_supervisor(lambda safety_state, state, action: navigator.control(state))
    td = env.reset()
    navigator.deactivate()
    start = time.perf_counter()
    while True:
        td.set("action", torch.zeros(env.action_spec.shape))
        td = env.step(td)["next"]
        if bool(td["done"]):
            break
    summary = env.summary()
    summary["wall_seconds"] = time.perf_counter() - start
    env.close(raise_if_closed=False)
    return summary


def main(argv=None) -> dict[str, dict]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shard, shards = args.shard
    for preset in args.presets:
        for seed in range(args.worlds):
            path = out / f"{args.robot}_{preset}_{seed:03d}.json"
            if seed % shards != shard or path.exists():
                continue
            summary = run_world(args.robot, preset, seed, args.max_seconds)
            path.write_text(json.dumps(summary))
            print(f"{args.robot} {preset} world {seed}: {summary}", flush=True)
    table = {}
    for preset in args.presets:
        runs = [json.loads(p.read_text()) for p in sorted(out.glob(f"{args.robot}_{preset}_*.json"))
                if int(p.stem.rsplit("_", 1)[1]) < args.worlds]
        if not runs:
            continue
        times = [r["time_to_goal"] for r in runs if r["goal_reached"]]
        table[preset] = {
            "worlds": len(runs),
            "collisions": sum(r["collisions"] for r in runs),
            "loss_of_balance": sum(r["loss_of_balance"] for r in runs),
            "dead_zone_encounters": sum(r["dead_zone_encounters"] for r in runs),
            "goal_reached": len(times),
            "mean_time_to_goal_s": float(np.mean(times)) if times else float("nan"),
            "min_obstacle_distance_m": min(r["min_obstacle_distance"] for r in runs),
        }
    print(f"\nCBF navigator alone, robot={args.robot}")
    print(f"{'preset':12s} {'worlds':>6s} {'collisions':>10s} {'balance':>8s} {'dead zone':>9s} "
          f"{'goal':>5s} {'t_goal s':>8s} {'min d m':>8s}")
    for preset, row in table.items():
        print(f"{preset:12s} {row['worlds']:6d} {row['collisions']:10d} "
              f"{row['loss_of_balance']:8d} {row['dead_zone_encounters']:9d} "
              f"{row['goal_reached']:5d} {row['mean_time_to_goal_s']:8.1f} "
              f"{row['min_obstacle_distance_m']:8.2f}")
    return table


if __name__ == "__main__":
    main()
