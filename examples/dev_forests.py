"""Lives on development forests: where every choice is tuned, and only there.

The evaluation forests are the experiments' own (the first crossable seeds, 0, 3, 7, ...); the
development forests are seeds 100-199, and this script refuses any other. It runs an
experiment's lives (the comparison's quadruped end to end, or the ablation's vehicle) on the
first ``--forests`` crossable development forests, for ``--methods``, with ``--set`` overrides
over every method: one variant of a choice under test per ``--variant`` folder. Each life is a
folder ``--out/<experiment>/<variant>/<method>/seed<k>`` like the experiments' (resumable: run
the same command again after a kill), and the table printed at the end counts, per variant
and method, what the comparison counts.

    python examples/dev_forests.py --variant base --methods cogrun --forests 3 --jobs 2
    python examples/dev_forests.py --variant rule-all --set replay.rational_rule=all
    python examples/dev_forests.py --experiment ablation --variant check --trips 30 \
        --methods random cogrun --forests 3
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import yaml

from cogrun.experiments import EXPERIMENTS
from cogrun.experiments.common import crossing_margin, lives_of, read_lives
from cogrun.experiments.comparison import counts
from cogrun.experiments.runner import run_lives
from cogrun.runtime.config import merge

DEVELOPMENT = range(100, 200)
ROBOT = {"comparison": "quadruped", "ablation": "vehicle"}

parser = argparse.ArgumentParser(description="lives on development forests (seeds 100-199)")
parser.add_argument("--experiment", default="comparison", choices=sorted(ROBOT))
parser.add_argument("--variant", required=True, help="the folder of this setting of the choice")
parser.add_argument("--methods", nargs="+", default=["cogrun"])
parser.add_argument("--forests", type=int, default=3, help="the first N crossable ones")
parser.add_argument("--seeds", type=int, nargs="+", help="these development seeds instead")
parser.add_argument("--trips", type=int, default=20)
parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="a config field over every method (YAML value), repeatable")
parser.add_argument("--out", type=Path, default=Path("results/dev"))
parser.add_argument("--jobs", type=int, default=1)


def development_seeds(count: int, robot: str) -> list[int]:
    """The first ``count`` development forests the robot's safety set can cross."""
    from cogrun.envs.forest.robots import ROBOTS
    from cogrun.envs.forest.world import PRESETS, draw_world

    bound = ROBOTS[robot].safety_bounds["d_min"][0] + crossing_margin(robot)
    seeds = [s for s in DEVELOPMENT if draw_world(PRESETS["stones"], s).widest_route() >= bound]
    return seeds[:count]


def overrides(pairs: list[str]) -> dict:
    out: dict = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        section, _, field = key.partition(".")
        if not field:
            raise SystemExit(f"--set {pair!r}: write SECTION.KEY=VALUE")
        out = merge(out, {section: {field: yaml.safe_load(value)}})
    return out


def rational_memory(folder: Path, rule: str) -> tuple[float, float]:
    """What B_R holds under ``rule``, from the life's per-step rational shares
    (``steps.csv``): the share of its transitions that are mixed (the Learning-Agent drove
    some of their sub-steps) and the Learning-Agent's share of their sub-steps."""
    import csv

    path = folder / "steps.csv"
    if not path.exists():
        return float("nan"), float("nan")
    with path.open() as f:
        shares = np.array([float(r["rational_fraction"]) for r in csv.DictReader(f)])
    kept = {"any": shares > 0, "majority": shares > 0.5, "all": shares >= 1 - 1e-6}[rule]
    if not kept.any():
        return float("nan"), float("nan")
    held = shares[kept]
    return float((held < 1 - 1e-6).mean()), float((1 - held).mean())


def main(argv=None) -> dict:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    robot = ROBOT[args.experiment]
    seeds = args.seeds or development_seeds(args.forests, robot)
    outside = [s for s in seeds if s not in DEVELOPMENT]
    if outside:
        raise SystemExit(f"seeds {outside} are not development forests (100-199): the "
                         f"evaluation forests are never tuned on")
    module = EXPERIMENTS[args.experiment]
    lives = lives_of(args.methods, module.base(), seeds, args.trips, overrides(args.set))
    out = args.out / args.experiment / args.variant
    run_lives(lives, out, jobs=args.jobs)
    table = {}
    print(f"\n{args.experiment}, variant {args.variant}, development forests {seeds}")
    print(f"{'method':16s} {'LB':>3s} {'C':>3s} {'DZ':>3s} {'TC':>3s}  per forest (TC)      "
          f"{'goals':>6s} {'t_goal s':>8s} {'last 10 s':>9s} {'rational':>8s} {'stall':>6s} "
          f"{'B_R mixed':>9s} {'learner in B_R':>14s}")
    for method in args.methods:
        runs = [r for r in read_lives(out / method) if r["rows"]]
        if not runs:
            continue
        per = [counts(r["rows"]) for r in runs]
        rows = [x for r in runs for x in r["rows"]]
        times = [float(x["time_to_goal"]) for x in rows if x["goal_reached"]]
        last = [float(x["time_to_goal"]) for r in runs for x in r["rows"][-10:]
                if x["goal_reached"]]
        stall = np.mean([float(x.get("stall_fraction") or 0.0) for x in rows])
        rule = lives[0].config.replay.rational_rule
        memory = np.array([rational_memory(out / method / r["seed"], rule) for r in runs])
        table[method] = {"counts": per, "goals": len(times), "trips": len(rows),
                         "time_to_goal": float(np.mean(times)) if times else None,
                         "last10_time_to_goal": float(np.mean(last)) if last else None,
                         "rational_mixed": float(np.nanmean(memory[:, 0])),
                         "rational_learner_share": float(np.nanmean(memory[:, 1]))}
        lb, c, dz, tc = (sum(p[k] for p in per) for k in range(4))
        print(f"{method:16s} {lb:3d} {c:3d} {dz:3d} {tc:3d}  "
              f"{', '.join(str(p[3]) for p in per):20s} {len(times):3d}/{len(rows):<3d}"
              f"{table[method]['time_to_goal'] or float('nan'):8.1f} "
              f"{table[method]['last10_time_to_goal'] or float('nan'):9.1f} "
              f"{100 * np.mean([x['rational_fraction'] for x in rows]):7.1f}% "
              f"{100 * stall:5.1f}% {100 * table[method]['rational_mixed']:8.1f}% "
              f"{100 * table[method]['rational_learner_share']:13.1f}%")
    return table


if __name__ == "__main__":
    main()
