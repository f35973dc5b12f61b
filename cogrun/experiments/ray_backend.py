"""Runs an experiment's lives on Ray: each life one task (one CPU, or ``gpus`` GPUs), on a local
Ray instance or on a cluster (``address``), resumable as with ``--jobs``.

A task drives its life through :func:`~cogrun.experiments.life.life_events`, the loop
``--jobs`` uses, so a life run on Ray with the ``sync`` learner is the life run with ``--jobs``
to the last digit (one torch thread in both). It reports after every trip, and the driver
prints one progress line per trip: lives done, running and left, and where the life runs.

Where the results come back (``results``):

- ``"shared"`` (the default): the task writes the life's folder itself, at the driver's path.
  The output folder must be on a filesystem every node mounts at the same path (a local Ray
  instance; an NFS home on a cluster). A task that does not see the driver's folder stops
  before it starts the life, and the driver raises an error that says so.
- ``"driver"``: nothing needs to be shared. The task runs the life in a scratch folder on its
  node, seeded with the driver's copy of the life's folder (so it resumes from the checkpoint
  the driver holds), and sends the folder back after every trip; the driver writes it over
  its copy, each file atomically and ``LATEST`` last. Each trip costs one copy of the folder
  (mostly its checkpoint: 10-35 MB for a comparison life).

A worker that dies mid-life (its process killed, its node lost, Ray's memory monitor) ends up as
a resumed life, not a lost or a repeated one: the driver submits the life again, at most
``retries`` times, and it resumes from its last checkpoint, so the trips done before are not run
again. An error raised by the life itself is raised here.

An ``address`` of the form ``host:port`` (or ``ray://host[:port]``) is tried first, a TCP
connection of at most :data:`PROBE_SECONDS`: where nothing answers, :func:`run_on_ray` raises
:class:`ClusterUnreachableError` at once, naming the address and how to start a cluster,
instead of ``ray.init`` waiting for minutes.

Examples:
    >>> import tempfile
    >>> import ray
    >>> from cogrun.experiments.runner import Life, run_lives
    >>> from cogrun.runtime import RunConfig
    >>> cfg = RunConfig.from_dict({"env": {"name": "cartpole", "max_steps": 10},
    ...     "agent": {"hidden": [8]}, "replay": {"batch_size": 8, "capacity": 100},
    ...     "loop": {"trips": 2, "warmup_steps": 4, "learner": "sync", "record": False}})
    >>> _ = ray.init(num_cpus=1, include_dashboard=False, logging_level="ERROR")
    >>> out = tempfile.mkdtemp()
    >>> [s["trips"] for s in run_lives([Life("a/seed0", cfg)], out, backend="ray", log=None)]
    [2]
    >>> ray.shutdown()
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import tarfile
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from cogrun.runtime.config import RunConfig
from cogrun.runtime.errors import ConfigError, MissingError, UserError, check_count
from cogrun.runtime.lock import LOCK_FILE, RunDirBusyError, RunDirLock
from cogrun.runtime.report import trip_line

__all__ = ["PROBE_SECONDS", "RESULTS", "ClusterUnreachableError", "check_address",
           "check_ray_arguments", "pack_folder", "run_on_ray", "unpack_folder"]

RESULTS = ("shared", "driver")
PROBE_SECONDS = 5.0  # how long an address has to answer (a cluster answers in milliseconds)
_CLIENT_PORT = 10001  # the Ray Client server's default port (ray://host)
_LATEST = "LATEST"  # the checkpoint pointer (cogrun.runtime.checkpoint): written last
_INCOMING = ".incoming"


class ClusterUnreachableError(UserError, ConnectionError):
    """No Ray cluster answers at the address asked for."""


def _ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise ConfigError("backend 'ray' needs Ray, which is not installed here: "
                          "pip install 'cogrun[ray]'") from err
    return ray


def _endpoint(address: str) -> tuple[str, int] | None:
    """The host and port that answer for ``address`` (a cluster's ``host:port``, or the Ray
    Client server of ``ray://host[:port]``); ``None`` for what Ray resolves itself
    (``"auto"``, ``"local"``) or a form this does not read (left to ``ray.init``)."""
    client = address.startswith("ray://")
    rest = address.removeprefix("ray://").split("/", 1)[0]
    host, colon, port = rest.rpartition(":")
    if not colon and client:
        host, port = rest, str(_CLIENT_PORT)
    if not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_address(address: str | None, timeout: float = PROBE_SECONDS) -> None:
    """Raises :class:`ClusterUnreachableError` unless something answers at ``address`` (a TCP
    connection, opened and closed, within ``timeout`` seconds); ``None`` (a Ray instance
    started here), ``"auto"`` and the forms Ray resolves itself pass unchecked. Ray is not
    imported.

    Examples:
        >>> import socket
        >>> with socket.socket() as s:  # a port where nothing listens
        ...     _ = s.bind(("127.0.0.1", 0))
        ...     port = s.getsockname()[1]
        >>> try:
        ...     check_address(f"127.0.0.1:{port}")
        ... except ClusterUnreachableError as err:
        ...     print("ray start --head" in str(err))
        True
    """
    endpoint = None if address is None else _endpoint(address)
    if endpoint is None:
        return
    try:
        socket.create_connection(endpoint, timeout=timeout).close()
    except OSError as err:
        why = err.strerror or str(err) or type(err).__name__
        raise ClusterUnreachableError(
            f"no Ray cluster answers at {address} ({why}, tried for at most {timeout:g} s): "
            f"start one with `ray start --head` on that machine (it prints the address to "
            f"pass), or leave the address out for a Ray instance started here") from None


def check_ray_arguments(address: str | None = None, results: str = "shared",
                        gpus: float = 0.0) -> None:
    """The Ray backend's arguments, checked before anything runs: ``results`` one of
    :data:`RESULTS`, ``gpus`` a number ``>= 0`` (:class:`~cogrun.runtime.errors.ConfigError`),
    and a cluster at ``address`` (:func:`check_address`)."""
    if results not in RESULTS:
        raise ConfigError(f"results must be one of {RESULTS}, got {results!r}")
    if isinstance(gpus, bool) or not isinstance(gpus, int | float) or gpus < 0:
        raise ConfigError(f"gpus must be a number >= 0, got {gpus!r}")
    check_address(address)


def pack_folder(folder: str | Path) -> bytes:
    """A life's folder as an uncompressed tar (its checkpoint's tensors do not compress),
    without the folder's lock; ``LATEST`` comes last, so a reader that stops early never sees
    a pointer to a checkpoint it lacks."""
    folder = Path(folder)
    names = sorted(p.name for p in folder.iterdir() if p.name not in (LOCK_FILE, _INCOMING))
    names.sort(key=lambda name: name == _LATEST)
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        for name in names:
            tar.add(folder / name, arcname=name)
    return buffer.getvalue()


def unpack_folder(data: bytes, folder: str | Path) -> None:
    """Writes a :func:`pack_folder` over ``folder``: each entry replaced atomically (a file by
    ``os.replace``, a checkpoint folder by a rename), ``LATEST`` last, then the entries the
    packed folder no longer has (the checkpoints before the last) removed. A driver killed
    midway leaves a folder whose ``LATEST`` names a complete checkpoint."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    incoming = folder / _INCOMING
    shutil.rmtree(incoming, ignore_errors=True)
    incoming.mkdir()
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
        tar.extractall(incoming, filter="data")
    names = sorted(p.name for p in incoming.iterdir())
    names.sort(key=lambda name: name == _LATEST)
    for name in names:
        target, new = folder / name, incoming / name
        if new.is_dir() and target.exists():
            old = folder / f"{_INCOMING}-old-{name}"
            shutil.rmtree(old, ignore_errors=True)
            target.rename(old)
            new.rename(target)
            shutil.rmtree(old)
        else:
            os.replace(new, target)
    for path in folder.iterdir():
        if path.name not in names and path.name not in (LOCK_FILE, _INCOMING):
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    incoming.rmdir()


def _life_task(folder: str, config: dict[str, Any], snapshot: bytes | None,
               token: str | None) -> Iterator[dict[str, Any]]:
    """The Ray task of one life (a generator: one event per trip, then the summary).

    ``snapshot`` is ``None`` for shared results (``folder`` is the driver's, and ``token`` a
    file the driver wrote beside it); otherwise the driver's copy of the folder, run here in a
    scratch folder whose files go back with every event."""
    import logging

    from cogrun.experiments.life import life_events

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    where = {"host": socket.gethostname(), "pid": os.getpid()}
    yield {"start": True, **where}
    if snapshot is None:
        if token is not None and not Path(token).exists():
            yield {"unshared": f"{folder} is not on a filesystem {where['host']} shares with the "
                               f"driver (the driver's file {token} is not there): put the "
                               f"output folder on a shared filesystem, or run with results "
                               f"'driver' (--results driver)"}
            return
        for event in life_events(folder, RunConfig.from_dict(config)):
            yield {**event, **where}
        return
    scratch = Path(tempfile.mkdtemp(prefix="cogrun-life-"))
    try:
        unpack_folder(snapshot, scratch)
        for event in life_events(scratch, RunConfig.from_dict(config)):
            yield {**event, **where, "files": pack_folder(scratch)}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _lost_worker_errors(ray: Any) -> tuple[type[BaseException], ...]:
    """Ray's errors for a task whose worker or node went away (not the life's own errors)."""
    names = ("WorkerCrashedError", "NodeDiedError", "ObjectLostError", "OutOfMemoryError",
             "ObjectFetchTimedOutError", "OwnerDiedError")
    return tuple(getattr(ray.exceptions, n) for n in names if hasattr(ray.exceptions, n))


def run_on_ray(tasks: dict[str, tuple[str, dict[str, Any]]], root: str | Path, *,
               address: str | None = None, jobs: int | None = None, gpus: float = 0.0,
               results: str = "shared", retries: int = 3,
               log: Callable[[str], None] | None = print) -> dict[str, dict[str, Any]]:
    """Runs the lives ``tasks`` (name -> (folder, config dict), each folder under ``root``,
    the experiment's) as Ray tasks; returns their summaries by name.

    Connects to ``address`` (``"auto"``, ``"host:port"``, ``"ray://..."``), or uses the Ray
    already initialized in this process, or starts a local instance (with ``jobs`` CPUs) and
    shuts it down at the end. ``jobs`` caps the lives in flight (``None``:
    as many as the cluster schedules); ``gpus`` is each life's GPU share. An address where no
    cluster answers fails at once (:func:`check_address`)."""
    check_ray_arguments(address, results, gpus)
    check_count(retries, "retries", 0)
    ray = _ray()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=jobs if address is None else None,
                 include_dashboard=False, logging_level="WARNING")
    elif address is not None:
        raise ConfigError(f"Ray is already initialized in this process; address {address!r} "
                          f"cannot be used (call ray.shutdown() first, or pass no address)")
    remote = ray.remote(_life_task).options(num_cpus=1, num_gpus=gpus, max_retries=0)
    lost = _lost_worker_errors(ray)
    summaries: dict[str, dict[str, Any]] = {}
    waiting = list(tasks)  # not yet submitted
    running: dict[Any, str] = {}  # generator -> life
    attempts = dict.fromkeys(tasks, 0)
    locks: dict[str, RunDirLock] = {}
    trips = {name: RunConfig.from_dict(config).loop.trips
             for name, (_, config) in tasks.items()}
    token = None
    if results == "shared" and tasks:
        Path(root).mkdir(parents=True, exist_ok=True)  # (no life's folder: never cleared)
        token = str(Path(root) / f".cogrun-driver-{uuid.uuid4().hex}")
        Path(token).write_text(socket.gethostname())

    def say(name: str, what: str) -> None:
        if log is not None:
            left = len(tasks) - len(summaries) - len(running)
            log(f"[done {len(summaries)}, running {len(running)}, left {left}] {name} {what}")

    def submit(name: str) -> None:
        folder, config = tasks[name]
        snapshot = None
        if results == "driver":
            if name not in locks:
                try:  # the driver holds the life's folder while a node drives it
                    locks[name] = RunDirLock(folder)
                except RunDirBusyError as busy:
                    summaries[name] = {"busy": busy.holder, "trips": 0}
                    say(name, f"skipped, in use by another process ({busy.holder})")
                    return
            snapshot = pack_folder(folder)
        attempts[name] += 1
        running[remote.remote(folder, config, snapshot, token)] = name

    def finish(generator: Any, name: str, summary: dict[str, Any]) -> None:
        running.pop(generator)
        summaries[name] = summary
        if name in locks:
            locks.pop(name).release()

    try:
        while waiting or running:
            while waiting and (jobs is None or len(running) < jobs):
                submit(waiting.pop(0))
            if not running:
                continue
            ready, _ = ray.wait(list(running), num_returns=1)
            generator = ready[0]
            name = running[generator]
            try:
                event = ray.get(next(generator))
            except StopIteration:
                raise RuntimeError(f"the Ray task of {name} ended without a summary") from None
            except lost as err:
                running.pop(generator)
                if attempts[name] > retries:
                    raise RuntimeError(f"{name}: its worker was lost {attempts[name]} times "
                                       f"({type(err).__name__}); giving up") from err
                say(name, f"lost its worker ({type(err).__name__}); submitted again, to "
                          f"resume from its last checkpoint")
                waiting.insert(0, name)
                continue
            folder = tasks[name][0]
            if "files" in event:
                unpack_folder(event["files"], folder)
            place = f"on {event.get('host')} (pid {event.get('pid')})"
            if "unshared" in event:
                raise MissingError(event["unshared"])
            if "start" in event:
                say(name, f"started {place}")
            elif "trip" in event:
                row = event["trip"]
                say(name, f"{place} {row['trip']}/{trips[name]}: {trip_line(row)}")
            elif "summary" in event:
                summary = event["summary"]
                finish(generator, name, summary)
                if "busy" in summary:
                    say(name, f"skipped, in use by another process ({summary['busy']})")
                else:
                    t = summary.get("totals", {})
                    say(name, f"finished {place}: {summary['trips']} trips, "
                              f"{t.get('collisions', 0)} collisions, "
                              f"{t.get('loss_of_balance', 0)} falls, {t.get('goals', 0)} goals")
    finally:
        for generator in running:
            ray.cancel(generator, force=True)
        for lock in locks.values():
            lock.release()
        if token is not None:
            Path(token).unlink(missing_ok=True)
        if started:
            ray.shutdown()
    return summaries
