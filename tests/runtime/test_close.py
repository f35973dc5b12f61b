"""A closed life holds nothing of the process's: no multiprocessing semaphore left for the
resource tracker to report as leaked, whichever way the process then ends."""

from __future__ import annotations

import subprocess
import sys

LIVES = """
import logging, os, sys, tempfile, threading
from cogrun.runtime import RunConfig
from cogrun.runtime.loop import RuntimeLife

logging.getLogger("torchrl").setLevel(logging.WARNING)
for learner in ("sync", "thread", "process"):
    cfg = RunConfig.from_dict({"env": {"name": "cartpole", "max_steps": 20},
                               "agent": {"hidden": [8]},
                               "replay": {"batch_size": 8, "capacity": 100},
                               "loop": {"trips": 1, "warmup_steps": 4, "learner": learner,
                                        "record": False}})
    life = RuntimeLife(cfg, tempfile.mkdtemp())
    life.run()
    held = getattr(life.update_place, "worker", None)  # (kept: close() alone must end it)
    life.close()
    batch = life.replay.sample()  # (the buffers stay readable after it)
    feeders = [t for t in threading.enumerate() if "Feeder" in t.name]  # (each holds 2)
    print(learner, life.trips, batch.batch_size[0] == 8, len(feeders), flush=True)
sys.stderr.flush()
os._exit(0)  # (multiprocessing's exit finalizers never run: close() must have freed it all)
"""


def test_a_closed_life_leaks_no_semaphore_with_any_learner():
    """TorchRL's storages and writers count in multiprocessing semaphores (5 a buffer, 10 for
    the dual buffers; the learner process adds its queues and shared values): close() frees
    each, where the interpreter's exit used to, and the buffers stay readable. No queue's
    feeder thread outlives close(): one still running at the exit holds its queue's two
    semaphores, and whether it has ended by then is up to the machine's load."""
    out = subprocess.run([sys.executable, "-c", LIVES], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["sync", "1", "True", "0", "thread", "1", "True", "0",
                                  "process", "1", "True", "0"]
    assert "leaked semaphore" not in out.stderr, out.stderr
