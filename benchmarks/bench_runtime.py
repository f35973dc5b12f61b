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
import itertools
import logging
import statistics
import tempfile
import time

import torch

from cogrun.runtime import RunConfig
from cogrun.runtime.loop import RuntimeLife

parser = argparse.ArgumentParser(description="runtime learning benchmark")
parser.add_argument("--steps", type=int, default=1200, help="learning steps per trip")
parser.add_argument("--warmup", type=int, default=256, help="transitions before updates")
parser.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
parser.add_argument("--batch", type=int, default=256)
parser.add_argument("--threads", type=int, default=0,
                    help="torch threads of every row (0: torch's default; 1: as an "
                         "experiment's life runs, with taskset -c 0 for one core)")
parser.add_argument("--life", default=None,
                    help="a life's folder with a checkpoint (e.g. results/dev/ablation/check/"
                         "cogrun/seed100): time the dual draw on its buffers")


class Breakdown:
    """Exclusive wall time per category: each wrapped call's time, less the wrapped calls
    inside it (a call stack), so nothing is counted twice. ~1 µs per wrapped call."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._stack: list[list[float]] = []

    def wrap(self, owner, name: str, category: str) -> None:
        inner = getattr(owner, name)

        def timed(*args, **kwargs):
            self._stack.append([0.0])
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                children = self._stack.pop()[0]
                self.seconds[category] = self.seconds.get(category, 0.0) + elapsed - children
                if self._stack:
                    self._stack[-1][0] += elapsed

        setattr(owner, name, timed)


def mlp_flops(sizes: list[int], batch: int) -> int:
    """Multiply-adds of one forward pass of an MLP through ``sizes``, counted as 2 FLOPs."""
    return sum(2 * batch * a * b for a, b in itertools.pairwise(sizes))


def breakdown(args, folder: str) -> dict[str, float]:
    """One sync-mode trip (the updates in the acting thread, one per step), its wall time split
    into physics, scans, the coordinator and navigator, BlendedActor, the sampler draws, the
    gradient step and the rest (bookkeeping, recording off)."""
    import mujoco
    from torchrl.envs import TransformedEnv

    from cogrun.envs.forest import ForestNav
    from cogrun.envs.forest.sensing import Rangefinder
    from cogrun.envs.transforms.coordinator import SafetyCoordinator
    from cogrun.modules.blended import BlendedActor
    from cogrun.navigation import CBFNavigator
    from cogrun.replay.dual import DualReplayBuffer
    from cogrun.runtime.learner import DDPGLearner

    life = learner(args, "sync", 1, folder)
    clock = Breakdown()
    saved = [(mujoco, "mj_step"), (mujoco, "mj_multiRay")]
    originals = [(o, n, getattr(o, n)) for o, n in saved]
    classes = [(SafetyCoordinator, "supervise", "coordinator + navigator"),
               (CBFNavigator, "control", "coordinator + navigator"),
               (Rangefinder, "scan", "scans"),
               (BlendedActor, "forward", "BlendedActor (actor, blend)"),
               (BlendedActor, "experience", "sampler draws (rational, acting)"),
               (DualReplayBuffer, "sample", "sampler draws (dual batch, update)"),
               (DDPGLearner, "update", "gradient step"),
               (DualReplayBuffer, "extend", "replay writes"),
               (ForestNav, "_step", "ForestNav step (its own Python)"),
               (TransformedEnv, "step", "TorchRL env step plumbing")]
    originals += [(c, n, c.__dict__.get(n)) for c, n, _ in classes]
    clock.wrap(mujoco, "mj_step", "physics")
    clock.wrap(mujoco, "mj_multiRay", "scans")
    for cls, name, category in classes:
        clock.wrap(cls, name, category)
    try:
        start = time.perf_counter()
        row = life.trip()
        wall = time.perf_counter() - start
    finally:
        for owner, name, value in originals:
            if value is None:  # inherited: drop the wrapper
                delattr(owner, name)
            else:
                setattr(owner, name, value)
    life.close()
    steps = row["steps"]
    out = {k: 1e3 * v / steps for k, v in clock.seconds.items()}
    out["the loop's bookkeeping (stats, rows, policy plumbing)"] = \
        1e3 * wall / steps - sum(out.values())
    out["_steps"], out["_updates"] = steps, row["updates"]
    return out


def life_draws(folder: str, repeats: int = 40) -> dict[str, float]:
    """The dual draw on a life's own buffers (its latest checkpoint), ranked against the
    learning buffer's newest ``repeats`` transitions in turn, as the robot wrote them (the
    query moves one step per draw): as the checkpoint stored them (every key), and rewritten
    with the keys a life now stores (``STORED_KEYS``), interleaved."""
    from pathlib import Path

    from cogrun.runtime.checkpoint import latest_checkpoint
    from cogrun.runtime.learner import STORED_KEYS, make_replay

    run = Path(folder)
    config = RunConfig.load(run / "config.yaml")
    with tempfile.TemporaryDirectory(prefix="cogrun-bench-") as scratch:
        full = make_replay(config, Path(scratch) / "a")
        full.keys = None  # as the checkpoint holds them
        full.loads(latest_checkpoint(run) / "replay")
        lean = make_replay(config, Path(scratch) / "b")
        for name in ("learning", "rational"):  # not full rings: slot order is write order
            rb = getattr(full, name)
            getattr(lean, name).extend(rb.storage[torch.arange(len(rb))].select(*STORED_KEYS))
        learning = full.learning
        newest = int(learning.sampler._write_step.argmax())  # (the slot of the newest write)
        slots = [(newest - repeats + 1 + i) % len(learning) for i in range(repeats)]
        times: dict[str, list[float]] = {"full": [], "lean": []}
        anchored = 0
        for replay in (full, lean):
            replay.sample()
        for slot in slots:
            query = learning.storage[slot]
            for name, replay in (("full", full), ("lean", lean)):
                replay.set_query(query)
                start = time.perf_counter()
                replay.sample()
                times[name].append(1e3 * (time.perf_counter() - start))
            anchored += lean.learning.sampler.last_pass == "anchored"
        leaves = len(list(learning.storage[0].keys(True, True)))
    return {"draw_ms": statistics.median(times["lean"]),
            "draw_all_keys_ms": statistics.median(times["full"]),
            "anchored": anchored / repeats, "learning": len(learning),
            "rational": len(full.rational), "leaves": leaves}


def matmul_gflops(repeats: int = 20) -> float:
    """What this process's torch threads compute: float32 matrix products of the MLP's size."""
    a, b = torch.randn(256, 512), torch.randn(512, 512)
    a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    seconds = (time.perf_counter() - start) / repeats
    return 2 * 256 * 512 * 512 / seconds / 1e9


def learner(args, mode: str, updates_per_step: int, folder: str) -> RuntimeLife:
    cfg = RunConfig.from_dict({
        "env": {"name": "forest-nav", "robot": "vehicle", "max_steps": args.steps},
        "agent": {"hidden": args.hidden},
        "replay": {"capacity": 100_000, "batch_size": args.batch},
        "loop": {"trips": 1, "warmup_steps": args.warmup, "learner": mode,
                 "updates_per_step": updates_per_step, "record": False,
                 "torch_threads": args.threads}})
    return RuntimeLife(cfg, tempfile.mkdtemp(prefix="run-", dir=folder))


MODES = (("acting alone", "sync", 0), ("learner thread", "thread", 1),
         ("learner process", "process", 1), ("updates in the acting thread", "sync", 1))


def main(argv=None) -> dict[str, dict]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = {}
    scratch = tempfile.TemporaryDirectory(prefix="cogrun-bench-")  # run folders, removed after
    threads = torch.get_num_threads()
    for name, mode, ups in MODES:
        torch.set_num_threads(threads)  # (the process learner's acting side takes one)
        life = learner(args, mode, ups, scratch.name)
        if mode == "process":
            life.update_place.process()  # its start-up (a spawned interpreter) is not the trip's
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
                life.learner.optim_actor.step()
                life.learner.optim_critic.step()
                life.learner.optim_actor.zero_grad()
                life.learner.optim_critic.zero_grad()
                sample_ms.append(1e3 * (t1 - t0))
                step_ms.append(1e3 * (time.perf_counter() - t1))
            rows["update split"] = {"sample_ms": statistics.median(sample_ms),
                                    "gradient_ms": statistics.median(step_ms),
                                    "threads": torch.get_num_threads()}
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
    share = split["sample_ms"] / (split["sample_ms"] + split["gradient_ms"])
    print(f"one update: draw the batch {split['sample_ms']:.1f} ms + gradient step "
          f"{split['gradient_ms']:.1f} ms (the draw {100 * share:.0f}% of an update; target "
          f"<= 10%, issue 17; before 6.1 ms, 31% on a comparison life's buffers)")

    if args.life:
        d = life_draws(args.life)
        rows["life draw"] = d
        print(f"the dual draw on {args.life}'s buffers ({d['learning']} learning, "
              f"{d['rational']} rational items), the query moving along its last steps: "
              f"{d['draw_ms']:.2f} ms with the keys a life stores, "
              f"{100 * d['draw_ms'] / split['gradient_ms']:.0f}% of the gradient step above "
              f"({100 * d['anchored']:.0f}% of draws from the anchor); "
              f"{d['draw_all_keys_ms']:.2f} ms with all {d['leaves']} leaves stored")

    # the gradient step against what the same threads compute, from the FLOPs
    obs, act = life.base.observation_spec["observation"].shape[-1], life.base.action_spec.shape[-1]
    actor = mlp_flops([obs, *args.hidden, act], args.batch)
    critic = mlp_flops([obs + act, *args.hidden, 1], args.batch)
    # DDPG: target actor + target critic + critic forward, the critic's backward (2x), the
    # actor forward, the critic on its action, and both backward (2x): 4 actor + 7 critic
    flops = 4 * actor + 7 * critic
    torch.set_num_threads(split["threads"])
    gflops = matmul_gflops()
    achieved = flops / (split["gradient_ms"] / 1e3) / 1e9
    rows["flops"] = {"update_gflop": flops / 1e9, "achieved_gflops": achieved,
                     "matmul_gflops": gflops}
    print(f"gradient step ({split['threads']} thread(s)): about {flops / 1e9:.2f} GFLOP, "
          f"{achieved:.1f} GFLOP/s against {gflops:.1f} GFLOP/s for a plain float32 matrix "
          f"product [256x512]@[512x512] on the same threads ({100 * achieved / gflops:.0f}%)")

    with tempfile.TemporaryDirectory(prefix="cogrun-bench-") as folder:
        parts = breakdown(args, folder)
    rows["breakdown"] = parts
    total = sum(v for k, v in parts.items() if not k.startswith("_"))
    print(f"\none learning step, sync learner ({int(parts['_steps'])} steps, "
          f"{int(parts['_updates'])} updates): {total:.1f} ms")
    for name, value in sorted(parts.items(), key=lambda kv: -kv[1]):
        if not name.startswith("_"):
            print(f"  {name:42s} {value:6.2f} ms  {100 * value / total:4.1f}%")
    return rows


if __name__ == "__main__":  # (the learner process is spawned: it re-imports this file)
    main()
