"""The cart-pole study (Real-DRL style): unsafe continual learning against CogRun.

Real-DRL's cart-pole with its unknown unknowns on (a cart friction drawn in [10, 40] N·s/m per
episode, actuator noise, a Beta-difference disturbance), every episode from one of the fixed
unsafe initial conditions. ``ddpg`` learns with no safety layer; ``real-drl`` and ``cogrun``
have the teacher (LQR on the envelope) take over outside the switching set. Reported per
method: failures (episodes that left the safety set), the rational activation ratio and the
Lyapunov-reward return.

    cogrun cartpole                    # 3 seeds x 20 episodes of 10 s
    cogrun cartpole --quick            # 1 seed x 3 short episodes
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cogrun.experiments.common import (
    base_config,
    ci95,
    life_folders,
    lives_of,
    markdown_table,
    read_life,
    sizes,
)
from cogrun.experiments.runner import Life

NAME = "cartpole"
PAPER_CLAIM = ("Not in the CogRun paper: the Real-DRL cart-pole study, where unsafe "
               "continual learning fails from the unsafe initial conditions and the "
               "teacher-guarded learner does not.")
METHODS = ["ddpg", "real-drl", "cogrun"]
FULL_SIZE = {"seeds": 3, "trips": 20}
QUICK_SIZE = {"seeds": 1, "trips": 3}


def lives(quick: bool = False, seeds: int | None = None, trips: int | None = None) -> list[Life]:
    seeds, trips = sizes(QUICK_SIZE if quick else FULL_SIZE, seeds, trips)
    env = {"name": "cartpole", "unknown_unknowns": True, "reset_mode": "unsafe",
           "max_steps": 30 if quick else 300}
    base = base_config(quick, env=env)
    # the cart-pole balances, with no goal to make progress towards: CogRun's progress-aware
    # hand-over (coordinator.stall) has nothing to watch here
    return lives_of(METHODS, base, seeds, trips, overrides={"coordinator": {"stall": False}})


def report(out: Path) -> str:
    """Per method over its lives: failures, rational share, episode length, reward per step
    and the return (mean, 95% CI over lives), and the first and last episodes' returns (a
    failure ends an episode early, so a failing learner's return sums fewer steps: read it
    with the reward per step)."""
    table = []
    for method in METHODS:
        runs = [read_life(p) for p in life_folders(out / method)]
        runs = [r for r in runs if r["rows"]]
        rows = [x for r in runs for x in r["rows"]]
        if not rows:
            table.append([method, "0/0", 0] + [None] * 8)
            continue
        failures = [sum(bool(x["loss_of_balance"]) for x in r["rows"]) for r in runs]
        ret, half = ci95([np.mean([x["return"] for x in r["rows"]]) for r in runs])
        lyap = [x.get("mean_lyapunov") for x in rows if x.get("mean_lyapunov") is not None]
        steps = float(np.mean([x["steps"] for x in rows]))
        per_step = float(np.mean([x["return"] / max(x["steps"], 1) for x in rows]))
        table.append([method, f"{sum(r['done'] for r in runs)}/{len(runs)}", len(rows),
                      f"{sum(failures)} ({', '.join(map(str, failures))})",
                      f"{100 * np.mean([x['rational_fraction'] for x in rows]):.1f}%",
                      steps, per_step, f"{ret:.1f} ± {half:.1f}",
                      float(np.mean(lyap)) if lyap else None,
                      float(np.mean([r["rows"][0]["return"] for r in runs])),
                      float(np.mean([r["rows"][-1]["return"] for r in runs]))])
    return markdown_table(["method", "lives done", "episodes", "failures (per seed)",
                           "rational", "steps per episode", "reward per step",
                           "return (95% CI over lives)",
                           "Lyapunov term per step", "first episode return",
                           "last episode return"], table)
