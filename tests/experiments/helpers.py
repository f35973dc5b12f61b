"""Made-up life folders for the report tests: the files a life writes (``metrics.csv``,
``reference.json``, ``summary.json``) with the numbers a test chooses."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

ABLATION_COLUMNS = ["trip", "steps", "return", "goal_reached", "time_to_goal", "collisions",
                    "loss_of_balance", "rational_fraction", "mean_goaldistance"]


def write_ablation_life(folder: Path, trips: list[tuple[float, float | None, float]],
                        finished: bool = True) -> None:
    """A made-up ablation life in ``folder``: one ``metrics.csv`` row per trip, given as
    ``(return, time to goal or None for no goal, mean goal distance term)``, each trip 100 steps
    with no collision, no fall and 10% rational steps; ``summary.json`` when ``finished``."""
    rows = [dict(zip(ABLATION_COLUMNS, [i, 100, ret, time_to_goal is not None, time_to_goal,
                                        0, False, 0.1, goal_term], strict=True))
            for i, (ret, time_to_goal, goal_term) in enumerate(trips, start=1)]
    write_life(folder, rows, finished=finished)


def write_life(folder: Path, rows: list[dict[str, Any]], reference: dict | None = None,
               finished: bool = True) -> None:
    """A made-up life in ``folder``: ``rows`` as its ``metrics.csv`` (``None`` an empty cell),
    ``reference`` as its ``reference.json``, and ``summary.json`` when ``finished``."""
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows([{k: "" if v is None else v for k, v in row.items()} for row in rows])
    if reference is not None:
        (folder / "reference.json").write_text(json.dumps(reference))
    if finished:
        (folder / "summary.json").write_text(json.dumps({"trips": len(rows)}))
