"""One life of an experiment, wherever it runs: :class:`Life` (a folder name and a config),
:func:`life_state` (done, to resume, or new) and :func:`life_events`, the one loop every
backend drives a life through (:mod:`cogrun.experiments.runner` for local processes,
:mod:`cogrun.experiments.ray_backend` for Ray tasks)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cogrun.runtime.checkpoint import latest_checkpoint
from cogrun.runtime.config import RunConfig
from cogrun.runtime.errors import ConfigError
from cogrun.runtime.lock import LOCK_FILE, RunDirBusyError, RunDirLock

__all__ = ["Life", "life_events", "life_state"]


@dataclass
class Life:
    """One life of an experiment: its folder under the experiment's and its config."""

    name: str
    config: RunConfig


def life_state(folder: Path, config: RunConfig) -> str:
    """``"done"``, ``"resume"`` or ``"new"`` for the life ``config`` in ``folder``; a folder
    holding another config's life is an error (never overwritten)."""
    saved = folder / "config.yaml"
    if saved.exists():
        other = RunConfig.load(saved)
        if other.identity() != config.identity():
            raise ConfigError(f"{folder} holds a life of another config: move it away or pick "
                              f"another output folder")
    summary = folder / "summary.json"
    if summary.exists() and json.loads(summary.read_text()).get("trips", 0) >= \
            config.loop.trips:
        return "done"
    return "resume" if latest_checkpoint(folder) is not None else "new"


def life_events(folder: str | Path, config: RunConfig) -> Iterator[dict[str, Any]]:
    """Runs (or resumes) the life ``config`` in ``folder`` to its end, one torch thread: yields
    ``{"trip": row}`` after each trip (the row ``metrics.csv`` gets), then ``{"summary": ...}``.
    A folder another process holds yields only ``{"summary": {"busy": holder, "trips": 0}}``.
    Every backend drives a life through this one loop."""
    import torch

    from cogrun.runtime.loop import RuntimeLife

    threads = torch.get_num_threads()  # (given back: run in this process with jobs=1)
    torch.set_num_threads(1)
    path = Path(folder)
    try:
        try:
            lock = RunDirLock(path)  # before the folder is read or cleared
        except RunDirBusyError as busy:
            yield {"summary": {"busy": busy.holder, "trips": 0}}
            return
        try:
            state = life_state(path, config)
            if state == "done":
                yield {"summary": json.loads((path / "summary.json").read_text())}
                return
            if state == "new":  # died before its first checkpoint: nothing kept (but the lock)
                for child in path.iterdir():
                    if child.name != LOCK_FILE:
                        shutil.rmtree(child) if child.is_dir() else child.unlink()
            life = RuntimeLife(config, path, resume=state == "resume")
            try:
                for row in life.iter_trips():  # (then the final checkpoint and summary.json)
                    yield {"trip": row}
            finally:
                life.close()
            yield {"summary": life.summary()}
        finally:
            lock.release()
    finally:
        torch.set_num_threads(threads)
