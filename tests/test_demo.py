"""The `make demo` script runs end to end: coordinator, blended policy, dual cognitive replay."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

DEMO = Path(__file__).resolve().parents[1] / "examples" / "replay_demo.py"


def load_demo():
    spec = importlib.util.spec_from_file_location("replay_demo", DEMO)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_demo_routes_by_the_safety_set_and_stores_applied_actions(capsys):
    rb = load_demo().main(["--frames", "600", "--frames-per-batch", "200", "--batches", "2"])
    assert len(rb) == 600
    assert len(rb.learning) > 0 and len(rb.rational) > 0
    out = capsys.readouterr().out
    assert "batch 2: 64 items" in out
    # B_R holds exactly the steps that started outside |θ| <= 0.05, B_L the others
    rational = rb.rational.storage.get(slice(0, len(rb.rational)))
    learning = rb.learning.storage.get(slice(0, len(rb.learning)))
    assert bool((rational["observation"][:, 1].abs() > 0.05).all())
    assert bool((learning["observation"][:, 1].abs() <= 0.05).all())
    for stored in (rational, learning):
        assert torch.allclose(stored["action"], stored["next", "action_applied"])


def test_forest_runtime_learning_example_runs_safely(capsys):
    path = DEMO.parent / "forest_nav_runtime_learning.py"
    spec = importlib.util.spec_from_file_location("forest_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    trips = module.main(["--trips", "2", "--steps", "60", "--hidden", "32", "32",
                         "--batch", "16", "--warmup", "16"])
    assert len(trips) == 2 and all(t["collisions"] == 0 for t in trips)
    assert all(0.0 <= t["rational"] <= 1.0 for t in trips)
    assert "trip 2:" in capsys.readouterr().out
