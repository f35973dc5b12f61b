"""Crash-safe checkpoints: write a new folder, check it, then switch a pointer to it.

A checkpoint is a folder ``ckpt-<n>/`` under the run folder holding ``state.pt`` (networks,
optimisers, target networks, RNG states, counters, the config, the library version), the replay
buffers (``replay/``, both buffers with their sampler state) and ``MANIFEST.json`` (the SHA-256
of every file). ``LATEST`` names the current one and is replaced atomically (write, fsync,
``os.replace``) only after the new folder is complete, so a crash while checkpointing leaves
the previous checkpoint current and intact. Older folders are removed after the switch.

Examples:
    >>> import tempfile, torch
    >>> run = Path(tempfile.mkdtemp())
    >>> write_checkpoint(run, {"step": 3, "config": {"seed": 0}}).name
    'ckpt-000001'
    >>> read_checkpoint(run)["state"]["step"]
    3
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

import cogrun
from cogrun.runtime.errors import UserError

__all__ = ["CheckpointError", "latest_checkpoint", "read_checkpoint", "write_checkpoint"]

_LATEST = "LATEST"
_MANIFEST = "MANIFEST.json"
_STATE = "state.pt"


class CheckpointError(UserError, RuntimeError):
    """A checkpoint that cannot be used: missing, corrupt, or from another version/config (a
    :class:`~cogrun.runtime.errors.UserError`: the run folder is not one to resume)."""


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The current checkpoint folder of ``run_dir``, or ``None`` when it has none."""
    pointer = Path(run_dir) / _LATEST
    if not pointer.exists():
        return None
    name = pointer.read_text().strip()
    path = Path(run_dir) / name
    if not name.startswith("ckpt-") or not path.is_dir():
        raise CheckpointError(f"{pointer} names {name!r}, which is not a checkpoint folder")
    return path


def write_checkpoint(run_dir: str | Path, state: dict[str, Any],
                     write_extra: Callable[[Path], None] | None = None) -> Path:
    """Writes ``state`` (a ``torch.save``-able dict) and whatever ``write_extra(folder)`` puts
    in the new folder (e.g. ``replay.dumps(folder / "replay")``), then makes it current."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    previous = latest_checkpoint(run_dir)
    number = 1 if previous is None else int(previous.name.split("-")[1]) + 1
    final = run_dir / f"ckpt-{number:06d}"
    staging = run_dir / f".staging-{number:06d}"
    if staging.exists():
        shutil.rmtree(staging)  # what a crash left half-written
    staging.mkdir()
    state = {**state, "cogrun_version": cogrun.__version__}
    torch.save(state, staging / _STATE)
    if write_extra is not None:
        write_extra(staging)
    files = sorted(p for p in staging.rglob("*") if p.is_file())
    manifest = {str(p.relative_to(staging)): _digest(p) for p in files}
    (staging / _MANIFEST).write_text(json.dumps(manifest, indent=1))
    for p in [*files, staging / _MANIFEST]:
        with p.open("rb") as f:
            os.fsync(f.fileno())
    if final.exists():
        shutil.rmtree(final)
    os.replace(staging, final)
    _fsync_dir(run_dir)
    tmp = run_dir / f".{_LATEST}.tmp"
    with tmp.open("w") as f:
        f.write(final.name)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, run_dir / _LATEST)  # the switch: atomic on POSIX
    _fsync_dir(run_dir)
    for old in run_dir.glob("ckpt-*"):
        if old != final and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    return final


def read_checkpoint(run_dir: str | Path, *, config: dict[str, Any] | None = None,
                    normalise: Callable[[dict[str, Any]], dict[str, Any]] | None = None
                    ) -> dict[str, Any]:
    """Loads the current checkpoint after checking every file against its manifest (and, with
    ``config``, that it was written by a run of that config: the saved config, passed through
    ``normalise`` when given, e.g. to fill in fields added since with their defaults, must equal
    ``config``). Returns ``{"state": ..., "path": folder}``; raises :class:`CheckpointError`
    naming what is wrong."""
    path = latest_checkpoint(run_dir)
    if path is None:
        raise CheckpointError(f"no checkpoint in {run_dir} (no {_LATEST} file)")
    manifest_file = path / _MANIFEST
    try:
        manifest = json.loads(manifest_file.read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"{manifest_file} is missing or unreadable: {err}") from err
    for name, digest in manifest.items():
        file = path / name
        if not file.is_file():
            raise CheckpointError(f"checkpoint file {file} is missing")
        if _digest(file) != digest:
            raise CheckpointError(f"checkpoint file {file} is corrupt (its SHA-256 does not "
                                  f"match the manifest)")
    try:
        state = torch.load(path / _STATE, weights_only=False)
    except Exception as err:  # a truncated or foreign file
        raise CheckpointError(f"{path / _STATE} cannot be read: {err}") from err
    version = state.get("cogrun_version")
    if version != cogrun.__version__:
        raise CheckpointError(f"checkpoint {path} was written by cogrun {version}, this is "
                              f"{cogrun.__version__}")
    saved = state.get("config") or {}
    if config is not None and normalise is not None:
        try:
            saved = normalise(saved)
        except ValueError as err:
            raise CheckpointError(f"checkpoint {path} holds a config that no longer "
                                  f"validates: {err}") from err
    if config is not None and saved != config:
        diff = "; ".join(config_differences(saved, config))
        raise CheckpointError(f"checkpoint {path} belongs to another config ({diff}); resume "
                              f"with the run's own config.yaml")
    return {"state": state, "path": path}


_ABSENT = object()


def config_differences(saved: dict[str, Any], now: dict[str, Any], prefix: str = ""
                       ) -> list[str]:
    """Every dotted key whose value differs between two nested configs, with both values.

    Examples:
        >>> config_differences({"agent": {"lr": 1e-3, "tau": 0.005}, "seed": 0},
        ...                    {"agent": {"lr": 3e-4, "tau": 0.005}, "seed": 0})
        ['agent.lr: the checkpoint has 0.001, this config 0.0003']
    """
    out = []
    for key in sorted(set(saved) | set(now), key=str):
        a, b = saved.get(key, _ABSENT), now.get(key, _ABSENT)
        if a == b:
            continue
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out.extend(config_differences(a, b, f"{name}."))
        else:
            shown = ["(absent)" if v is _ABSENT else repr(v) for v in (a, b)]
            out.append(f"{name}: the checkpoint has {shown[0]}, this config {shown[1]}")
    return out
