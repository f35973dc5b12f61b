"""The learner in a worker process (``loop.learner="process"``): gradient updates on their own
core and their own interpreter, so neither the GIL nor a gradient step ever holds the robot.

The acting process keeps the env, the coordinator, the blended policy and its dual buffers
(the rational memory feeds the experience action; the checkpoint saves them). Each stored
transition also goes, as numpy arrays, over a queue to the worker, which keeps a replica of the
dual buffers (on ``agent.device``, so the cognitive samplers run on CUDA when the learner
does), a :class:`~cogrun.runtime.learner.DDPGLearner`, and makes at most
``updates_per_step`` updates per transition received (never ahead of the data). After each
update it publishes the actor's weights to a shared-memory vector; the acting process copies
them into its actor between two steps (:meth:`LearnerProcess.pull`, about 0.1 ms).

For a checkpoint the acting process pauses the worker (every transition sent is then stored
and no update is in flight), takes its networks and optimisers, and has it dump its buffers
(with their sampler state) into the checkpoint folder as ``replay-learner``; a resumed life's
worker starts from those. A failure in the
worker is raised in the acting process with the worker's traceback.

The worker is a *spawned* interpreter (never forked: the acting process has torch, MuJoCo and
rerun threads), so a script that uses ``"process"`` must start its life under
``if __name__ == "__main__":``, as with any spawned multiprocessing. The acting process then
runs torch on one thread (its forward pass is a batch of one) and the worker on the others.

Examples:
    >>> import tempfile
    >>> from cogrun.runtime import RunConfig
    >>> from cogrun.runtime.loop import RuntimeLife
    >>> cfg = RunConfig.from_dict({"env": {"name": "cartpole", "max_steps": 40},
    ...                            "agent": {"hidden": [16]},
    ...                            "replay": {"batch_size": 8, "capacity": 500},
    ...                            "loop": {"trips": 1, "warmup_steps": 8,
    ...                                     "learner": "process", "record": False}})
    >>> life = RuntimeLife(cfg, tempfile.mkdtemp())
    >>> _ = life.run()
    >>> life.trips, life.updates <= life.steps  # never ahead of the data
    (1, True)
    >>> life.close()
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["LearnerProcess"]

_REPLY_TIMEOUT = 600.0  # seconds to wait for the worker to answer (a checkpoint's dump)


def _to_numpy(td: TensorDictBase) -> dict[tuple[str, ...], np.ndarray]:
    """A transition as plain arrays: pickled by value, not through shared-memory handles."""
    return {k if isinstance(k, tuple) else (k,): v.numpy()
            for k, v in td.items(True, True)}


def _from_numpy(data: dict[tuple[str, ...], np.ndarray]) -> TensorDict:
    first = next(iter(data.values()))
    td = TensorDict({}, batch_size=first.shape[:1])
    for key, value in data.items():
        td.set(key, torch.from_numpy(value))
    return td


class LearnerProcess:
    """Runs the updates of ``life`` (a :class:`~cogrun.runtime.loop.RuntimeLife`) in a
    spawned worker process (see the module docstring)."""

    def __init__(self, life, replay_from: Path | None = None) -> None:
        ctx = mp.get_context("spawn")
        self._ctx = ctx
        vector = life.learner.actor_vector()
        self.weights = torch.zeros_like(vector).share_memory_()
        self.weights.copy_(vector)
        self._version = ctx.Value("q", 0)
        self._updates = ctx.Value("q", life.updates)
        self._lock = ctx.Lock()
        self._seen = 0
        self._inbox = ctx.Queue()
        self._outbox = ctx.Queue()
        init = {"config": life.config.to_dict(),
                "specs": (life.env.observation_spec.clone(), life.env.action_spec.clone()),
                "learner": life.learner.state_dict(),
                "replay_from": None if replay_from is None else str(replay_from),
                "scratch": str(life.run_dir / "replay-storage-learner"),
                "device": str(life.device), "steps": life.steps, "updates": life.updates,
                "envelope": life.envelope,
                "threads": max(1, (os.cpu_count() or 2) - 1)}
        self.process = ctx.Process(target=_worker_main, name="cogrun-learner", daemon=True,
                                   args=(init, self.weights, self._version, self._updates,
                                         self._lock, self._inbox, self._outbox))
        self.process.start()
        self._expect("ready")

    @property
    def alive(self) -> bool:
        """Whether the worker process runs."""
        return self._inbox is not None and self.process.is_alive()

    @property
    def updates(self) -> int:
        """Updates the worker has made in this life (the last count once closed)."""
        if self._updates is None:
            return self._closed_updates
        return int(self._updates.value)

    def send(self, transition: TensorDictBase) -> None:
        """One stored transition (a batch of one, as the acting buffers got it)."""
        self._post(("data", _to_numpy(transition)))

    def pull(self, params: TensorDictBase) -> bool:
        """Copies the newest published weights into ``params`` (the acting actor's, from
        ``TensorDict.from_module``) when there are new ones; True if it did."""
        if self._version is None:
            raise RuntimeError("the learner process is closed: no weights to pull")
        version = self._version.value
        if version == self._seen:
            return False
        with self._lock, torch.no_grad():
            offset = 0
            for p in params.values(True, True):
                n = p.numel()
                p.copy_(self.weights[offset:offset + n].view_as(p))
                offset += n
            self._seen = self._version.value
        return True

    def pause(self) -> None:
        """Returns once every transition sent is stored and no update is in flight."""
        self._post(("pause", None))
        self._expect("paused")

    def go(self) -> None:
        self._post(("go", None))

    def learner_state(self) -> dict[str, Any]:
        """The worker's networks and optimisers (``DDPGLearner.state_dict``), pausing it
        first."""
        self.pause()
        self._post(("learner_state", None))
        return self._expect("learner_state")

    def dump(self, folder: Path) -> None:
        """The worker's buffers with their sampler state into ``folder`` (pausing it first)."""
        self.pause()
        self._post(("dump", str(folder)))
        self._expect("dumped")

    def close(self) -> None:
        """Stops the worker and frees the named semaphores of its queues, lock and counters
        (each unlinked as the last reference goes), so that no exit, even one that skips
        multiprocessing's finalizers, finds them leaked. The queues' feeder threads end
        first: a feeder holds its queue's semaphores while it runs."""
        if self._inbox is None:
            return
        if self.process.is_alive():
            self._post(("stop", None))
            self.process.join(timeout=30)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        for box in (self._inbox, self._outbox):
            box.close()
            box.join_thread()
        self._closed_updates = self.updates
        self._inbox = self._outbox = self._lock = self._version = self._updates = None

    def _post(self, message: tuple[str, Any]) -> None:
        if self._inbox is None:
            raise RuntimeError(f"the learner process is closed: cannot {message[0]!r}")
        self._inbox.put(message)

    def _expect(self, kind: str):
        while True:
            try:
                got, payload = self._outbox.get(timeout=1.0)
            except queue.Empty:
                if not self.process.is_alive():
                    raise RuntimeError(f"the learner process died (exit code "
                                       f"{self.process.exitcode}) before answering "
                                       f"{kind!r}") from None
                continue
            if got == "error":
                raise RuntimeError(f"the learner process failed:\n{payload}")
            if got == kind:
                return payload


def _worker_main(init, weights, version, updates, lock, inbox, outbox) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the acting process's to handle
    try:
        _serve(init, weights, version, updates, lock, inbox, outbox)
    except BaseException:
        outbox.put(("error", traceback.format_exc()))


def _serve(init, weights, version, updates, lock, inbox, outbox) -> None:
    import logging

    from cogrun.modules import make_ddpg_actor_critic
    from cogrun.runtime.config import RunConfig
    from cogrun.runtime.learner import DDPGLearner, make_replay, release_semaphores

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(init["threads"])
    config = RunConfig.from_dict(init["config"])
    observation_spec, action_spec = init["specs"]
    actor, critic = make_ddpg_actor_critic(observation_spec, action_spec,
                                           hidden=config.agent.hidden)
    learner = DDPGLearner(actor, critic, config.agent, init["device"])
    learner.load_state_dict(init["learner"])
    replay = make_replay(config, init["scratch"], device=init["device"],  # samplers there too
                         envelope=init["envelope"])
    if init["replay_from"] is not None:
        replay.loads(init["replay_from"])
    loop = config.loop
    stored, made = init["steps"], init["updates"]
    base = made - stored * loop.updates_per_step
    paused = False
    outbox.put(("ready", None))

    def handle(kind, payload) -> bool:
        nonlocal stored, paused
        if kind == "data":
            replay.extend(_from_numpy(payload))
            stored += 1
        elif kind == "pause":
            paused = True
            outbox.put(("paused", None))
        elif kind == "go":
            paused = False
        elif kind == "learner_state":
            outbox.put(("learner_state", learner.state_dict()))
        elif kind == "dump":
            replay.dumps(payload)
            outbox.put(("dumped", None))
        elif kind == "stop":
            return False
        return True

    while True:
        can_update = (not paused and len(replay) >= loop.warmup_steps
                      and made < base + stored * loop.updates_per_step)
        try:  # every waiting message first, so the data and commands are never behind
            message = inbox.get_nowait() if can_update else inbox.get(timeout=0.05)
        except queue.Empty:
            message = None
        if message is not None:
            if not handle(*message):
                release_semaphores(replay)  # (stopped: the replica's go with this process)
                return
            continue
        if can_update:
            learner.update(replay)
            made += 1
            vector = learner.actor_vector()
            with lock:
                weights.copy_(vector)
                version.value += 1
            updates.value = made
