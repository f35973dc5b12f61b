"""Solved envelope programs kept on disk, so a new process does not solve the same LMIs again.

A robust cart-pole envelope (several model vertices) takes SCS about 8 s, and every process that
builds such a cart-pole (each ``cogrun train``, each worker of ``--jobs``) solved it again. A
solution is stored under a key of the program's data and of the versions of cvxpy and its
solvers, so a solver upgrade solves afresh. A stored solution is not trusted: the caller checks
it exactly as it checks a fresh one (the Lyapunov decrease and the ellipsoid inside the set),
and a file that fails to load or to pass is solved again and overwritten.

The folder is ``$COGRUN_CACHE_DIR`` (``off`` to keep nothing on disk), else
``$XDG_CACHE_HOME/cogrun`` or ``~/.cache/cogrun``; the files are in its ``envelopes/``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from importlib import metadata
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "load", "store"]

_LOG = logging.getLogger(__name__)
_VERSIONED = ("cvxpy", "clarabel", "scs", "numpy")


def cache_dir() -> Path | None:
    """The folder of stored solutions, ``None`` when ``COGRUN_CACHE_DIR=off``.

    Examples:
        >>> folder = cache_dir()
        >>> folder is None or folder.name == "envelopes"
        True
    """
    chosen = os.environ.get("COGRUN_CACHE_DIR")
    if chosen is not None:
        return None if chosen.strip().lower() in ("off", "") else Path(chosen) / "envelopes"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "cogrun" / "envelopes"


def _versions() -> tuple[str, ...]:
    out = []
    for name in _VERSIONED:
        try:
            out.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name}=none")
    return tuple(out)


def _path(key: tuple) -> Path | None:
    folder = cache_dir()
    if folder is None:
        return None
    digest = hashlib.sha256(repr((key, _versions())).encode()).hexdigest()[:32]
    return folder / f"{digest}.npz"


def load(key: tuple) -> tuple | None:
    """The stored ``(P, F, info, solver, status)`` of the program ``key``, or ``None``."""
    path = _path(key)
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            return (data["P"].copy(), data["F"].copy(), meta["info"], meta["solver"],
                    meta["status"])
    except Exception as err:  # a damaged file: solved again and overwritten
        _LOG.info("ignoring the stored envelope %s (%s)", path, err)
        return None


def store(key: tuple, solved: tuple) -> None:
    """Stores the solution ``(P, F, info, solver, status)`` of the program ``key`` (atomically;
    a folder that cannot be written keeps nothing, and says so in the log)."""
    path = _path(key)
    if path is None:
        return
    P, F, info, solver, status = solved
    meta = json.dumps({"info": info, "solver": solver, "status": status})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, P=P, F=F, meta=np.array(meta))
        os.replace(tmp, path)
    except OSError as err:
        _LOG.info("envelope not stored in %s (%s)", path.parent, err)
