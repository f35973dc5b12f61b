"""The `make demo` script runs end to end and fills both buffers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

DEMO = Path(__file__).resolve().parents[1] / "examples" / "replay_demo.py"


def load_demo():
    spec = importlib.util.spec_from_file_location("replay_demo", DEMO)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_demo_fills_both_buffers_and_prints_batches(capsys):
    rb = load_demo().main(["--steps", "600", "--batches", "2"])
    assert len(rb.learning) > 0 and len(rb.rational) > 0
    assert len(rb) == 600 + 50  # the second batch collected 50 more steps
    out = capsys.readouterr().out
    assert "batch 1: 64 items (48 learning + 16 rational)" in out
    # every rational transition in B_R was taken outside the toy safety set |θ| <= 0.03
    stored = rb.rational.storage.get(slice(0, len(rb.rational)))
    assert bool((stored["observation"][:, 1].abs() > 0.03).all())
    stored = rb.learning.storage.get(slice(0, len(rb.learning)))
    assert bool((stored["observation"][:, 1].abs() <= 0.03).all())
