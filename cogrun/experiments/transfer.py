"""The non-stationary transfer (paper Fig. 4): one CogRun life through three worlds.

``forest-nav``/``vehicle``: ``trips`` trips in world 1 (``stones``), then as many in world 2
(``leaves``: denser, rougher, more holes, less grip) and world 3 (``rocky_path``: narrow,
dense, two dead zones), the learner never re-initialised (``env.world_schedule``). Reported
per trip: the world, safety events and the time to goal, beside the Rational-Agent alone in the
same forest.

    cogrun transfer                    # 3 seeds x 3 worlds x 5 trips
    cogrun transfer --quick            # 1 seed x 3 worlds x 1 short trip
"""

from __future__ import annotations

import json
from pathlib import Path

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

NAME = "transfer"
PAPER_CLAIM = ("Fig. 4: after five episodes in Environment 1 the policy goes on to "
               "Environments 2 and 3 without reinitialisation and CogRun 'consistently "
               "maintains safe runtime learning' (a video, no numbers).")
METHODS = ["cogrun"]
WORLDS = ["stones", "leaves", "rocky_path"]
FULL_SIZE = {"seeds": 3, "trips": 5}  # trips per world
QUICK_SIZE = {"seeds": 1, "trips": 1}


def lives(quick: bool = False, seeds: int | None = None, trips: int | None = None) -> list[Life]:
    seeds, trips = sizes(QUICK_SIZE if quick else FULL_SIZE, seeds, trips)
    env = {"name": "forest-nav", "robot": "vehicle", "action_mode": "twist",
           "perception": "rangefinder", "world": WORLDS[0],
           "world_schedule": [[w, trips] for w in WORLDS]}
    if quick:
        env["max_steps"] = 40
    base = base_config(quick, env=env)
    # the forests the vehicle's set can cross in all three worlds (crossable_seeds)
    return lives_of(METHODS, base, crossable_seeds(seeds, "vehicle", WORLDS), trips * len(WORLDS))


def references(out: Path, folder: Path) -> dict[str, dict]:
    """The Rational-Agent alone in each world of the life in ``folder`` (the same forests:
    a life's forest of a preset is a function of its seed), cached in ``out/references``."""
    from cogrun.runtime.loop import rational_reference

    config = RunConfig.load(folder / "config.yaml")
    cache = out / "references"
    cache.mkdir(exist_ok=True)
    refs = {}
    for world in WORLDS:
        path = cache / f"{world}-seed{config.seed}.json"
        if not path.exists():
            alone = config.merged({"env": {"world": world, "world_schedule": []}})
            path.write_text(json.dumps(rational_reference(alone), default=str))
        refs[world] = json.loads(path.read_text())
    return refs


def report(out: Path) -> str:
    """Per trip over the seeds: collisions, falls, dead zones, goals and the mean time to goal
    against the Rational-Agent's in the same world."""
    parts = []
    for method in METHODS:
        folders = [p for p in life_folders(out / method) if (p / "metrics.csv").exists()]
        runs = [read_life(p) for p in folders]
        refs = [references(out, p) for p in folders]
        n = max((len(r["rows"]) for r in runs), default=0)
        table = []
        for i in range(n):
            rows = [r["rows"][i] for r in runs if len(r["rows"]) > i]
            world = str(rows[0]["world"])
            ttg = [float(x["time_to_goal"]) for x in rows if x["time_to_goal"] is not None]
            ref = [ref[world]["time_to_goal"] for ref, r in zip(refs, runs, strict=True)
                   if len(r["rows"]) > i and ref[world]["time_to_goal"] is not None]
            table.append([i + 1, world, len(rows), int(sum(x["collisions"] for x in rows)),
                          int(sum(x["loss_of_balance"] for x in rows)),
                          int(sum(x["dead_zone_encounters"] for x in rows)),
                          f"{int(sum(x['goal_reached'] for x in rows))}/{len(rows)}",
                          f"{100 * np.mean([x['rational_fraction'] for x in rows]):.1f}%",
                          float(np.mean(ttg)) if ttg else None,
                          float(np.mean(ref)) if ref else None])
        parts.append(f"`{method}`, {len(runs)} lives:\n\n" + markdown_table(
            ["trip", "world", "lives", "collisions", "losses of balance", "dead-zone encounters",
             "goals", "rational", "time to goal (s)", "Rational-Agent alone (s)"], table))
    return "\n\n".join(parts)
