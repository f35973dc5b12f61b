"""Runs an experiment's lives: resumable, one folder per life, seeds in parallel processes.

An experiment is a list of :class:`Life` (a folder name and a :class:`~cogrun.runtime.RunConfig`).
:func:`run_lives` runs each in ``out_dir/<name>``, the same folder ``cogrun train`` writes
(``metrics.csv``, ``summary.json``, checkpoints): a life whose ``summary.json`` holds all its
trips is skipped, one with a checkpoint is resumed from it (the ``sync`` learner makes a resumed
life the uninterrupted one), anything else starts afresh. So an experiment killed at any moment
(a session ending) continues where it stopped when the same command runs again. A life another
process is driving (it holds the folder's lock, :mod:`cogrun.runtime.lock`) is skipped, with
``{"busy": holder}`` for its summary, so two commands can share an experiment's folder. ``jobs > 1``
runs lives in that many spawned processes, one torch thread each; ``backend="ray"`` runs each
life as a Ray task, here or on a cluster (:mod:`cogrun.experiments.ray_backend`). Every
backend drives a life through :func:`life_events`.

Examples:
    >>> import tempfile
    >>> from cogrun.runtime import RunConfig
    >>> cfg = RunConfig.from_dict({"env": {"name": "cartpole", "max_steps": 10},
    ...     "agent": {"hidden": [8]}, "replay": {"batch_size": 8, "capacity": 100},
    ...     "loop": {"trips": 1, "warmup_steps": 4, "learner": "sync", "record": False}})
    >>> out = tempfile.mkdtemp()
    >>> [s["trips"] for s in run_lives([Life("a/seed0", cfg)], out, log=None)]
    [1]
    >>> [s["trips"] for s in run_lives([Life("a/seed0", cfg)], out, log=None)]  # done: skipped
    [1]
"""

from __future__ import annotations

import json
import multiprocessing as mp
import signal
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from cogrun.experiments.life import Life, life_events, life_state
from cogrun.experiments.ray_backend import check_ray_arguments, run_on_ray
from cogrun.runtime.config import RunConfig
from cogrun.runtime.errors import ConfigError, check_count
from cogrun.runtime.report import trip_line

__all__ = ["BACKENDS", "Life", "check_backend", "life_events", "life_state", "run_lives"]

BACKENDS = ("local", "ray")


def _live(folder: str, config: dict[str, Any], label: str, echo: bool) -> dict[str, Any]:
    """Runs (or resumes) one life to its end; returns its summary (in a worker process)."""
    import logging

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    summary: dict[str, Any] = {}
    for event in life_events(folder, RunConfig.from_dict(config)):
        if "trip" in event and echo:
            print(f"[{label}] {trip_line(event['trip'])}", flush=True)
        summary = event.get("summary", summary)
    return summary


def check_backend(backend: str = "local", jobs: int | None = None, address: str | None = None,
                  results: str = "shared", gpus: float = 0.0) -> None:
    """Where the lives are to run (:func:`run_lives`' arguments), checked before anything runs
    or is written: a :class:`~cogrun.runtime.errors.ConfigError` naming the first bad one, or
    a :class:`~cogrun.experiments.ray_backend.ClusterUnreachableError` for a Ray address where
    no cluster answers."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    check_count(jobs, "jobs", 1, optional=True)
    if backend == "local" and (address is not None or results != "shared" or gpus):
        raise ConfigError("address, results and gpus are the Ray backend's: use backend='ray'")
    if backend == "ray":
        check_ray_arguments(address, results, gpus)


def run_lives(lives: list[Life], out_dir: str | Path, *, jobs: int | None = None,
              backend: str = "local", address: str | None = None, results: str = "shared",
              gpus: float = 0.0, log: Callable[[str], None] | None = print
              ) -> list[dict[str, Any]]:
    """Runs every life not yet done (see the module docstring); returns their summaries in
    the order given. ``log`` gets one line per life started and finished (``None``: silent).

    ``backend="local"`` runs ``jobs`` lives at a time (default 1) in processes here;
    ``backend="ray"`` runs each life as a Ray task (:mod:`cogrun.experiments.ray_backend`:
    ``address``, ``results`` ``"shared"`` or ``"driver"``, each life's ``gpus``; ``jobs`` caps
    the lives in flight, default none), with a progress line per trip."""
    out = Path(out_dir)
    names = [life.name for life in lives]
    if len(set(names)) != len(names):
        raise ValueError(f"life names must be unique, got {names}")
    check_backend(backend, jobs, address, results, gpus)
    states = {life.name: life_state(out / life.name, life.config.validate()) for life in lives}
    if log is not None:
        todo = [n for n in names if states[n] != "done"]
        at_a_time = f"{jobs or 1} at a time" if backend == "local" else \
            f"on Ray{'' if jobs is None else f', {jobs} at a time'}"
        log(f"{len(lives)} lives in {out}: {len(lives) - len(todo)} done, "
            f"{sum(states[n] == 'resume' for n in todo)} to resume, "
            f"{sum(states[n] == 'new' for n in todo)} to start ({at_a_time})")
    summaries: dict[str, dict[str, Any]] = {}
    start = time.perf_counter()

    def finished(name: str, summary: dict[str, Any]) -> None:
        summaries[name] = summary
        if log is not None and "busy" in summary:
            log(f"[{len(summaries)}/{len(lives)}] {name}: skipped, in use by another process "
                f"({summary['busy']})")
        elif log is not None and states[name] != "done":
            t = summary.get("totals", {})
            log(f"[{len(summaries)}/{len(lives)}] {name}: {summary['trips']} trips, "
                f"{t.get('collisions', 0)} collisions, {t.get('loss_of_balance', 0)} falls, "
                f"{t.get('goals', 0)} goals ({time.perf_counter() - start:.0f} s into this "
                f"command)")

    args = {life.name: (str(out / life.name), life.config.to_dict(), life.name,
                        log is not None) for life in lives}
    if backend == "ray":
        todo = [n for n in names if states[n] != "done"]
        for name in names:
            if states[name] == "done":
                summaries[name] = json.loads((out / name / "summary.json").read_text())
        if todo:  # (nothing to run: no Ray started)
            summaries.update(run_on_ray({n: args[n][:2] for n in todo}, out,
                                        address=address, jobs=jobs, gpus=gpus,
                                        results=results, log=log))
    elif (jobs or 1) == 1:
        for name in names:
            finished(name, _live(*args[name]))
    else:
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                   initializer=_ignore_interrupts)
        interrupted = False
        try:
            futures = {pool.submit(_live, *args[name]): name for name in names}
            for future in as_completed(futures):
                finished(futures[future], future.result())
        except KeyboardInterrupt:  # only this process hears Ctrl-C
            # the lives under way stop where they are and resume from their checkpoints (no
            # public way to stop a pool's workers before Python 3.14's terminate_workers)
            interrupted = True
            workers = list(getattr(pool, "_processes", {}).values())
            for process in workers:
                process.terminate()
            for process in workers:
                process.join()
            pool.shutdown(cancel_futures=True)  # (its queues closed: nothing leaked)
            raise
        finally:
            if not interrupted:  # (a life that failed: the others still run to their end)
                pool.shutdown()
    return [summaries[name] for name in names]


def _ignore_interrupts() -> None:
    """A worker's start: Ctrl-C goes to the driver, which stops the workers (one message,
    not one traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
