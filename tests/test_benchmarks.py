"""The benchmark scripts still run (tiny sizes; they print figures, nothing is timed here)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sampler_benchmark_runs(capsys):
    rows = load("bench_sampler").main(["--sizes", "3000", "--repeats", "2", "--busy", "3000"])
    assert rows[0]["N"] == 3000 and rows[0]["state_bytes_per_item"] == 12.0
    for data in ("isotropic", "robot-like"):
        assert rows[0][data]["slack"] == 0.0 and rows[0][data]["ratio"] > 0
    assert len(rows[0]["busy"]["busy_ms"]) == 5
    out = capsys.readouterr().out
    assert "cold/roof" in out and "worst busy/quiet" in out


def test_coordinator_benchmark_runs(capsys):
    out = load("bench_coordinator").main(["--repeats", "3", "--rational", "2000"])
    assert out["substep_outside_ms"] > 0 and out["blended_forward_ms"] > 0
    assert "BlendedActor forward" in capsys.readouterr().out


def test_env_benchmark_runs(capsys):
    rows = load("bench_envs").main(["--steps", "20"])
    assert all(v > 0 for k, v in rows.items() if k != "depth camera extra ms per step")
    out = capsys.readouterr().out
    assert "cartpole + coordinator" in out and "forest vehicle + coordinator" in out


def test_runtime_benchmark_runs(capsys):
    rows = load("bench_runtime").main(["--steps", "12", "--warmup", "4", "--hidden", "16",
                                       "--batch", "8"])
    assert rows["learner thread"]["steps"] == 12 and rows["update split"]["sample_ms"] > 0
    parts = rows["breakdown"]
    assert parts["_steps"] == 12 and parts["physics"] > 0 and parts["gradient step"] > 0
    assert rows["flops"]["achieved_gflops"] > 0
    out = capsys.readouterr().out
    assert "deadline misses" in out and "one learning step" in out


def test_checkpoint_benchmark_runs(capsys):
    (row,) = load("bench_checkpoint").main(["--capacity", "2000", "--fills", "0.05"])
    # 100 items in two buffers of 2000: the full-size checkpoint holds 4000 rows, the compact
    # one 100 (plus files of a fixed size): a ratio a little under 40
    assert row["items"] == 100 and 20 < row["full_gb"] / row["compact_gb"] <= 40
    assert "size ratio" in capsys.readouterr().out


def test_navigation_benchmark_runs(capsys):
    rows = load("bench_navigation").main(["--trips", "1", "--max-steps", "40",
                                          "--robot", "vehicle", "--mode", "twist"])
    assert rows["map update + navigator call"]["n"] > 0 and rows["replan"]["n"] >= 1
    assert "x memoryless" in capsys.readouterr().out


def test_ros2_benchmark_runs(capsys):
    pytest.importorskip("cyclonedds")
    from tests.domains import fresh_domain

    rows = load("bench_ros2").main(["--steps", "20", "--hidden", "16", "--batch", "8",
                                    "--warmup", "4", "--domain", str(fresh_domain())])
    assert set(rows) == {"acting alone", "learning beside it", "learning, recorded"}
    assert all(row["fast_hz"] > 0 and row["steps"] == 20 for row in rows.values())
    assert "fast rate against 200 Hz" in capsys.readouterr().out
