"""Test configuration: reproducible property tests (the same examples on every run and in CI);
`pytest --hypothesis-profile=explore` draws fresh ones."""

from __future__ import annotations

import logging
import os

from hypothesis import settings

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display

settings.register_profile("reproducible", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, max_examples=200)
settings.load_profile("reproducible")

logging.getLogger("torchrl").setLevel(logging.WARNING)  # no storage-allocation chatter
