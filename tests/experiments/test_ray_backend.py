"""The Ray backend on a local Ray instance started here: an experiment through Ray gives the
``metrics.csv`` it gives through ``--jobs``, with either way of bringing results back, and a
worker killed mid-life ends up as a resumed life, not a lost or a repeated one."""

from __future__ import annotations

import csv
import os
import re
import signal

import pytest
import ray

from cogrun.cli import main
from cogrun.experiments import Life, run_experiment, run_lives
from cogrun.experiments.ray_backend import pack_folder, unpack_folder
from cogrun.runtime import RunConfig

TIMINGS = {"wall_seconds", "control_hz", "step_ms_p99", "deadline_misses", "updates_per_s"}


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    yield
    ray.shutdown()


def rows(folder):
    with (folder / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k not in TIMINGS} for r in csv.DictReader(f)]


def lives_of(root):
    return sorted(p.parent.relative_to(root) for p in root.rglob("metrics.csv"))


def tiny_life(seed, trips=3, steps=150):
    return RunConfig.from_dict({
        "env": {"name": "forest-nav", "max_steps": steps}, "agent": {"hidden": [16]},
        "replay": {"batch_size": 16, "capacity": 500}, "seed": seed,
        "loop": {"trips": trips, "warmup_steps": 4, "learner": "sync", "record": False}})


def test_an_experiment_through_ray_is_the_one_through_jobs(tmp_path, capsys):
    assert main(["cartpole", "--quick", "--out", str(tmp_path / "jobs"), "--jobs", "2"]) == 0
    for way in ("shared", "driver"):
        out = tmp_path / way
        assert main(["cartpole", "--quick", "--out", str(out), "--backend", "ray",
                     "--results", way]) == 0
        printed = capsys.readouterr().out
        assert lives_of(out) == lives_of(tmp_path / "jobs") != []
        for life in lives_of(out):
            assert rows(out / life) == rows(tmp_path / "jobs" / life)
        # one progress line per trip of every life: done, running, left, and where
        trips = re.findall(r"\[done \d+, running \d+, left \d+\] (\S+) on \S+ \(pid \d+\) "
                           r"(\d+)/(\d+): trip", printed)
        assert {(name, int(k)) for name, k, _ in trips} == {
            (str(life), int(r["trip"])) for life in lives_of(out) for r in rows(out / life)}
        assert not list(out.rglob(".cogrun-driver-*"))  # the shared-folder token is gone
    # a finished experiment is not run again through Ray either
    stamp = (out / lives_of(out)[0] / "metrics.csv").stat().st_mtime_ns
    run_experiment("cartpole", out, quick=True, backend="ray", results="driver", log=None)
    assert (out / lives_of(out)[0] / "metrics.csv").stat().st_mtime_ns == stamp


@pytest.mark.parametrize("way", ["shared", "driver"])
def test_a_worker_killed_mid_life_is_a_resumed_life(tmp_path, way):
    lives = [Life("m/seed0", tiny_life(0))]
    run_lives(lives, tmp_path / "whole", log=None)
    said: list[str] = []

    def log(line):  # kills the life's worker as soon as its first trip is reported
        said.append(line)
        hit = re.search(r"m/seed0 on \S+ \(pid (\d+)\) 1/3", line)
        if hit and not any("lost its worker" in s for s in said):
            os.kill(int(hit.group(1)), signal.SIGKILL)

    summary, = run_lives(lives, tmp_path / "killed", backend="ray", results=way, log=log)
    assert sum("lost its worker (WorkerCrashedError)" in line for line in said) == 1
    assert summary["trips"] == 3
    killed, whole = tmp_path / "killed" / "m" / "seed0", tmp_path / "whole" / "m" / "seed0"
    assert [r["trip"] for r in rows(killed)] == ["1", "2", "3"]  # none lost, none twice
    assert rows(killed) == rows(whole)
    # resumed: trip 1 was not run again; the second task reported the trips after it
    after = said[next(i for i, s in enumerate(said) if "lost its worker" in s):]
    assert not any(" 1/3: trip" in line for line in after)
    assert any(" 3/3: trip" in line for line in after)


def test_a_packed_folder_comes_back_whole_and_drops_old_checkpoints(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    (src / "ckpt-000002").mkdir(parents=True)
    (src / "ckpt-000002" / "state.pt").write_bytes(b"\x00\x01two")
    (src / "LATEST").write_text("ckpt-000002\n")
    (src / "metrics.csv").write_text("trip\n1\n2\n")
    (src / ".lock").write_text("pid 1\n")
    (dst / "ckpt-000001").mkdir(parents=True)
    (dst / "ckpt-000001" / "state.pt").write_bytes(b"one")
    (dst / "metrics.csv").write_text("trip\n1\n")
    (dst / ".lock").write_text("pid 2\n")
    unpack_folder(pack_folder(src), dst)
    assert sorted(p.name for p in dst.iterdir()) == [".lock", "LATEST", "ckpt-000002",
                                                   "metrics.csv"]
    assert (dst / "ckpt-000002" / "state.pt").read_bytes() == b"\x00\x01two"
    assert (dst / "metrics.csv").read_text() == "trip\n1\n2\n"
    assert (dst / ".lock").read_text() == "pid 2\n"  # the driver's own lock is kept
    unpack_folder(pack_folder(src), dst)  # the same checkpoint again: replaced, not nested
    assert sorted(p.name for p in (dst / "ckpt-000002").iterdir()) == ["state.pt"]


def test_bad_backend_input_is_a_clear_error(tmp_path, capsys):
    life = [Life("m/seed0", tiny_life(0, trips=1, steps=10))]
    with pytest.raises(ValueError, match="backend must be one of"):
        run_lives(life, tmp_path, backend="slurm", log=None)
    with pytest.raises(ValueError, match="the Ray backend's"):
        run_lives(life, tmp_path, results="driver", log=None)
    with pytest.raises(ValueError, match="results must be one of"):
        run_lives(life, tmp_path, backend="ray", results="nfs", log=None)
    with pytest.raises(ValueError, match="already initialized"):
        run_lives(life, tmp_path, backend="ray", address="auto", log=None)
    assert main(["cartpole", "--quick", "--out", str(tmp_path), "--results", "driver"]) == 2
    assert capsys.readouterr().err == ("cogrun: error: --address, --results and --gpus-per-life "
                                       "are for --backend ray\n")
    assert not (tmp_path / "m").exists()  # nothing ran
