"""A life's checkpoint: TorchRL's full-size storage checkpoint against the compact one.

A life checkpoints its ``DualReplayBuffer`` after every trip (:mod:`cogrun.runtime.checkpoint`:
the files, their SHA-256 manifest, fsync). The paper's buffers hold ``capacity = 10⁶`` items
each, and a 20-trip comparison life fills about 2.4% of the learning buffer (23,659 items in
run 5's CogRun seed 0). This prints, for the quadruped's row layout (the comparison's keys and
widths) at several fill levels, the bytes written and the seconds to write and to read back a
checkpoint with TorchRL's ``TensorStorageCheckpointer`` (the whole preallocated storage) and
with :class:`~cogrun.replay.CompactStorageCheckpointer` (the filled rows), and their ratio.

    python benchmarks/bench_checkpoint.py                   # capacity 10^6, fills 2.4/10/50%
    python benchmarks/bench_checkpoint.py --capacity 100000 --fills 0.05
"""

from __future__ import annotations

import argparse
import logging
import shutil
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from cogrun.replay import CompactStorageCheckpointer, DualReplayBuffer
from cogrun.runtime.checkpoint import read_checkpoint, write_checkpoint

parser = argparse.ArgumentParser(description="checkpoint size and time, full-size vs compact")
parser.add_argument("--capacity", type=int, default=1_000_000, help="items per buffer")
parser.add_argument("--fills", type=float, nargs="+", default=[0.024, 0.1, 0.5],
                    help="fractions of the capacity written (rational share: a quarter)")

# the quadruped's stored transition (float widths; flags are one bool each)
FLOATS = {"observation": 38, "state": 12, "perception": 24, "safety_state": 4, "action": 6,
          "action_actor": 6, "action_experience": 6, "action_learning": 6,
          "action_applied": 6, "param": 6, "eta": 1, "rational_fraction": 1}
FLAGS = ["done", "terminated", "truncated", "rational", "fault", "emergency"]
TERMS = ["sta", "pathsafety", "goaldistance", "velocity", "jerk", "fall",
         "rational_activation"]


def transitions(n: int, rational_every: int = 4) -> TensorDict:
    def block() -> dict:
        part = {k: torch.randn(n, w) for k, w in FLOATS.items()}
        part.update({k: torch.zeros(n, 1, dtype=torch.bool) for k in FLAGS})
        part["reward_terms"] = {k: torch.randn(n, 1) for k in TERMS}
        return part
    data = {**block(), "next": {**block(), "reward": torch.randn(n, 1)}}
    data["next"]["rational"] = (torch.arange(n) % rational_every == 0).unsqueeze(-1)
    return TensorDict(data, [n])


def dual(capacity: int, compact: bool) -> DualReplayBuffer:
    rb = DualReplayBuffer(capacity, 192, 64)
    if not compact:  # TorchRL's own checkpointer, the whole preallocated storage
        for buffer in (rb.learning, rb.rational):
            buffer.storage.checkpointer = None
    else:
        assert isinstance(rb.learning.storage.checkpointer, CompactStorageCheckpointer)
    return rb


def measure(capacity: int, items: int, compact: bool, root: Path) -> tuple[float, float, float]:
    """(GB written, seconds to write the checkpoint, seconds to read it back)."""
    rb = dual(capacity, compact)
    for start in range(0, items, 50_000):
        rb.extend(transitions(min(50_000, items - start)))
    run = root / ("compact" if compact else "full")
    t0 = time.perf_counter()
    path = write_checkpoint(run, {"trip": 1}, lambda f: rb.dumps(f / "replay"))
    t_write = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e9
    fresh = dual(capacity, compact)
    t0 = time.perf_counter()
    read_checkpoint(run)
    fresh.loads(path / "replay")
    t_read = time.perf_counter() - t0
    assert len(fresh.learning) == len(rb.learning) and len(fresh.rational) == len(rb.rational)
    assert (fresh.learning[:] == rb.learning[:]).all()
    shutil.rmtree(run)
    return size, t_write, t_read


def main(argv: list[str] | None = None) -> list[dict[str, float]]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    print(f"capacity {args.capacity} per buffer; checkpoint = files + SHA-256 manifest + fsync")
    print(f"{'fill':>6} {'items':>8} | {'full GB':>8} {'write s':>8} {'read s':>7} | "
          f"{'compact GB':>10} {'write s':>8} {'read s':>7} | {'size ratio':>10} "
          f"{'write ratio':>11}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for fill in args.fills:
            items = max(2, int(fill * args.capacity))
            full = measure(args.capacity, items, False, Path(tmp))
            compact = measure(args.capacity, items, True, Path(tmp))
            print(f"{fill:>6.1%} {items:>8} | {full[0]:>8.3f} {full[1]:>8.2f} {full[2]:>7.2f} | "
                  f"{compact[0]:>10.3f} {compact[1]:>8.2f} {compact[2]:>7.2f} | "
                  f"{full[0] / compact[0]:>10.1f} {full[1] / compact[1]:>11.1f}")
            rows.append({"items": items, "full_gb": full[0], "compact_gb": compact[0],
                         "full_write_s": full[1], "compact_write_s": compact[1]})
    return rows


if __name__ == "__main__":
    main()
