"""The ``cogrun`` command: help, a tiny life with the learner process, its resume, eval, a
life killed with SIGKILL, presets, bad input (one line, exit 2) against a bug (a traceback,
exit 1), the notes it prints, MUJOCO_GL (in a subprocess where the entry point matters)."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys

import torch
import yaml

TINY = ["--env", "cartpole", "--seed", "2", "--set", "env.max_steps=20",
        "--set", "agent.hidden=[32, 32]", "--set", "replay.batch_size=16",
        "--set", "replay.capacity=500", "--set", "loop.warmup_steps=8"]


def cogrun(*args):
    """``cogrun ARGS`` in its own interpreter (the entry point itself); it must succeed."""
    out = subprocess.run([sys.executable, "-m", "cogrun.cli", *args], capture_output=True,
                         text=True, timeout=300)
    if out.returncode != 0:
        raise AssertionError(f"cogrun {' '.join(args)} failed:\n{out.stdout}\n{out.stderr}")
    return out


def cli(capsys, *args):
    """``cogrun ARGS`` in this process (no interpreter to start): (exit code, stdout, stderr)."""
    from cogrun.cli import main

    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_help_names_every_command_and_option():
    top = cogrun("--help").stdout  # (the entry point, in its own interpreter)
    for command in ("train", "eval", "ablate", "compare", "transfer", "cartpole", "results"):
        assert command in top
    from cogrun.cli import _parser

    sub = next(a for a in _parser()._actions if a.dest == "command").choices
    for command in ("ablate", "compare", "transfer", "cartpole"):
        text = sub[command].format_help()
        assert all(o in text for o in ("--quick", "--jobs", "--seeds", "--trips", "--out",
                                       "--backend", "--address", "--results",
                                       "--gpus-per-life"))
    train = sub["train"].format_help()
    for option in ("--config", "--env", "--robot", "--world", "--trips", "--seed",
                   "--run-dir", "--resume", "--set", "--no-progress", "--preset"):
        assert option in train


def test_train_with_the_learner_process_resume_and_eval(tmp_path, capsys):
    run = tmp_path / "life"
    # its own interpreter: the spawned learner process needs the entry point's main guard
    first = cogrun("train", *TINY, "--set", "loop.learner=process", "--trips", "1",
                   "--run-dir", str(run))
    assert "trip   1" in first.stdout
    assert "Rational-Agent alone: time to goal" in first.stdout and "totals: 0 collisions" \
        in first.stdout and "meanreward.png" in first.stdout
    assert "trip 1/1" in first.stderr  # the progress bar
    assert "leaked semaphore" not in first.stderr  # (the life's buffers freed by close())
    # the worker stored every transition sent (its buffers are in the checkpoint)
    latest = run / (run / "LATEST").read_text().strip()
    assert (latest / "replay-learner").is_dir() and (latest / "replay").is_dir()
    # the same life, one trip longer: resume reads the run's own config (learner included)
    code, out, err = cli(capsys, "train", "--run-dir", str(run), "--resume", "--trips", "2",
                         "--no-progress")
    assert code == 0 and "trip 1 of 2" in out and "trip   2" in out
    assert "trip 2/2" not in err  # --no-progress
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["trip"] for r in rows] == ["1", "2"]
    # never ahead of the data (how many the worker made in a trip depends on the machine)
    assert all(0 <= int(r["updates"]) <= int(r["steps"]) for r in rows)
    recordings = sorted(run.glob("**/*.rrd"))
    assert [p.name for p in recordings] == ["trip001.rrd", "trip002.rrd"]
    code, out, _ = cli(capsys, "eval", "--run", str(run), "--trips", "1")
    assert code == 0 and "eval trip 1" in out and (run / "eval.json").exists()
    assert sorted(run.glob("**/*.rrd")) == recordings  # an evaluation records nothing


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    code, _, err = cli(capsys, "train", "--env", "cartpole", "--set", "agent.gamma=2",
                       "--run-dir", str(tmp_path / "x"))
    assert code == 2 and "AgentConfig.gamma" in err
    code, _, err = cli(capsys, "eval", "--run", str(tmp_path / "missing"))
    assert code == 2 and "config.yaml" in err
    file = tmp_path / "a-file"
    file.write_text("")
    code, _, err = cli(capsys, "train", "--env", "cartpole", "--run-dir", str(file))
    assert code == 2 and err == f"cogrun: error: {file} is a file: a run folder is a folder " \
                                "(pick another)\n"
    code, _, err = cli(capsys, "cartpole", "--quick", "--out", str(file))
    assert code == 2 and err.count("\n") == 1 and "is a file: an experiment's output" in err


def test_user_errors_are_one_line_and_exit_2(tmp_path, capsys):
    """Malformed YAML (--config, --set), --config naming a folder, a run folder another
    process drives, a device the machine lacks: one line each, exit 2, nothing left behind."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("agent: {actor_lr: [1e-3\n")
    cases = [
        (["--config", str(bad)], r"--config .*bad.yaml: not valid YAML \(.* at line \d+"),
        (["--set", "agent.hidden=[32, 32"], r"--set agent.hidden=\[32, 32: not valid YAML"),
        (["--config", str(tmp_path)], "is a folder; it takes a YAML file"),
        (["--config", str(tmp_path / "none.yaml")], r"--config .*none\.yaml does not exist"),
        (["--set", "nodot=1"], r"--set expects SECTION\.KEY=VALUE, got 'nodot=1'"),
        (["--set", "agent.gamma=abc"], r"AgentConfig\.gamma must be a number, got 'abc'"),
        (["--set", "agent.hidden=5"], r"AgentConfig\.hidden must be a list"),
        (["--resume", "--seed", "3"], "only --trips may change"),
        (["--preset", str(tmp_path / "none.yaml")], r"preset file .*none\.yaml does not exist"),
    ]
    if not torch.cuda.is_available():
        cases.append((["--set", "agent.device=cuda"], r"is_available\(\) is False"))
    for i, (extra, message) in enumerate(cases):
        run = tmp_path / f"run{i}"
        code, _, err = cli(capsys, "train", *TINY, *extra, "--run-dir", str(run))
        assert code == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("cogrun: error: "), err
        assert re.search(message, lines[0]), lines[0]
        assert not run.exists()  # no empty folder holding a .lock
    busy = tmp_path / "busy"
    holder = subprocess.Popen([sys.executable, "-c", "import sys; from cogrun.runtime.lock "
                               "import RunDirLock; RunDirLock(sys.argv[1]); print('held', "
                               "flush=True); sys.stdin.read()", str(busy)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, _, err = cli(capsys, "train", *TINY, "--run-dir", str(busy))
    finally:
        holder.communicate("")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "is in use by another process (pid" in lines[0]
    code, _, err = cli(capsys, "train", "--resume")
    assert code == 2 and err.strip() == ("cogrun: error: cogrun train --resume needs --run-dir "
                                         "(the life to continue)")


def test_a_bug_inside_is_a_traceback_and_exit_1_not_a_user_error(tmp_path):
    """A ValueError raised deep inside the library (here: the learner's update) is no mistake
    of the user's: the traceback stays, the exit is 1, and no "cogrun: error" line hides it."""
    broken = ("import sys\n"
              "from cogrun.runtime.learner import DDPGLearner\n"
              "def update(self, replay):\n"
              "    raise ValueError('a bug deep inside')\n"
              "DDPGLearner.update = update\n"
              "from cogrun.cli import main\n"
              "sys.exit(main(sys.argv[1:]))\n")
    out = subprocess.run([sys.executable, "-c", broken, "train", *TINY, "--trips", "1",
                          "--set", "loop.learner=sync", "--set", "loop.record=false",
                          "--run-dir", str(tmp_path / "run"), "--no-progress"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 1, out.stderr
    assert "Traceback (most recent call last)" in out.stderr
    assert "ValueError: a bug deep inside" in out.stderr
    assert "cogrun: error" not in out.stderr


def test_records_moved_aside_are_one_plain_line(tmp_path, capsys):
    """Another life's records in a run folder without a checkpoint: one line among the
    command's own, no Python warning with its source line."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("trip,return\n1,-5\n")
    code, out, err = cli(capsys, "train", *TINY, "--trips", "1", "--set", "loop.learner=sync",
                         "--set", "loop.record=false", "--run-dir", str(run), "--no-progress")
    assert code == 0, err
    (aside,) = run.glob("replaced-*")
    notes = [line for line in out.splitlines() if "held the records" in line]
    assert notes == [f"warning: {run} held the records of a life with no checkpoint "
                     f"(metrics.csv); they are moved to {aside} and a new life starts"], out
    assert "Warning" not in err and "warnings.warn" not in err, err


def test_the_cli_leaves_mujoco_gl_alone_where_there_is_a_display():
    """The command follows the package's one rule (cogrun/__init__.py): EGL only on a
    headless Linux, never over a display or over the user's choice."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    probe = "import os, cogrun.cli; print(os.environ.get('MUJOCO_GL'))"

    def mujoco_gl(**extra: str) -> str:
        out = subprocess.run([sys.executable, "-c", probe], env={**env, **extra},
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        return out.stdout.strip()

    assert mujoco_gl(DISPLAY=":0") == "None"
    assert mujoco_gl(DISPLAY=":0", MUJOCO_GL="glfw") == "glfw"


def _interruptible() -> None:
    """Ctrl-C's default in the child: a shell without job control starts its background
    commands with SIGINT ignored, and a Python started so never raises KeyboardInterrupt."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_a_life_with_one_line_and_exit_130_and_it_resumes(tmp_path, capsys):
    import signal
    import time

    run = tmp_path / "life"
    life = [*TINY, "--set", "env.max_steps=150", "--set", "loop.learner=sync",
            "--set", "loop.record=false", "--trips", "3", "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "cogrun.cli", "train", *life, "--run-dir",
                             str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_interruptible)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        latest = run / "LATEST"
        if latest.exists() and latest.read_text().strip() == "ckpt-000001":
            break  # trip 2 is under way
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Error" not in err, err
    lines = err.strip().splitlines()  # (a solver's warning at the start may come first)
    assert lines[-1].startswith("cogrun: interrupted: "), err
    assert f"cogrun train --run-dir {run} --resume" in lines[-1]
    assert cli(capsys, "train", "--run-dir", str(run), "--resume")[0] == 0
    with (run / "metrics.csv").open() as f:
        assert [r["trip"] for r in csv.DictReader(f)] == ["1", "2", "3"]


def test_ctrl_c_stops_parallel_lives_with_one_line_and_the_command_goes_on(tmp_path):
    """Ctrl-C in a terminal reaches the whole process group: the `--jobs` workers ignore it,
    the driver stops them and says in one line how to go on; the same command then finishes
    the experiment from the lives' checkpoints."""
    import os
    import signal

    out = tmp_path / "exp"
    command = [sys.executable, "-m", "cogrun.cli", "cartpole", "--quick", "--jobs", "2",
               "--trips", "4", "--out", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_interruptible)
    for line in proc.stdout:  # the first trip done: lives are under way
        if " trip " in line:
            break
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    # (multiprocessing's resource tracker may add its note on the stopped workers' semaphores)
    ours = [line for line in err.splitlines() if line.startswith("cogrun: ")]
    assert ours == [f"cogrun: interrupted: {out} holds every finished life and the others' "
                    f"last checkpoints; the same command goes on from there"], err
    again = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    resumed = re.search(r"(\d+) to resume", again.stdout)
    assert resumed and int(resumed.group(1)) >= 1, again.stdout  # the interrupted life's trips
    assert len(list(out.glob("*/*/summary.json"))) == 3  # ddpg, real-drl, cogrun: all done


def test_a_life_killed_with_sigkill_resumes_to_the_uninterrupted_one(tmp_path, capsys):
    import os
    import signal
    import time

    # both lives at one torch thread: the bit-identity holds at equal thread counts
    life = [*TINY, "--set", "env.max_steps=150", "--set", "loop.learner=sync",
            "--set", "loop.record=false", "--set", "loop.torch_threads=1", "--trips", "3",
            "--no-progress"]
    threads = torch.get_num_threads()
    assert cli(capsys, "train", *life, "--run-dir", str(tmp_path / "whole"))[0] == 0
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
    assert cli(capsys, "train", "--run-dir", str(killed), "--resume")[0] == 0

    def rows(run):
        with (run / "metrics.csv").open() as f:
            return [{k: v for k, v in r.items() if k not in (
                "wall_seconds", "control_hz", "step_ms_p99", "deadline_misses",
                "updates_per_s")} for r in csv.DictReader(f)]

    assert torch.get_num_threads() == threads  # the in-process lives gave the count back
    assert [r["trip"] for r in rows(killed)] == ["1", "2", "3"]
    assert rows(killed) == rows(tmp_path / "whole")
    with (killed / "steps.csv").open() as f, (tmp_path / "whole" / "steps.csv").open() as g:
        assert f.read() == g.read()


def test_a_preset_is_the_method_and_the_flags_go_over_it(tmp_path, capsys):
    run = tmp_path / "real-drl"
    code, out, _ = cli(capsys, "train", "--env", "forest-nav", "--set", "env.max_steps=10",
                       "--set", "agent.hidden=[16]", "--set", "replay.batch_size=8",
                       "--set", "loop.warmup_steps=4", "--preset", "real-drl",
                       "--set", "replay.rho1=5", "--trips", "1", "--run-dir", str(run),
                       "--no-progress")
    assert code == 0 and "trip   1" in out
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["replay"]["split_rule"] == "energy" and saved["replay"]["rho1"] == 5
    assert saved["agent"]["blend"] is False and saved["coordinator"]["trigger"] == "set"
    code, _, err = cli(capsys, "train", "--preset", "sac", "--run-dir", str(tmp_path / "x"))
    assert code == 2 and "unknown preset 'sac'" in err
