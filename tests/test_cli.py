"""The ``cogrun`` command in a subprocess: help, a tiny life, its resume, eval, bad input."""

from __future__ import annotations

import csv
import subprocess
import sys

import yaml

TINY = ["--env", "cartpole", "--seed", "2", "--set", "env.max_steps=20",
        "--set", "agent.hidden=[32, 32]", "--set", "replay.batch_size=16",
        "--set", "replay.capacity=500", "--set", "loop.warmup_steps=8"]


def cogrun(*args, check=True):
    out = subprocess.run([sys.executable, "-m", "cogrun.cli", *args], capture_output=True,
                         text=True, timeout=300)
    if check and out.returncode != 0:
        raise AssertionError(f"cogrun {' '.join(args)} failed:\n{out.stdout}\n{out.stderr}")
    return out


def test_help_names_every_command_and_option():
    top = cogrun("--help").stdout
    for command in ("train", "eval", "ablate", "compare", "transfer", "cartpole", "results"):
        assert command in top
    from cogrun.cli import _parser  # (the experiments' options, without a process each)

    sub = next(a for a in _parser()._actions if a.dest == "command").choices
    for command in ("ablate", "compare", "transfer", "cartpole"):
        text = sub[command].format_help()
        assert all(o in text for o in ("--quick", "--jobs", "--seeds", "--trips", "--out"))
    train = cogrun("train", "--help").stdout
    for option in ("--config", "--env", "--robot", "--world", "--episodes", "--seed",
                   "--run-dir", "--resume", "--set", "--no-progress", "--preset"):
        assert option in train


def test_train_resume_and_eval(tmp_path):
    run = tmp_path / "life"
    first = cogrun("train", *TINY, "--episodes", "1", "--run-dir", str(run))
    assert "trip   1" in first.stdout
    assert "Rational-Agent alone: time to goal" in first.stdout and "totals: 0 collisions" \
        in first.stdout and "meanreward.png" in first.stdout
    assert "trip 1/1" in first.stderr  # the progress bar
    # the same life, one trip longer: resume reads the run's own config
    resumed = cogrun("train", "--run-dir", str(run), "--resume", "--episodes", "2")
    assert "trip 1 of 2" in resumed.stdout and "trip   2" in resumed.stdout
    with (run / "metrics.csv").open() as f:
        assert [r["trip"] for r in csv.DictReader(f)] == ["1", "2"]
    recordings = sorted(run.glob("*.rrd"))
    assert [p.name for p in recordings] == ["episodes-from-trip2.rrd", "episodes.rrd"]
    evaluated = cogrun("eval", "--run", str(run), "--episodes", "1")
    assert "eval trip 1" in evaluated.stdout and (run / "eval.json").exists()
    assert sorted(run.glob("*.rrd")) == recordings  # an evaluation records nothing


def test_bad_input_is_a_clear_error(tmp_path):
    out = cogrun("train", "--env", "cartpole", "--set", "agent.gamma=2",
                 "--run-dir", str(tmp_path / "x"), check=False)
    assert out.returncode == 2 and "AgentConfig.gamma" in out.stderr
    out = cogrun("train", "--set", "nodot=1", check=False)
    assert out.returncode != 0 and "SECTION.KEY=VALUE" in out.stderr
    out = cogrun("eval", "--run", str(tmp_path / "missing"), check=False)
    assert out.returncode == 2 and "config.yaml" in out.stderr


def test_train_with_the_learner_process(tmp_path):
    run = tmp_path / "life"
    # (long enough a trip for the worker to start learning within it: with 40 steps it once
    # ended before the worker's first update, on a clean CI clone)
    out = cogrun("train", *TINY, "--set", "env.max_steps=200", "--set", "loop.learner=process",
                 "--episodes", "1", "--no-progress", "--run-dir", str(run))
    assert "trip   1" in out.stdout and "totals: 0 collisions" in out.stdout
    with (run / "metrics.csv").open() as f:
        row = next(csv.DictReader(f))
    assert 0 < int(row["updates"]) <= int(row["steps"])  # never ahead of the data
    assert "trip 1/1" not in out.stderr  # --no-progress


def test_a_life_killed_with_sigkill_resumes_to_the_uninterrupted_one(tmp_path):
    import os
    import signal
    import time

    life = [*TINY, "--set", "env.max_steps=150", "--set", "loop.learner=sync",
            "--set", "loop.record=false", "--episodes", "3", "--no-progress"]
    cogrun("train", *life, "--run-dir", str(tmp_path / "whole"))
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "cogrun.cli", "train", *life, "--run-dir",
                             str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        latest = killed / "LATEST"
        if latest.exists() and latest.read_text().strip() == "ckpt-000001":
            break  # trip 1 is checkpointed: trip 2 is under way
        time.sleep(0.02)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL  # it died mid-life, not at its end
    cogrun("train", "--run-dir", str(killed), "--resume")

    def rows(run):
        with (run / "metrics.csv").open() as f:
            return [{k: v for k, v in r.items() if k not in (
                "wall_seconds", "control_hz", "step_ms_p99", "deadline_misses",
                "updates_per_s")} for r in csv.DictReader(f)]

    assert [r["trip"] for r in rows(killed)] == ["1", "2", "3"]
    assert rows(killed) == rows(tmp_path / "whole")
    with (killed / "steps.csv").open() as f, (tmp_path / "whole" / "steps.csv").open() as g:
        assert f.read() == g.read()


def test_a_preset_is_the_method_and_the_flags_go_over_it(tmp_path):
    run = tmp_path / "real-drl"
    cogrun("train", "--env", "forest-nav", "--set", "env.max_steps=10",
           "--set", "agent.hidden=[16]", "--set", "replay.batch_size=8",
           "--set", "loop.warmup_steps=4", "--preset", "real-drl", "--set", "replay.rho1=5",
           "--episodes", "1", "--run-dir", str(run), "--no-progress")
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["replay"]["split_rule"] == "energy" and saved["replay"]["rho1"] == 5
    assert saved["agent"]["blend"] is False and saved["coordinator"]["trigger"] == "set"
    out = cogrun("train", "--preset", "sac", "--run-dir", str(tmp_path / "x"), check=False)
    assert out.returncode == 2 and "unknown preset 'sac'" in out.stderr
