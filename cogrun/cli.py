"""The ``cogrun`` command: ``cogrun train`` (a runtime-learning life) and ``cogrun eval``.

    cogrun train --env forest-nav --robot vehicle --episodes 60 --seed 0 --run-dir runs/NAME
    cogrun train --run-dir runs/NAME --resume        # continue the same life after a crash
    cogrun train --run-dir runs/NAME --resume --episodes 80   # ... and make it longer
    cogrun train --config my.yaml --set agent.actor_lr=3e-4 --set replay.sampler=random
    cogrun eval --run runs/NAME --episodes 5          # the learned policy, no noise, no learning
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import yaml

from cogrun.runtime.checkpoint import CheckpointError
from cogrun.runtime.config import ENVS, RunConfig

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cogrun",
                                     description="CogRun: safe runtime learning. Train a life "
                                                 "(trips of acting and learning), evaluate it.",
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:]))
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="run (or resume) a runtime-learning life",
                           description="Trips of acting and learning, the SafetyCoordinator "
                                       "guarding every fast step; a checkpoint after each "
                                       "trip (config.yaml, metrics.csv, summary.json and the "
                                       "checkpoint in the run folder).")
    train.add_argument("--config", type=Path, help="a YAML RunConfig (defaults: the paper's)")
    train.add_argument("--env", choices=ENVS, help="environment (env.name)")
    train.add_argument("--robot", help="forest-nav robot: vehicle or quadruped (env.robot)")
    train.add_argument("--world", help="forest-nav world preset (env.world)")
    train.add_argument("--episodes", type=int, help="trips in the life (loop.episodes)")
    train.add_argument("--seed", type=int, help="seed of the life (seed)")
    train.add_argument("--run-dir", type=Path,
                       help="run folder (default: runs/<env>-<robot>-<seed>-<time>)")
    train.add_argument("--resume", action="store_true",
                       help="continue the life in --run-dir from its checkpoint")
    train.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override one config field (YAML value), repeatable")
    evaluate = sub.add_parser("eval", help="drive a trained run's policy without learning")
    evaluate.add_argument("--run", type=Path, required=True, help="the run folder")
    evaluate.add_argument("--episodes", type=int, default=3, help="trips to drive")
    return parser


def _config(args) -> RunConfig:
    if args.resume:
        if args.run_dir is None:
            raise SystemExit("cogrun train --resume needs --run-dir (the life to continue)")
        if args.config or args.set or any(getattr(args, f) is not None for f in (
                "env", "robot", "world", "seed")):
            raise SystemExit("cogrun train --resume continues a life with its own config: "
                             "only --episodes may change")
        config = RunConfig.load(args.run_dir / "config.yaml")
        if args.episodes is not None:
            config.loop.episodes = args.episodes
        return config.validate()
    data = {} if args.config is None else (yaml.safe_load(args.config.read_text()) or {})
    for flag, section, key in (("env", "env", "name"), ("robot", "env", "robot"),
                               ("world", "env", "world"), ("episodes", "loop", "episodes")):
        value = getattr(args, flag)
        if value is not None:
            data.setdefault(section, {})[key] = value
    if args.seed is not None:
        data["seed"] = args.seed
    for item in args.set:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise SystemExit(f"--set expects SECTION.KEY=VALUE, got {item!r}")
        path, value = item.split("=", 1)
        section, key = path.split(".", 1)
        data.setdefault(section, {})[key] = yaml.safe_load(value)
    return RunConfig.from_dict(data)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    from cogrun.runtime.loop import RuntimeLearner

    try:
        if args.command == "train":
            config = _config(args)
            run_dir = args.run_dir or Path("runs") / (
                f"{config.env.name}-{config.env.robot}-{config.seed}-"
                f"{time.strftime('%Y%m%d-%H%M%S')}")
            learner = RuntimeLearner(config, run_dir, resume=args.resume)
            print(f"run folder: {run_dir} (trip {learner.trips} of {config.loop.episodes})")
            while learner.trips < config.loop.episodes:
                row = learner.trip()
                print(f"trip {row['trip']:3d}: return {row['return']:10.2f}  rational "
                      f"{100 * row['rational_fraction']:5.1f}%  collisions "
                      f"{row['collisions']}  fell {int(row['loss_of_balance'])}  goal "
                      f"{int(row['goal_reached'])}  updates {row['updates']}  "
                      f"{row['wall_seconds']:.1f} s", flush=True)
            learner.run()  # the final checkpoint and summary.json
            print(f"done: {learner.trips} trips, {learner.steps} steps, {learner.updates} "
                  f"updates; {run_dir / 'metrics.csv'}, {run_dir / 'summary.json'}")
        else:
            config = RunConfig.load(args.run / "config.yaml")
            learner = RuntimeLearner(config, args.run, resume=True)
            rows = [learner.trip(learn=False) for _ in range(args.episodes)]
            for i, row in enumerate(rows, 1):
                print(f"eval trip {i}: return {row['return']:.2f}, rational "
                      f"{100 * row['rational_fraction']:.1f}%, collisions {row['collisions']}, "
                      f"goal {int(row['goal_reached'])}, time to goal {row['time_to_goal']}")
            (args.run / "eval.json").write_text(json.dumps(rows, indent=1, default=str))
    except (ValueError, FileExistsError, FileNotFoundError, CheckpointError) as err:
        print(f"cogrun: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
