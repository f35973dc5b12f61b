"""The forest Rational-Agent's costs, as a printed table: per fast step, the runtime map's update
(proprioception every step, a rangefinder scan at the perception rate) plus the navigator's call
(the route's pursuit and the CBF-QP, replans included), and a replan alone; beside them, in the
same run, the memoryless navigator (no map, no route) as the baseline.

Targets: map update + navigator call <= 1 ms median per fast step (200 Hz leaves 5 ms); a replan
<= 20 ms (a few Hz of replanning stays a small share of a core).

The robot drives alone from home to goal in one forest, twice (the second trip on the map the
first built), the navigator activated as a coordinator's hand-over activates it (``--passive``:
never), and every call is timed where it happens.

    python benchmarks/bench_navigation.py
    python benchmarks/bench_navigation.py --robot vehicle --mode twist --seed 101
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
import torch

from cogrun.envs.forest import ForestNav, Sensing, WorldDraw

parser = argparse.ArgumentParser(description="runtime map + route-planning navigator benchmark")
parser.add_argument("--robot", default="quadruped", choices=["quadruped", "vehicle"])
parser.add_argument("--mode", default="acceleration", choices=["twist", "acceleration"])
parser.add_argument("--seed", type=int, default=105, help="a development forest (100-199)")
parser.add_argument("--trips", type=int, default=2)
parser.add_argument("--max-steps", type=int, default=2400, help="learning steps per trip")
parser.add_argument("--passive", action="store_true",
                    help="never activate the navigator (by default each trip activates it, as a "
                         "coordinator's hand-over does)")


def timed(fn, sink: list[float]):
    """``fn`` with each call's seconds appended to ``sink``."""
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        sink.append(time.perf_counter() - start)
        return out
    return wrapper


def drive(args, route: bool) -> dict[str, np.ndarray]:
    """The trips, with every map update, navigator call and replan timed (ms)."""
    env = ForestNav(robot=args.robot, world="stones", seed=args.seed, action_mode=args.mode,
                    max_steps=args.max_steps, sensing=Sensing(memory=route),
                    draw=WorldDraw(per_episode=False))
    nav = env.rational_agent(route=route)
    times: dict[str, list[float]] = {"feel": [], "scan": [], "navigator": [], "replan": []}
    m = env.runtime_map
    if m is not None:
        m.feel = timed(m.feel, times["feel"])
        m.add_scan = timed(m.add_scan, times["scan"])
        nav.planner.plan = timed(nav.planner.plan, times["replan"])
    control = timed(nav.control, times["navigator"])
    env.set_supervisor(lambda safety_state, state, action: control(state))
    goals = []
    for _ in range(args.trips):
        td = env.reset()
        nav.deactivate()
        if not args.passive:
            nav.activate()
        while True:
            td.set("action", torch.zeros(env.action_spec.shape))
            td = env.step(td)["next"]
            if bool(td["done"]):
                break
        goals.append(env.summary()["time_to_goal"])
    out = {k: 1e3 * np.asarray(v) for k, v in times.items()}
    per_step = out["navigator"]
    if m is not None:  # a fast step feels once; one in fast_per_scan also scans
        n = min(len(per_step), len(out["feel"]))
        per_step = per_step[:n] + out["feel"][:n]
        at = np.arange(len(out["scan"])) * env.fast_per_scan
        per_step[at[at < n]] += out["scan"][at < n]
    out["per_step"] = per_step
    out["goals"] = np.asarray([np.nan if g is None else g for g in goals], dtype=float)
    env.close(raise_if_closed=False)
    return out


def main(argv=None) -> dict[str, dict[str, float]]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the robot's fast loop runs on one core
    try:
        runs = {"memoryless": drive(args, route=False), "route": drive(args, route=True)}
    finally:
        torch.set_num_threads(threads)

    def stats(x: np.ndarray) -> dict[str, float]:
        if not len(x):
            return {"median": float("nan"), "p99": float("nan"), "n": 0}
        return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
                "n": len(x)}

    rows = {"memoryless navigator call": stats(runs["memoryless"]["navigator"]),
            "map update + navigator call": stats(runs["route"]["per_step"]),
            "  proprioception (feel)": stats(runs["route"]["feel"]),
            "  scan into the map": stats(runs["route"]["scan"]),
            "  navigator call (replans included)": stats(runs["route"]["navigator"]),
            "replan": stats(runs["route"]["replan"])}
    base = rows["memoryless navigator call"]["median"]
    print(f"{args.robot} ({args.mode}), forest {args.seed}, {args.trips} trips, one core")
    print(f"{'per call, ms':38s} {'median':>8s} {'p99':>8s} {'calls':>7s} {'x memoryless':>12s}")
    for name, row in rows.items():
        print(f"{name:38s} {row['median']:8.3f} {row['p99']:8.3f} {row['n']:7d} "
              f"{row['median'] / base:12.2f}")
    print("targets: map update + navigator call <= 1 ms median per fast step; replan <= 20 ms")
    for name, run in runs.items():
        print(f"time to goal, {name}: " + ", ".join(f"{g:.1f} s" for g in run["goals"]))
    rows["goals"] = {name: run["goals"].tolist() for name, run in runs.items()}
    return rows


if __name__ == "__main__":
    main()
