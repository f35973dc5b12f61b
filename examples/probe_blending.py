"""A trained CogRun life's policy with other blending bands, without learning: what η costs.

``ForestNav.blending_envelope(band)`` makes η rise from 0 to 1 within ``band`` metres of the
``d_min`` bound, and the life trains with 1 m (``BLEND_BAND``). In a forest that band covers
most of the route, so about two thirds of the applied action can be the experience action (the
Rational-Agent's), and the robot drives at the navigator's pace. This drives a trained life's
actor and rational memory as ``cogrun eval`` does (no noise, nothing stored, no update, the
Coordinator guarding every fast step): ``--trips`` trips with each band, then with the actor
alone (η = 0). It prints goals, time to goal, mean η, the Rational-Agent's share, collisions,
losses of balance and dead zones per band, and writes ``probe_blending.json`` in the run folder.
The life itself is not changed. This is a probe of one trained policy, not a life trained with
another band.

    python examples/probe_blending.py --run results/comparison/cogrun/seed0 --bands 1 0.5 0.25
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictSequential

from cogrun.runtime import RunConfig
from cogrun.runtime.loop import RuntimeLife

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--run", type=Path, required=True, help="a trained life's folder (blending)")
parser.add_argument("--bands", type=float, nargs="+", default=[1.0, 0.5, 0.25],
                    help="blending bands in metres beyond the d_min bound")
parser.add_argument("--trips", type=int, default=1, help="evaluation trips per band")


def summarise(rows: list[dict]) -> dict:
    times = [r["time_to_goal"] for r in rows if r["goal_reached"]]
    return {
        "trips": len(rows),
        "goals": len(times),
        "time_to_goal_s": float(np.mean(times)) if times else None,
        "mean_eta": float(np.mean([r["mean_eta"] for r in rows])),
        "rational": float(np.mean([r["rational_fraction"] for r in rows])),
        "collisions": int(sum(r["collisions"] for r in rows)),
        "loss_of_balance": int(sum(bool(r["loss_of_balance"]) for r in rows)),
        "dead_zone_trips": int(sum(r["dead_zone_encounters"] > 0 for r in rows)),
    }


def main(argv=None) -> dict[str, dict]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(1)
    config = RunConfig.load(args.run / "config.yaml")
    if not config.agent.blend:
        raise SystemExit(f"{args.run} is a life without blending (agent.blend is false)")
    if config.env.name != "forest-nav":
        raise SystemExit(f"{args.run} is a {config.env.name} life; the bands are ForestNav's")
    if any(not b > 0 for b in args.bands):
        raise SystemExit(f"bands must be > 0 m, got {args.bands}")
    learner = RuntimeLife(config, args.run, resume=True, record=False)
    blended = learner.policy[0]
    trained_band = blended.envelope
    table: dict[str, dict] = {}
    try:
        for band in args.bands:
            blended.envelope = learner.base.blending_envelope(band=band)
            rows = [learner.trip(learn=False) for _ in range(args.trips)]
            table[f"band {band:g} m"] = summarise(rows)
        learner.policy = TensorDictSequential(learner.actor)  # η = 0: the actor alone
        table["actor alone"] = summarise([learner.trip(learn=False) for _ in range(args.trips)])
    finally:
        blended.envelope = trained_band
        learner.close()
    print(f"{args.run} after {learner.trips} trips; {args.trips} evaluation trip(s) per row")
    print(f"{'policy':>14s} {'goals':>5s} {'t_goal s':>8s} {'mean eta':>8s} {'rational':>8s} "
          f"{'coll':>4s} {'fell':>4s} {'DZ':>3s}")
    for name, row in table.items():
        t = "-" if row["time_to_goal_s"] is None else f"{row['time_to_goal_s']:.1f}"
        print(f"{name:>14s} {row['goals']:>5d} {t:>8s} {row['mean_eta']:>8.2f} "
              f"{100 * row['rational']:>7.1f}% {row['collisions']:>4d} "
              f"{row['loss_of_balance']:>4d} {row['dead_zone_trips']:>3d}")
    (args.run / "probe_blending.json").write_text(json.dumps(table, indent=1))
    return table


if __name__ == "__main__":
    main()
