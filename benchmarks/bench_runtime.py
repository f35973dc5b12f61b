"""Runtime learning speed: acting with and without the learner, and where an update's time goes.

One run prints, for ForestNav's vehicle with the paper's networks (MLP [512, 256, 128], batch
256) and cognitive sampling in both buffers:

* acting alone (no learning): env steps/s, p99 step time, control-deadline misses (a learning
  step slower than its 50 ms period);
* the same with the learner thread beside it (``loop.learner="thread"``, at most one update
  per step), with the learner in a worker process (``"process"``, its own core) and with the
  updates in the acting thread (``"sync"``): the ratio of steps/s to acting alone, the
  deadline misses, updates/s;
* one update split into drawing the dual-buffer batch and the gradient step.

    python benchmarks/bench_runtime.py --steps 1200
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time

import torch

from cogrun.runtime import RunConfig
from cogrun.runtime.loop import RuntimeLearner

parser = argparse.ArgumentParser(description="runtime learning benchmark")
parser.add_argument("--steps", type=int, default=1200, help="learning steps per trip")
parser.add_argument("--warmup", type=int, default=256, help="transitions before updates")
parser.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
parser.add_argument("--batch", type=int, default=256)


def learner(args, mode: str, updates_per_step: int, folder: str) -> RuntimeLearner:
    cfg = RunConfig.from_dict({
        "env": {"name": "forest-nav", "robot": "vehicle", "max_steps": args.steps},
        "agent": {"hidden": args.hidden},
        "replay": {"capacity": 100_000, "batch_size": args.batch},
        "loop": {"episodes": 1, "warmup_steps": args.warmup, "learner": mode,
                 "updates_per_step": updates_per_step, "record": False}})
    return RuntimeLearner(cfg, tempfile.mkdtemp(prefix="run-", dir=folder))


MODES = (("acting alone", "sync", 0), ("learner thread", "thread", 1),
         ("learner process", "process", 1), ("updates in the acting thread", "sync", 1))


def main(argv=None) -> dict[str, dict]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    rows = {}
    scratch = tempfile.TemporaryDirectory(prefix="cogrun-bench-")  # run folders, removed after
    threads = torch.get_num_threads()
    for name, mode, ups in MODES:
        torch.set_num_threads(threads)  # (the process learner's acting side takes one)
        life = learner(args, mode, ups, scratch.name)
        if mode == "process":
            life._learner_process()  # its start-up (a spawned interpreter) is not the trip's
        row = life.trip()
        row["torch_threads"] = torch.get_num_threads()
        life.close()
        rows[name] = row
        if name == "learner thread":
            sample_ms, step_ms = [], []
            for _ in range(20):  # the split of one update, on the data just collected
                t0 = time.perf_counter()
                batch = life.replay.sample()
                t1 = time.perf_counter()
                out = life.loss(batch)
                (out["loss_actor"] + out["loss_value"]).backward()
                life.optim_actor.step()
                life.optim_critic.step()
                life.optim_actor.zero_grad()
                life.optim_critic.zero_grad()
                sample_ms.append(1e3 * (t1 - t0))
                step_ms.append(1e3 * (time.perf_counter() - t1))
            rows["update split"] = {"sample_ms": statistics.median(sample_ms),
                                    "gradient_ms": statistics.median(step_ms)}
    scratch.cleanup()
    alone = rows["acting alone"]["control_hz"]
    print(f"ForestNav vehicle, {args.steps} learning steps per trip, MLP {args.hidden}, batch "
          f"{args.batch}; torch threads of the acting process per row")
    for name, _, _ in MODES:
        r = rows[name]
        print(f"{name:30s} {r['control_hz']:7.1f} steps/s ({r['control_hz'] / alone:4.2f}x "
              f"alone)  p99 step {r['step_ms_p99']:6.1f} ms  deadline misses "
              f"{r['deadline_misses']:4d}/{r['steps']}  updates {r['updates']:4d} "
              f"({r['updates_per_s']:.1f}/s)  threads {r['torch_threads']}")
    split = rows["update split"]
    print(f"one update: draw the batch {split['sample_ms']:.1f} ms + gradient step "
          f"{split['gradient_ms']:.1f} ms")
    return rows


if __name__ == "__main__":  # (the learner process is spawned: it re-imports this file)
    main()
