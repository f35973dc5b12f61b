"""Where a life's gradient updates run (``loop.learner``): one class per place, one interface.

The acting loop of :class:`~cogrun.runtime.loop.RuntimeLife` is the same for all three; it
calls, in each trip, :meth:`Updates.running` around the steps, :meth:`Updates.before_act`
before each decision and :meth:`Updates.stored` after each stored transition:

- :class:`InlineUpdates` (``"sync"``): ``updates_per_step`` updates after each stored step, in
  the acting thread, once ``warmup_steps`` are stored. Deterministic: a resumed life is
  bit-identical to the uninterrupted one.
- :class:`ThreadUpdates` (``"thread"``): a learner thread beside the acting loop (the paper's
  decoupled execution: the robot never waits for a gradient step), at most
  ``updates_per_step`` per stored step, never ahead of the data.
- :class:`ProcessUpdates` (``"process"``): a worker process
  (:class:`~cogrun.runtime.worker.LearnerProcess`) with its own replica of the buffers; the
  robot takes its newest weights before each decision.

Every update is :meth:`RuntimeLife.update <cogrun.runtime.loop.RuntimeLife.update>`
(one :class:`~cogrun.runtime.learner.DDPGLearner` step on a dual-buffer batch), except in the
worker process, which runs its own learner and publishes the actor's weights.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

from tensordict import TensorDictBase

from cogrun.runtime.config import RunConfig
from cogrun.runtime.learner import DDPGLearner


class RuntimeLife(Protocol):
    """What the updates use of the life (:class:`cogrun.runtime.loop.RuntimeLife`, which
    builds them: this module never imports it)."""

    config: RunConfig
    replay: Any  # a DualReplayBuffer (or a plain TorchRL buffer with ``replay.buffers``)
    learner: DDPGLearner
    acting_params: TensorDictBase
    replay_from: Path | None
    steps: int
    updates: int

    def update(self) -> dict[str, float]: ...

    def sync_acting(self) -> None: ...


__all__ = ["InlineUpdates", "ProcessUpdates", "ThreadUpdates", "Updates", "updates_for"]


class Updates:
    """The interface (and the do-nothing default of each hook) of a place where updates run.

    Args:
        life: the :class:`~cogrun.runtime.loop.RuntimeLife` whose updates these are.
    """

    def __init__(self, life: RuntimeLife) -> None:
        self.life = life

    @contextmanager
    def running(self) -> Iterator[None]:
        """Around one trip's steps: updates may run inside; none is in flight after it (the
        trip is then recorded and checkpointed), also when a step raised."""
        self.start()
        try:
            yield
        finally:
            self.stop()

    def start(self) -> None:
        """A trip begins."""

    def stop(self) -> None:
        """A trip ends: returns once no update is in flight and the life's counter is
        current."""

    def before_act(self) -> None:
        """Before each decision (the robot takes the newest learned weights)."""

    def stored(self, transition: TensorDictBase) -> None:
        """``transition`` (a batch of one) was stored in the life's buffers."""

    def updates_now(self) -> int:
        """Updates made in the life so far, also while a trip runs."""
        return self.life.updates

    def collect(self) -> None:
        """Before a checkpoint: the life's learner holds the newest networks."""

    def dump(self, folder: Path) -> None:
        """Into a checkpoint folder: whatever buffers these updates keep beyond the life's."""

    def close(self) -> None:
        """Stops whatever runs the updates (the life is closed)."""


class InlineUpdates(Updates):
    """``loop.learner="sync"``: ``updates_per_step`` updates after each stored step, in the
    acting thread, from the warm-up on."""

    def stored(self, transition: TensorDictBase) -> None:
        life, loop = self.life, self.life.config.loop
        if len(life.replay) >= loop.warmup_steps:
            for _ in range(loop.updates_per_step):
                life.update()


class ThreadUpdates(Updates):
    """``loop.learner="thread"``: a learner thread runs the updates while the robot acts."""

    def __init__(self, life: RuntimeLife) -> None:
        super().__init__(life)
        self._thread: _LearnerThread | None = None

    def start(self) -> None:
        self._thread = _LearnerThread(self.life)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            thread, self._thread = self._thread, None
            thread.stop()


class ProcessUpdates(Updates):
    """``loop.learner="process"``: the updates run in a worker process, started at the first
    trip (a resumed life's from the checkpoint's buffers, ``life.replay_from``).

    A worker that dies mid-trip stops nothing: the robot goes on acting with the last weights
    it published (the coordinator guarding every step), and ``lost`` says so for the trip's
    record. At the next trip a new worker starts from the life's learner (the networks of the
    last checkpoint) and the acting process's buffers, which hold every transition.
    """

    def __init__(self, life: RuntimeLife) -> None:
        super().__init__(life)
        self.worker = None
        self.lost = False  # the worker died in the trip under way
        self._lost_before = False

    def start(self) -> None:
        self.lost = False
        if self.worker is not None and not self.worker.alive:
            self._restart()
        self.process().go()

    def process(self):
        """The :class:`~cogrun.runtime.worker.LearnerProcess`, started on first use."""
        if self.worker is None:
            from cogrun.runtime.worker import LearnerProcess

            self.worker = LearnerProcess(self.life, replay_from=self.life.replay_from)
        return self.worker

    def _restart(self) -> None:
        """A new worker for a dead one: the life's learner and all the acting buffers."""
        import logging
        import shutil

        life = self.life
        self.worker.close()
        self.worker = None
        folder = Path(getattr(life, "run_dir", ".")) / "replay-restart"
        shutil.rmtree(folder, ignore_errors=True)
        life.replay.dumps(folder)
        life.replay_from = folder
        logging.getLogger("cogrun").warning(
            "a new learner process starts from the last checkpoint's networks and all %d "
            "transitions stored", len(life.replay))

    def _alive(self) -> bool:
        if self.worker.alive:
            return True
        if not self.lost:
            import logging

            self.lost = True
            logging.getLogger("cogrun").warning(
                "the learner process died (exit code %s): the robot goes on with the last "
                "weights it published, under the coordinator", self.worker.process.exitcode)
        return False

    def stop(self) -> None:
        if self.worker is not None and self._alive():
            self.worker.pause()
            self.worker.pull(self.life.acting_params)
            self.life.updates = self.worker.updates

    def before_act(self) -> None:
        if self._alive():
            self.worker.pull(self.life.acting_params)  # the newest learned weights

    def stored(self, transition: TensorDictBase) -> None:
        if self._alive():
            self.worker.send(transition)

    def updates_now(self) -> int:
        return self.worker.updates if self.worker is not None else self.life.updates

    def collect(self) -> None:
        if self.worker is not None and self.worker.alive:  # its networks, paused
            life = self.life
            life.learner.load_state_dict(self.worker.learner_state())
            life.updates = self.worker.updates
            life.sync_acting()

    def dump(self, folder: Path) -> None:
        if self.worker is not None and self.worker.alive:
            self.worker.dump(folder / "replay-learner")

    def close(self) -> None:
        if self.worker is not None:
            worker, self.worker = self.worker, None
            worker.close()


PLACES: dict[str, type[Updates]] = {"sync": InlineUpdates, "thread": ThreadUpdates,
                                    "process": ProcessUpdates}


def updates_for(life: RuntimeLife) -> Updates:
    """The :class:`Updates` of ``life.config.loop.learner``."""
    return PLACES[life.config.loop.learner](life)


class _LearnerThread(threading.Thread):
    """Gradient updates beside the acting loop: at most ``updates_per_step`` per stored step
    (so the learner never runs ahead of the data), from the warm-up on."""

    def __init__(self, life: RuntimeLife) -> None:
        super().__init__(name="cogrun-learner", daemon=True)
        self.life = life
        self._stop_event = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        life, loop = self.life, self.life.config.loop
        base = life.updates - life.steps * loop.updates_per_step
        try:
            while not self._stop_event.is_set():
                allowed = base + life.steps * loop.updates_per_step
                if len(life.replay) >= loop.warmup_steps and life.updates < allowed:
                    life.update()
                else:
                    self._stop_event.wait(0.001)
        except BaseException as err:  # surfaced in the acting thread by stop()
            self.error = err

    def stop(self) -> None:
        self._stop_event.set()
        self.join()
        if self.error is not None:
            raise RuntimeError("the learner thread failed") from self.error
