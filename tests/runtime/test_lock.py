"""One process at a time in a run folder: the learner refuses a folder another process holds,
the experiment runner skips that life and runs the rest, and a dead holder lets go."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cogrun.experiments import Life, run_lives
from cogrun.runtime import RunConfig, RunDirBusyError, RunDirLock
from cogrun.runtime import lock as lock_module
from cogrun.runtime.loop import RuntimeLife

CFG = {"env": {"name": "cartpole", "max_steps": 10}, "agent": {"hidden": [8]},
       "replay": {"batch_size": 8, "capacity": 100},
       "loop": {"trips": 1, "warmup_steps": 4, "learner": "sync", "record": False}}
# the other processes load lock.py alone (no torch: they start in a fraction of a second)
LOCK_PY = str(Path(lock_module.__file__))
LOAD = ("import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('lock', {LOCK_PY!r})\n"
        "lock = importlib.util.module_from_spec(spec); spec.loader.exec_module(lock)\n")
HOLD = LOAD + "held = lock.RunDirLock(sys.argv[1]); print('held', flush=True); sys.stdin.read()"


def another_process_can_take(folder) -> bool:
    """Whether a fresh process gets ``folder``'s lock (it takes it and lets it go)."""
    code = LOAD + ("try:\n    lock.RunDirLock(sys.argv[1]).release(); print('took')\n"
                   "except lock.RunDirBusyError:\n    print('busy')")
    out = subprocess.run([sys.executable, "-c", code, str(folder)], capture_output=True,
                         text=True, timeout=60)
    assert out.stdout.strip() in ("took", "busy"), out.stderr
    return out.stdout.strip() == "took"


class Holder:
    """Another process holding ``folder``'s lock until :meth:`stop` (or until it is killed)."""

    def __init__(self, folder) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "held"

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)


def test_a_folder_another_process_holds_is_refused_and_freed_when_it_dies(tmp_path):
    run = tmp_path / "run"
    holder = Holder(run)
    try:
        with pytest.raises(RunDirBusyError, match=rf"in use by another process \(pid "
                                                  rf"{holder.proc.pid}\)"):
            RuntimeLife(RunConfig.from_dict(CFG), run)
        assert not (run / "config.yaml").exists()  # refused before anything was written
    finally:
        holder.stop(kill=True)  # SIGKILL: the kernel lets the lock go
    learner = RuntimeLife(RunConfig.from_dict(CFG), run)
    try:
        assert not another_process_can_take(run)  # now this process holds it
    finally:
        learner.close()
    assert another_process_can_take(run)  # closed: free again


def test_the_lock_is_reentrant_in_one_process_and_a_failed_start_lets_it_go(tmp_path):
    first = RunDirLock(tmp_path)
    second = RunDirLock(tmp_path)
    first.release()
    assert not another_process_can_take(tmp_path)  # still held, by `second`
    second.release()
    second.release()  # a second release of the same lock does nothing
    assert another_process_can_take(tmp_path)
    # a learner whose start fails (a resume with no checkpoint) does not keep the folder
    with pytest.raises(Exception):  # noqa: B017 (whatever resume raises, the lock must go)
        RuntimeLife(RunConfig.from_dict(CFG), tmp_path / "empty", resume=True)
    assert another_process_can_take(tmp_path / "empty")


def test_the_runner_skips_a_life_another_process_runs_and_the_next_command_finishes_it(
        tmp_path):
    cfg = RunConfig.from_dict(CFG)
    lives = [Life("m/seed0", cfg), Life("m/seed1", cfg.merged({"seed": 1}))]
    busy = tmp_path / "m" / "seed0"
    busy.mkdir(parents=True)
    (busy / "steps.csv").write_text("another process's trip\n")
    holder = Holder(busy)
    lines: list[str] = []
    try:
        summaries = run_lives(lives, tmp_path, log=lines.append)
    finally:
        holder.stop()
    assert summaries[0] == {"busy": f"pid {holder.proc.pid}", "trips": 0}
    assert summaries[1]["trips"] == 1
    assert any(f"m/seed0: skipped, in use by another process (pid {holder.proc.pid})" in x
               for x in lines)
    # the held folder was neither cleared nor written: its files are the other process's
    assert (busy / "steps.csv").read_text() == "another process's trip\n"
    assert not (busy / "summary.json").exists()
    summaries = run_lives(lives, tmp_path, log=None)  # the holder is gone: it runs now
    assert [s["trips"] for s in summaries] == [1, 1]
    assert json.loads((busy / "summary.json").read_text())["trips"] == 1
    assert sorted(os.listdir(busy)).count(".lock") == 1
