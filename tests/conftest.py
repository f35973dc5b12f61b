"""Test configuration: reproducible property tests (the same examples on every run and in CI);
`pytest --hypothesis-profile=explore` draws fresh ones."""

from __future__ import annotations

import logging
import os
import tempfile

from hypothesis import settings

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display
# solved envelope programs (cogrun.safety.solved) in a folder of this run, shared by its xdist
# workers and the processes they start, never the user's cache
if "PYTEST_XDIST_WORKER" not in os.environ or "COGRUN_CACHE_DIR" not in os.environ:
    os.environ["COGRUN_CACHE_DIR"] = tempfile.mkdtemp(prefix="cogrun-test-cache-")

settings.register_profile("reproducible", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, max_examples=200)
settings.load_profile("reproducible")

logging.getLogger("torchrl").setLevel(logging.WARNING)  # no storage-allocation chatter
