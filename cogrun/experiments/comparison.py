"""The comparison (paper Table II): CogRun against Real-DRL, MPS and RLM, and the
unsafe DDPG and Simplex bounds, on the quadruped end to end.

``forest-nav``/``quadruped`` in the ``stones`` world, end-to-end mode: 6-DoF body-acceleration
actions (with the jerk reward term) from depth-camera perception (the paper's vision-to-action),
the paper's safety set with the rate rows ``|pitch rate|, |roll rate| ≤ 1 rad/s`` added (see
``TILT_RATES``).
Each method lives ``trips`` trips in each of the first ``seeds`` forests the quadruped's set
can cross (:func:`~cogrun.experiments.common.crossable_seeds`: some route home → goal keeps
d_min ≥ 1.45 m, the bound plus the braking room at 1 m/s; seeds 0, 3, 7, 9, 10 and 11). A
trip counts once in each column it qualifies for: Lose Balance (it fell), Collision (at least
one contact), Dead-Zone Encounter (it entered a dead zone) and Task Completion (goal reached
with none of the three).

    cogrun compare                     # 6 seeds x 20 trips x 6 methods (hours: resumable)
    cogrun compare --quick             # 1 seed x 2 short trips, small networks
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cogrun.experiments.common import (
    base_config,
    crossable_seeds,
    life_folders,
    lives_of,
    markdown_table,
    read_life,
    sizes,
)
from cogrun.experiments.runner import Life
from cogrun.runtime.config import RunConfig

NAME = "comparison"
PAPER_CLAIM = ("Table II, 20 trips, vision-to-action on the real quadruped (Lose "
               "Balance / Collision / Dead-Zone Encounter / Task Completion): CogRun 0 / 0 / 1 "
               "/ 19, Real-DRL 7 / 2 / 1 / 10, MPS 6 / 4 / 0 / 10, RLM 6 / 3 / 0 / 11 (DDPG "
               "and Simplex are not in the table).")
METHODS = ["cogrun", "real-drl", "mps", "rlm", "ddpg", "simplex"]
FULL_SIZE = {"seeds": 6, "trips": 20}
QUICK_SIZE = {"seeds": 1, "trips": 2}
# the paper's Table II (vision-to-action, 20 trips): lose balance, collision,
# dead-zone encounter, task completion
PAPER = {"cogrun": (0, 0, 1, 19), "real-drl": (7, 2, 1, 10), "mps": (6, 4, 0, 10),
         "rlm": (6, 3, 0, 11)}
COLUMNS = ["Lose Balance", "Collision", "Dead-Zone Encounter", "Task Completion"]


# The paper's quadruped set (d_min ≥ 1.2 m, |h − 0.3| ≤ 0.15 m) with the vehicle's rate rows:
# in this sim a foot in an unseen hole tips the body over while h stays inside S, so without
# them no method's Coordinator can act on a fall (docs/results-notes/comparison.md).
TILT_RATES = {"pitch_rate": [-1.0, 1.0], "roll_rate": [-1.0, 1.0]}


def base(quick: bool = False) -> RunConfig:
    """Every life's config before its method: the quadruped end to end in ``stones``."""
    env = {"name": "forest-nav", "robot": "quadruped", "world": "stones",
           "action_mode": "acceleration", "perception": "depth", "safety_bounds": TILT_RATES}
    if quick:
        env["max_steps"] = 40
    return base_config(quick, env=env)


def lives(quick: bool = False, seeds: int | None = None, trips: int | None = None) -> list[Life]:
    seeds, trips = sizes(QUICK_SIZE if quick else FULL_SIZE, seeds, trips)
    # forests the quadruped's set can cross (crossable_seeds): run 5's seeds 1 and 2 were not
    return lives_of(METHODS, base(quick), crossable_seeds(seeds, "quadruped", ["stones"]), trips)


def counts(rows: list[dict[str, Any]]) -> tuple[int, int, int, int]:
    """Lose Balance, Collision, Dead-Zone Encounter and Task Completion trips of one life."""
    fell = [bool(r["loss_of_balance"]) for r in rows]
    hit = [float(r["collisions"]) > 0 for r in rows]
    zone = [float(r["dead_zone_encounters"]) > 0 for r in rows]
    done = [bool(r["goal_reached"]) and not (f or h or z)
            for r, f, h, z in zip(rows, fell, hit, zone, strict=True)]
    return sum(fell), sum(hit), sum(zone), sum(done)


def first_below(rows: list[dict[str, Any]], reference: dict[str, Any] | None) -> int | None:
    """The first trip (1-based) whose time to goal is below the Rational-Agent's alone in the
    same forest (``None``: none yet, or the Rational-Agent alone never got there)."""
    if not reference or reference.get("time_to_goal") is None:
        return None
    limit = float(reference["time_to_goal"])
    for i, r in enumerate(rows, 1):
        if r["goal_reached"] and r["time_to_goal"] is not None and \
                float(r["time_to_goal"]) < limit:
            return i
    return None


def _mean_time(rows: list[dict[str, Any]]) -> float | None:
    times = [float(r["time_to_goal"]) for r in rows
             if r["goal_reached"] and r["time_to_goal"] is not None]
    return float(np.mean(times)) if times else None


def speed_table(out: Path) -> str:
    """Time to goal (markdown): per method over every seed's goal trips, over those that met
    no dead zone, the first trip faster than the Rational-Agent alone (per seed) and the
    Rational-Agent's share of the steps."""
    table, refs = [], []
    for method in METHODS:
        runs = [r for r in (read_life(p) for p in life_folders(out / method))
                if r["rows"]]
        if method == METHODS[0]:  # the Rational-Agent alone in each of its forests
            refs = [r["reference"] for r in runs if r["reference"]]
        rows = [row for r in runs for row in r["rows"]]
        clear = [r for r in rows if float(r["dead_zone_encounters"]) == 0]
        firsts = [first_below(r["rows"], r["reference"]) for r in runs]
        table.append([method, f"{sum(bool(r['goal_reached']) for r in rows)}/{len(rows)}",
                      _mean_time(rows), _mean_time(clear),
                      ", ".join("–" if f is None else str(f) for f in firsts) or None,
                      f"{100 * np.mean([r['rational_fraction'] for r in rows]):.1f}%"
                      if rows else None])
    md = markdown_table(["method", "goals", "time to goal (s)", "time to goal, trips without "
                         "a dead zone (s)", "first trip faster than the Rational-Agent alone "
                         "(per seed)", "rational"], table)
    if refs:
        alone = ", ".join("–" if r.get("time_to_goal") is None else f"{r['time_to_goal']:.1f} s"
                          for r in refs)
        md += (f"\n\nThe Rational-Agent alone in the same forests (per seed): time to goal "
               f"{alone}; dead-zone encounters "
               f"{', '.join(str(r['dead_zone_encounters']) for r in refs)}.")
    return md


def report(out: Path) -> str:
    """The tables (markdown): per method, each column's mean over seeds with every seed's
    count, beside the paper's; then the time to goal (:func:`speed_table`)."""
    table = []
    for method in METHODS:
        runs = [read_life(p) for p in life_folders(out / method)]
        runs = [r for r in runs if r["rows"]]
        per_seed = [counts(r["rows"]) for r in runs]
        trips = sorted({len(r["rows"]) for r in runs})
        row: list[Any] = [method, f"{sum(r['done'] for r in runs)}/{len(runs)}",
                          "/".join(map(str, trips)) or None]
        for k in range(4):
            values = [c[k] for c in per_seed]
            row.append(f"{np.mean(values):.1f} ({', '.join(map(str, values))})"
                       if values else None)
        paper = PAPER.get(method)
        row.append(" / ".join(map(str, paper)) if paper else "not in the paper")
        table.append(row)
    counts_md = markdown_table(["method", "lives done", "trips per life"]
                               + [f"{c}: mean (per seed)" for c in COLUMNS]
                               + ["paper (LB / C / DZ / TC of 20)"], table)
    return counts_md + "\n\n" + speed_table(out)
