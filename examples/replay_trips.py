"""Replays a stored ForestNav life's learning trips exactly and shows where they went.

A life run with the ``sync`` learner is deterministic: its config drives the same trips again,
to the last digit of ``metrics.csv``. This drives the life from its first trip in a scratch
folder (``--work``), checks each replayed trip against the stored one (it stops at the first
that differs: another MuJoCo or torch, see ``constraints.txt``) and, for the trips asked for,
logs at every learning step the robot's position, η and the three actions of CogRun's
BlendedActor: the blended one the robot took (noise included), the actor's and the experience
action. It draws those trips over the forest, with the Rational-Agent's steps in red
(``steps.csv``), and prints where each trip ended and what the robot did in its second half.
The life's folder is not changed.

    python examples/replay_trips.py --run results/comparison/cogrun/seed7 --trips 12 13 \\
        --out docs/results-notes/comparison-seed7-cogrun-trips.png
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import tempfile
from pathlib import Path

import numpy as np

from cogrun.runtime import RunConfig
from cogrun.runtime.loop import RuntimeLife
from cogrun.runtime.plots import draw_forest, read_metrics

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--run", type=Path, required=True, help="a ForestNav life's folder")
parser.add_argument("--trips", type=int, nargs="+", required=True,
                    help="the trips to log and draw (1-based); every trip before the last of "
                         "them is replayed")
parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
parser.add_argument("--work", type=Path, default=None,
                    help="the scratch folder the replayed life runs in (default: a new "
                         "temporary one)")


def tracer(learner: RuntimeLife, policy, log: list, wanted: set[int]):
    """The robot's policy, logging ``[trip, x, y, η, ‖action‖, ‖actor‖, ‖experience‖]`` at each
    learning step of the ``wanted`` trips (η and the two parts are NaN without blending)."""
    def traced(td):
        trip, (x, y) = learner.trips + 1, learner.base.position()[:2]
        td = policy(td)
        if trip in wanted:
            log.append([trip, x, y, _value(td, "eta"), _value(td, "action"),
                        _value(td, "action_actor"), _value(td, "action_experience")])
        return td
    return traced


def _value(td, key: str) -> float:
    """The norm of ``td[key]`` (η: its value), NaN when the policy wrote no such key."""
    value = td.get(key, None)
    return math.nan if value is None else float(value.norm())


def rational_steps(run: Path, trip: int) -> np.ndarray:
    """Whether the Rational-Agent had control of most fast steps of each learning step of
    ``trip`` (the life's ``steps.csv``)."""
    with (run / "steps.csv").open(newline="") as f:
        return np.array([float(r["rational_fraction"]) > 0.5 for r in csv.DictReader(f)
                         if int(r["trip"]) == trip])


def draw(out: Path, world, paths: dict[int, np.ndarray], rational: dict[int, np.ndarray],
         title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 5))
    draw_forest(ax, world)
    for trip, path in paths.items():
        ax.plot(path[:, 0], path[:, 1], lw=1.0, label=f"trip {trip}")
        red = rational[trip]
        ax.scatter(path[red, 0], path[red, 1], s=4, color="red", zorder=3,
                   label="Rational-Agent in control" if trip == min(paths) else None)
    ax.set_title(title)
    # below the forest: the trips end anywhere in it
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=5, fontsize=7)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> dict[int, dict]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    config = RunConfig.load(args.run / "config.yaml")
    if config.env.name != "forest-nav":
        raise SystemExit(f"{args.run} is a {config.env.name} life; this draws ForestNav forests")
    if config.loop.learner != "sync":
        raise SystemExit(f"{args.run} ran the {config.loop.learner!r} learner; only a 'sync' "
                         f"life replays exactly")
    stored = read_metrics(args.run / "metrics.csv")
    wanted = set(args.trips)
    if min(wanted) < 1 or max(wanted) > len(stored):
        raise SystemExit(f"{args.run} stored trips 1-{len(stored)}; asked for {sorted(wanted)}")
    work = args.work or Path(tempfile.mkdtemp(prefix="replay-"))
    learner = RuntimeLife(config, work, record=False)
    log: list[list[float]] = []
    learner.policy = tracer(learner, learner.policy, log, wanted)
    try:
        for k in range(max(wanted)):
            row = learner.trip()
            if not math.isclose(row["return"], stored[k]["return"], rel_tol=1e-9):
                raise SystemExit(f"trip {k + 1} does not replay: return {row['return']!r}, "
                                 f"stored {stored[k]['return']!r}")
            print(f"trip {k + 1}: replayed, return {row['return']:.3f} (as stored)", flush=True)
        world = learner.base.world
    finally:
        learner.close()
    data = np.array(log)
    paths = {t: data[data[:, 0] == t, 1:] for t in sorted(wanted)}
    rational = {t: rational_steps(args.run, t) for t in paths}
    found = {}
    for t, p in paths.items():
        half = p[len(p) // 2:]
        found[t] = {"steps": len(p), "goal": bool(stored[t - 1]["goal_reached"]),
                    "end": p[-1, :2].round(2).tolist(),
                    "second_half_extent": float(np.ptp(half[:, 0]) + np.ptp(half[:, 1])),
                    "rational": float(rational[t].mean()),
                    "eta": float(np.mean(half[:, 2])),
                    "action": float(np.mean(half[:, 3])),
                    "actor": float(np.mean(half[:, 4])),
                    "experience": float(np.mean(half[:, 5]))}
        f = found[t]
        print(f"trip {t}: {f['steps']} steps, goal {f['goal']}, ends at ({f['end'][0]:.1f}, "
              f"{f['end'][1]:.1f}); second half: moves within {f['second_half_extent']:.2f} m "
              f"(x range + y range), mean eta {f['eta']:.2f}, |action| {f['action']:.2f} "
              f"(actor {f['actor']:.2f}, experience {f['experience']:.2f}); Rational-Agent in "
              f"control {100 * f['rational']:.0f}% of the trip's steps")
    draw(args.out, world, paths, rational,
         f"{args.run}: learning trips {', '.join(map(str, sorted(wanted)))}, replayed")
    print(f"wrote {args.out}")
    return found


if __name__ == "__main__":
    main()
