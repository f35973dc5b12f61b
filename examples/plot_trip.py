"""Where a trained life drives in its forest: the learned policy's path beside the
Rational-Agent's alone, over the trees, leaf-covered holes and dead zones.

This loads a ForestNav life (``cogrun train`` or an experiment's), drives one evaluation trip
with its policy as ``cogrun eval`` does (no noise, nothing stored, no update, the Coordinator
guarding every fast step), then the same forest with the Rational-Agent alone (the life's
``reference.json`` trip), and draws both paths, the learned one red where the Rational-Agent
was in control. It prints each trip's summary, and the forest's widest route (the most
clearance any path home → goal keeps, ``World.widest_route``) beside the safety set's d_min
bound: a forest is crossable under the set only where the first exceeds the second. The life is
not changed.

    python examples/plot_trip.py --run results/comparison/cogrun/seed1 --out seed1.png
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import torch

from cogrun.runtime import RunConfig
from cogrun.runtime.loop import RuntimeLife, rational_reference
from cogrun.runtime.plots import draw_forest

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--run", type=Path, required=True, help="a ForestNav life's folder")
parser.add_argument("--out", type=Path, required=True, help="the PNG to write")


def tracer(path: list, summary: dict):
    """An ``on_step`` hook: appends (x, y, Rational-Agent in control) to ``path`` and keeps the
    env's trip summary (collisions, closest tree, ...) in ``summary``."""
    def on_step(env, td) -> None:
        path.append([*env.position(), float(td["next"].get("rational", torch.ones(1)).any())])
        summary.update(env.summary(), world=env.world)
    return on_step


def draw(out: Path, world, learned: np.ndarray, alone: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 5))
    draw_forest(ax, world)
    ax.plot(alone[:, 0], alone[:, 1], color="grey", lw=1.5, label="Rational-Agent alone")
    ax.plot(learned[:, 0], learned[:, 1], color="tab:blue", lw=1.0, label="learned policy")
    rational = learned[:, 2] > 0.5
    ax.scatter(learned[rational, 0], learned[rational, 1], s=4, color="red",
               label="learned: Rational-Agent in control", zorder=3)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main(argv=None) -> dict[str, dict]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(1)
    config = RunConfig.load(args.run / "config.yaml")
    if config.env.name != "forest-nav":
        raise SystemExit(f"{args.run} is a {config.env.name} life; this draws ForestNav forests")
    learner = RuntimeLife(config, args.run, resume=True, record=False)
    learned, summary = [], {}
    alone, reference = [], {}
    try:  # the evaluation trip `cogrun eval` drives, and the life's reference trip
        learner.trip(learn=False, on_step=tracer(learned, summary))
        rational_reference(config, on_step=tracer(alone, reference))
    finally:
        learner.close()
    learned, alone, world = np.array(learned), np.array(alone), reference.pop("world")
    summary.pop("world")
    S = learner.base.safety_set
    bound = float(S.lower[S.names.index("d_min")])
    widest = world.widest_route()
    draw(args.out, world, learned, alone,
         f"{args.run} after {learner.trips} trips: learned policy (evaluation) and the "
         f"Rational-Agent alone\nwidest route {widest:.2f} m from bark; the safety set asks "
         f"d_min ≥ {bound:.2f} m")
    print(f"the forest's widest route home -> goal keeps {widest:.2f} m from the nearest tree "
          f"(World.widest_route); the safety set asks d_min >= {bound:.2f} m")
    for name, s, path in (("learned policy", summary, learned),
                          ("Rational-Agent alone", reference, alone)):
        print(f"{name}: goal {s['goal_reached']}, time to goal {s['time_to_goal']}, collisions "
              f"{s['collisions']}, dead zones {s['dead_zone_encounters']}, closest tree "
              f"{s['min_obstacle_distance']:.2f} m, Rational-Agent in control "
              f"{100 * path[:, 2].mean():.0f}% of steps, end at ({path[-1, 0]:.1f}, "
              f"{path[-1, 1]:.1f})")
    print(f"wrote {args.out}")
    return {"learned": summary, "alone": reference, "widest_route": widest, "bound": bound}


if __name__ == "__main__":
    main()
