"""The runtime-learning life: trips (episodes) of acting and learning, checkpointed.

:class:`RuntimeLearner` composes the four CogRun pieces with stock TorchRL, from a
:class:`~cogrun.runtime.RunConfig`: the env with a :class:`~cogrun.envs.SafetyCoordinator`
(its Rational-Agent in the fast loop), a :class:`~cogrun.modules.BlendedActor` (plus Gaussian
exploration) as the collection policy, a :class:`~cogrun.replay.DualReplayBuffer` with a
:class:`~cogrun.replay.CognitiveSampler` in each buffer, and ``DDPGLoss`` with a TD(0)
estimator, ``SoftUpdate`` and Adam on the pure actor and the critic.

Learning runs in a learner thread beside the acting loop (``loop.learner="thread"``, the
paper's decoupled execution: the robot never waits for a gradient step), or after each step
in the acting thread (``"sync"``, deterministic). Every trip records the achieved control rate,
the 99th-percentile step time and the control-deadline misses. It checkpoints at the end of
every ``checkpoint_every`` trips (:mod:`cogrun.runtime.checkpoint`): a killed process resumes
from the last checkpointed trip and loses the experience since.

The learner's networks live on ``agent.device`` (CUDA when present with ``"auto"``); the robot
acts with a CPU copy of the actor, refreshed after every update (the paper's decoupled CPU-GPU
execution), so a gradient step never holds the acting thread for longer than that copy.

A run folder holds ``config.yaml``, ``metrics.csv`` (one row per trip), ``steps.csv`` (one row
per learning step: reward, rational and stall shares, η, the obstacle distance and, in the
forest, where the robot is), ``reference.json`` (the same trip driven by the Rational-Agent
alone: the reference line), ``summary.json``, ``meanreward.png`` (:mod:`cogrun.runtime.plots`),
``episodes.rrd`` (trips and per-trip metrics, for the rerun viewer) and the checkpoints.

Examples:
    >>> import tempfile
    >>> from cogrun.runtime import RunConfig
    >>> cfg = RunConfig.from_dict({"env": {"name": "cartpole", "max_steps": 20},
    ...                            "agent": {"hidden": [32, 32]},
    ...                            "replay": {"batch_size": 16, "capacity": 1000},
    ...                            "loop": {"episodes": 1, "warmup_steps": 8,
    ...                                     "learner": "sync"}})
    >>> learner = RuntimeLearner(cfg, tempfile.mkdtemp())
    >>> trip = learner.trip()
    >>> trip["steps"] == 20 or trip["terminated"], learner.updates > 0
    (True, True)
"""

from __future__ import annotations

import copy
import csv
import json
import random
import shutil
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp
from torchrl.modules import AdditiveGaussianModule

from cogrun.envs import SafetyCoordinator
from cogrun.envs.triggers import StallTrigger
from cogrun.modules import BlendedActor, make_ddpg_actor_critic
from cogrun.runtime.checkpoint import latest_checkpoint, read_checkpoint, write_checkpoint
from cogrun.runtime.config import RunConfig
from cogrun.runtime.learner import DDPGLearner, make_replay
from cogrun.runtime.lock import LOCK_FILE, RunDirLock
from cogrun.runtime.recording import EpisodeRecorder, RerunLogger

# called after every step of an evaluation or reference trip: (base env, the step's tensordict)
StepHook = Callable[[Any, TensorDictBase], None]

__all__ = ["RuntimeLearner", "TripStats", "make_env", "rational_reference", "resolve_device",
           "summarize", "world_for_trip"]

TRIP_FIELDS = ["trip", "world", "steps", "return", "rational_fraction", "stall_fraction",
               "collisions", "loss_of_balance", "dead_zone_encounters", "dead_zones_met",
               "goal_reached", "time_to_goal", "hazards", "mean_eta", "updates",
               "control_hz", "step_ms_p99", "deadline_misses", "updates_per_s", "wall_seconds"]
# x, y: where the robot is (an env with ``position()``, the forest's own frame), else empty
STEP_FIELDS = ["trip", "step", "reward", "rational_fraction", "stall_fraction", "eta",
               "obstacle_distance", "x", "y"]


def resolve_device(name: str) -> torch.device:
    """``agent.device`` as a ``torch.device``: ``"auto"`` is CUDA when present, else CPU; a
    CUDA device asked for on a machine without one is an error, never a silent CPU run."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"agent.device is {name!r} but this machine has no CUDA device "
                         f"(torch.cuda.is_available() is False); use 'auto' or 'cpu'")
    return device


class TripStats:
    """Sums over one trip's steps: return, rational fraction (and its stall share), η, each
    reward term (under ``mean_<term>`` in :meth:`row`), and the env's own episode summary at
    the end."""

    def __init__(self) -> None:
        self.steps = 0
        self.total = 0.0
        self.rational = 0.0
        self.stall = 0.0
        self.eta = 0.0
        self.terms: dict[str, float] = {}
        self.last: dict[str, float] = {}

    def add(self, td: TensorDictBase) -> None:
        """One ``env.step`` output (root and ``next``)."""
        nxt = td.get("next")
        reward = float(nxt.get("reward").reshape(-1)[0])
        rational = float(nxt.get("rational_fraction", torch.zeros(1)).reshape(-1)[0])
        stall = float(nxt.get("stall_fraction", torch.zeros(1)).reshape(-1)[0])
        eta = float(td.get("eta", torch.zeros(1)).reshape(-1)[0])
        self.steps += 1
        self.total += reward
        self.rational += rational
        self.stall += stall
        self.eta += eta
        terms = nxt.get("reward_terms", None)
        if terms is not None:
            for name, value in terms.items(True, True):
                label = name if isinstance(name, str) else "/".join(name)
                self.terms[label] = self.terms.get(label, 0.0) + float(value.reshape(-1)[0])
        distance = nxt.get(("metrics", "obstacle_distance"), None)
        self.last = {"reward": reward, "rational_fraction": rational,
                     "stall_fraction": stall, "eta": eta,
                     "obstacle_distance": None if distance is None else float(distance)}

    def row(self, base, nxt: TensorDictBase) -> dict[str, Any]:
        """The trip's row (``base``: the bare env, for its ``summary()``)."""
        summary = base.summary() if hasattr(base, "summary") else {}
        n = max(self.steps, 1)
        row = {"world": summary.get("preset", ""), "steps": self.steps, "return": self.total,
               "rational_fraction": self.rational / n, "stall_fraction": self.stall / n,
               "collisions": summary.get("collisions", 0),
               "loss_of_balance": bool(summary.get("loss_of_balance",
                                                   bool(nxt.get("failure", False)))),
               "dead_zone_encounters": summary.get("dead_zone_encounters", 0),
               # which of the forest's dead zones (a JSON list: a scorer's view, for "at most
               # one encounter per dead zone per life")
               "dead_zones_met": json.dumps(summary["dead_zones_met"])
               if "dead_zones_met" in summary else None,
               "goal_reached": bool(summary.get("goal_reached", False)),
               "time_to_goal": summary.get("time_to_goal"),
               "hazards": summary.get("hazards"),
               "mean_eta": self.eta / n}
        row.update({f"mean_{k}": v / n for k, v in sorted(self.terms.items())})
        return row


def make_env(config: RunConfig):
    """``(base env, env with the coordinator, blending envelope)`` for ``config.env``, the
    coordinator's trigger as ``config.coordinator`` says (``"energy"`` on the blending
    envelope, ``"shield"`` with the env's :meth:`~cogrun.envs.ForestNav.shield_model`; with
    ``stall``, inside a :class:`~cogrun.envs.triggers.StallTrigger` on the Rational-Agent's
    :meth:`~cogrun.modules.CBFNavigator.distance_to_goal`: the way still to drive on the
    robot's map)."""
    e = config.env
    if e.name == "forest-nav":
        from cogrun.envs.forest import ForestNav

        world = e.world_schedule[0][0] if e.world_schedule else e.world
        base = ForestNav(robot=e.robot, world=world, action_mode=e.action_mode,
                         perception=e.perception, max_steps=e.max_steps,
                         world_per_episode=e.world_per_episode,
                         safety_bounds=e.safety_bounds or None, seed=config.seed)
        rational, safety_set = base.rational_agent(), base.safety_set
        envelope = base.blending_envelope(band=config.agent.blend_band)
    else:
        from cogrun.envs.cartpole import SafeCartPole

        extra = {"friction_shift": (10.0, 40.0), "actuator_noise": 1.0, "disturbance": 5.0} \
            if e.unknown_unknowns else {}
        base = SafeCartPole(max_steps=e.max_steps, seed=config.seed, reset_mode=e.reset_mode,
                            **extra)
        rational, safety_set = base.rational_agent(), base.switching_set()
        envelope = base.envelope
    c = config.coordinator
    trigger: str | StallTrigger = c.trigger
    if c.stall:  # progress: along the Rational-Agent's map when it has one
        distance = getattr(rational, "distance_to_goal", None) or base.goal_distance
        trigger = StallTrigger(c.trigger, distance, patience=c.stall_patience,
                               progress=c.stall_progress, resume=c.stall_resume,
                               setback=c.stall_setback, escalate=c.stall_escalate,
                               finish=c.stall_finish, dt=1.0 / base.fast_hz)
    kwargs: dict[str, Any] = {"trigger": trigger, "hysteresis": c.hysteresis}
    if c.trigger == "energy":
        kwargs.update(envelope=envelope, epsilon=c.epsilon, dwell=c.dwell)
    elif c.trigger == "shield":
        kwargs.update(horizon=c.horizon, **base.shield_model())
    weight = getattr(base, "activation_weight", 1.0)
    coordinator = SafetyCoordinator(rational, safety_set, activation_weight=weight, **kwargs)
    return base, TransformedEnv(base, coordinator), envelope


def world_for_trip(config: RunConfig, trip: int) -> str:
    """The world of trip ``trip`` (1-based) in ``env.world_schedule`` (the last world stays
    after the schedule ends), else ``env.world``."""
    schedule = config.env.world_schedule
    if not schedule:
        return config.env.world
    end = 0
    for world, trips in schedule:
        end += trips
        if trip <= end:
            return world
    return schedule[-1][0]


def rational_reference(config: RunConfig, on_step: StepHook | None = None) -> dict[str, Any]:
    """The life's first trip driven by the Rational-Agent alone (no learning, no switching:
    the verified controller at every fast step), in the same world: the reference line of the
    paper's Fig. 3. Returns its :class:`TripStats` row (``rational_fraction`` 1).
    ``on_step(env, td)`` is called after every step with the env and the step's tensordict
    (``examples/plot_trip.py`` draws the path from it)."""
    base, _, _ = make_env(config)
    agent = base.rational_agent()
    base.set_supervisor(lambda safety_state, state, action: agent.control(state))
    stats = TripStats()
    td = base.reset()  # (never activate()d: no hand-over happens, the agent drives alone)
    start = time.perf_counter()
    while True:
        td.set("action", torch.zeros(base.action_spec.shape))
        td = base.step(td)
        stats.add(td)
        if on_step is not None:
            on_step(base, td)
        if bool(td["next", "done"]):
            break
        td = step_mdp(td)
    row = stats.row(base, td["next"])
    row.update(rational_fraction=1.0, wall_seconds=time.perf_counter() - start)
    base.close(raise_if_closed=False)
    return row


class RuntimeLearner:
    """One robot's runtime-learning life in ``run_dir`` (see the module docstring).

    Args:
        config: the life's :class:`RunConfig` (validated here; written to
            ``run_dir/config.yaml``).
        run_dir: the run folder: ``config.yaml``, ``metrics.csv`` (one row per trip),
            ``summary.json`` and the checkpoints.
        resume: continue the life from the folder's checkpoint (its config must be this one).
        progress: a progress bar per trip (on stderr) with live return, rational fraction,
            collisions, η and updates/s.
        record: override ``loop.record`` for this process (``cogrun eval`` records nothing).
    """

    def __init__(self, config: RunConfig, run_dir: str | Path, *, resume: bool = False,
                 progress: bool = False, record: bool | None = None) -> None:
        self.config = config.validate()
        self.run_dir = Path(run_dir)
        self.device = resolve_device(config.agent.device)  # (one it lacks: before any folder)
        created = not self.run_dir.exists()
        self._dir_lock: RunDirLock | None = RunDirLock(self.run_dir)  # or RunDirBusyError
        self._threads_before = torch.get_num_threads()  # given back by close()
        try:
            self._setup(config, resume, progress, record)
        except BaseException:
            torch.set_num_threads(self._threads_before)
            self._dir_lock.release()
            self._dir_lock = None
            if created and {p.name for p in self.run_dir.iterdir()} <= {LOCK_FILE}:
                shutil.rmtree(self.run_dir)  # a life that never started leaves no folder
            raise

    def _setup(self, config: RunConfig, resume: bool, progress: bool,
               record: bool | None) -> None:
        torch.manual_seed(config.seed)
        np.random.seed(config.seed)
        random.seed(config.seed)
        if config.loop.torch_threads:  # (one thread: the same numbers on any machine)
            torch.set_num_threads(config.loop.torch_threads)
        elif config.loop.learner == "process":
            torch.set_num_threads(1)  # the robot's forward pass; the worker has the other cores
        self.progress = progress
        self.base, self.env, self.envelope = make_env(config)
        spec = self.env.action_spec
        # the robot acts with `actor` (CPU); the learner trains its own copy on `device`
        self.actor, critic = make_ddpg_actor_critic(
            self.env.observation_spec, spec, hidden=config.agent.hidden)
        self.replay = make_replay(config, self.run_dir / "replay-storage",
                                  envelope=self.envelope)
        half_range = (spec.space.high - spec.space.low) / 2
        modules = []
        if config.agent.blend:
            modules.append(BlendedActor(self.actor, memory=self.replay, envelope=self.envelope,
                                        k=config.agent.blend_k, action_spec=spec))
        else:
            modules.append(self.actor)
        self.noise = AdditiveGaussianModule(spec=spec, sigma_init=1.0, sigma_end=1.0,
                                            annealing_num_steps=1,
                                            mean=0.0,
                                            std=(config.agent.noise_sigma * half_range).tolist())
        self.policy = TensorDictSequential(*modules, self.noise)
        self.learning = DDPGLearner(copy.deepcopy(self.actor), critic, config.agent,
                                    self.device)
        self.loss, self.target_updater = self.learning.loss, self.learning.target_updater
        self.optim_actor, self.optim_critic = (self.learning.optim_actor,
                                               self.learning.optim_critic)
        self.trips = 0
        self.steps = 0
        self.updates = 0
        self._params_lock = threading.Lock()
        self._acting_params = TensorDict.from_module(self.actor)
        self._sync_acting()
        self.history: list[dict[str, Any]] = []
        self.recorder: EpisodeRecorder | None = None
        self.logger: RerunLogger | None = None
        self._train_logger: RerunLogger | None = None
        self._worker = None  # loop.learner="process": started at the first trip
        self._world: str | None = None  # env.world_schedule: the world the env is in
        self._replay_from: Path | None = None
        if resume:
            self.resume()  # raises before anything is written when the config is not the run's
        elif latest_checkpoint(self.run_dir) is not None:
            raise FileExistsError(f"{self.run_dir} already holds a run: resume it "
                                  f"(resume=True, `cogrun train --resume`) or pick another "
                                  f"folder")
        else:
            set_aside_records(self.run_dir)  # a life that never checkpointed: not mixed in
        config.save(self.run_dir / "config.yaml")  # (a resumed life may be longer now)
        if config.loop.record if record is None else record:
            # (a resumed life records its further trips in a file of its own)
            name = "episodes.rrd" if self.trips == 0 else f"episodes-from-trip{self.trips + 1}.rrd"
            self.recorder = EpisodeRecorder(self.run_dir / name)
            self.logger = RerunLogger("trips", self.run_dir, recording=self.recorder.rec,
                                      timeline="trip")
            self._train_logger = RerunLogger("learner", self.run_dir,
                                             recording=self.recorder.rec, timeline="update")
            if self.trips == 0:
                self.logger.log_hparams(config.to_dict())
        reference = self.run_dir / "reference.json"
        if reference.exists():
            self.reference = json.loads(reference.read_text())
        else:  # the Rational-Agent alone on the life's first trip: the reference line
            self.reference = rational_reference(config)
            reference.write_text(json.dumps(self.reference, indent=1, default=str))

    # ------------------------------------------------------------------ learning
    def update(self) -> dict[str, float]:
        """One DDPG update on a dual-buffer batch (cognitive ranks against the newest)."""
        losses = self.learning.update(self.replay)
        self._sync_acting()
        self.updates += 1
        if self._train_logger is not None and self.updates % 50 == 0:
            self._train_logger.log_metrics(losses, step=self.updates)
        return losses

    def _sync_acting(self) -> None:
        """The acting actor takes the learned weights (the acting thread never sees a
        half-written copy)."""
        with self._params_lock, torch.no_grad():
            self._acting_params.update_(self.loss.actor_network_params.data)

    def trip(self, *, learn: bool = True, on_step: StepHook | None = None) -> dict[str, Any]:
        """One trip: act (the coordinator guarding every fast step), store, learn. With
        ``learn=False`` (evaluation): no exploration noise, nothing stored, no update, no
        checkpoint, and the life's counters stay as they are.

        ``loop.learner="thread"`` runs the updates in a learner thread while the robot acts
        (at most ``updates_per_step`` per stored step, never ahead of the data);
        ``"sync"`` runs them after each step in the acting thread (deterministic: a resumed
        life is bit-identical). Each step's wall time is measured against the learning
        period ``1 / learning_hz``: a step slower than it is a control-deadline miss.
        ``on_step(env, td)`` (evaluation only) is called after every step with the base env
        and the step's tensordict."""
        if not learn:
            return self._evaluate_trip(on_step)
        if on_step is not None:
            raise ValueError("on_step is for evaluation trips (learn=False)")
        self._enter_world(self.trips + 1)
        start = time.perf_counter()
        td = self.env.reset()
        stats = TripStats()
        updates_before = self.updates
        cfg = self.config.loop
        period = 1.0 / float(getattr(self.base, "frequency", 20.0))
        latencies: list[float] = []
        step_rows: list[dict[str, Any]] = []
        position = getattr(self.base, "position", None)

        def where() -> dict[str, float]:
            if position is None:
                return {}
            x, y = position()[:2]
            return {"x": round(float(x), 3), "y": round(float(y), 3)}

        bar = self._progress_bar()
        learner = _LearnerThread(self) if cfg.learner == "thread" else None
        if learner is not None:
            learner.start()
        worker = self._learner_process() if cfg.learner == "process" else None
        if worker is not None:
            worker.go()
        if self.recorder is not None:
            self.recorder.start_trip(self.trips + 1, getattr(self.base, "world", None),
                                     getattr(self.base, "_origin", None))
        try:
            while True:
                t0 = time.perf_counter()
                if worker is not None:
                    worker.pull(self._acting_params)  # the newest learned weights
                with self._params_lock, torch.no_grad():
                    td = self.policy(td)
                td = self.env.step(td)
                transition = _transition(td)
                self.replay.extend(transition)
                nxt = td["next"]
                stats.add(td)
                self.steps += 1
                if worker is not None:
                    worker.send(transition)
                elif learner is None and len(self.replay) >= cfg.warmup_steps:
                    for _ in range(cfg.updates_per_step):
                        self.update()
                # the time from this decision to the next one: what the robot waited
                latencies.append(time.perf_counter() - t0)
                step_rows.append({"trip": self.trips + 1, "step": stats.steps, **stats.last,
                                  **where()})
                if self.recorder is not None:
                    frame = None
                    if cfg.camera_every and (stats.steps - 1) % cfg.camera_every == 0:
                        frame = self.base.render()
                    self.recorder.log_step(stats.steps - 1, td, frame=frame)
                if bar is not None:
                    bar.update(1)
                    if stats.steps % 20 == 0:
                        bar.set_postfix(self._live(stats, updates_before, start), refresh=False)
                if bool(nxt["done"]):
                    break
                td = step_mdp(td)
        finally:
            if learner is not None:
                learner.stop()  # no update in flight while the trip is recorded and saved
            if worker is not None:
                worker.pause()
                worker.pull(self._acting_params)
                self.updates = worker.updates
            if bar is not None:
                bar.close()
        self.trips += 1
        if self.recorder is not None:
            self.recorder.end_trip()
        wall = time.perf_counter() - start
        lat = np.asarray(latencies)
        row = {"trip": self.trips, **stats.row(self.base, nxt),
               "updates": self.updates - updates_before,
               "control_hz": stats.steps / float(lat.sum()),
               "step_ms_p99": 1e3 * float(np.percentile(lat, 99)),
               "deadline_misses": int((lat > period).sum()),
               "updates_per_s": (self.updates - updates_before) / wall,
               "terminated": bool(nxt["terminated"]),
               "wall_seconds": wall}
        self.history.append(row)
        self._write_metrics(row)
        _append_csv(self.run_dir / "steps.csv", STEP_FIELDS, step_rows)
        if self.logger is not None:
            self.logger.log_metrics({k: float(v) for k, v in row.items()
                                     if isinstance(v, (int, float)) and k != "trip"},
                                    step=self.trips)
        if self.trips % cfg.checkpoint_every == 0:
            self.checkpoint()
        return row

    def _enter_world(self, trip: int) -> None:
        """Switches the env to trip ``trip``'s world of ``env.world_schedule`` (the learner
        stays as it is: the non-stationary transfer)."""
        if not self.config.env.world_schedule:
            return
        world = world_for_trip(self.config, trip)
        if world != self._world:  # (a resumed life's env enters its trip's world here)
            self.base.set_world(world)
            self._world = world

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=int(getattr(self.base, "max_steps", 0)) or None,
                    desc=f"trip {self.trips + 1}/{self.config.loop.episodes}", unit="step",
                    file=sys.stderr, dynamic_ncols=True, leave=True, mininterval=0.5)

    def _live(self, stats: TripStats, updates_before: int, start: float) -> dict[str, str]:
        elapsed = time.perf_counter() - start
        summary = self.base.summary() if hasattr(self.base, "summary") else {}
        return {"return": f"{stats.total:.0f}",
                "rational": f"{100 * stats.rational / stats.steps:.0f}%",
                "collisions": str(summary.get("collisions", 0)),
                "eta": f"{stats.eta / stats.steps:.2f}",
                "upd/s": f"{(self._updates_now() - updates_before) / elapsed:.0f}"}

    def _updates_now(self) -> int:
        return self._worker.updates if self._worker is not None else self.updates

    def _learner_process(self):
        """The worker process of ``loop.learner="process"``, started on first use (a resumed
        life's from the checkpoint's buffers)."""
        if self._worker is None:
            from cogrun.runtime.worker import LearnerProcess

            self._worker = LearnerProcess(self, replay_from=self._replay_from)
        return self._worker

    def close(self) -> None:
        """Stops the learner process (if any), closes the recording and lets the run folder's
        lock go."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self._dir_lock is not None:
            self._dir_lock.release()
            self._dir_lock = None
            torch.set_num_threads(self._threads_before)

    def _evaluate_trip(self, on_step: StepHook | None = None) -> dict[str, Any]:
        start = time.perf_counter()
        policy = self.policy[0]  # the (blended) actor, without the exploration noise
        td = self.env.reset()
        stats = TripStats()
        try:
            while True:
                with torch.no_grad():
                    td = policy(td)
                td = self.env.step(td)
                stats.add(td)
                if on_step is not None:
                    on_step(self.base, td)
                # nothing is stored, but the experience action is ranked against the newest
                # transition, as in a learning trip
                self.replay.set_query(td.exclude("collector"))
                if bool(td["next", "done"]):
                    break
                td = step_mdp(td)
        finally:
            self.replay.set_query(None)
        return {**stats.row(self.base, td["next"]), "wall_seconds": time.perf_counter() - start}

    def run(self, episodes: int | None = None) -> list[dict[str, Any]]:
        """Trips until the life has ``episodes`` of them (the config's by default), then a
        final checkpoint and ``summary.json``."""
        target = self.config.loop.episodes if episodes is None else episodes
        while self.trips < target:
            self.trip()
        self.checkpoint()
        if self.recorder is not None:
            self.recorder.rec.flush()
        (self.run_dir / "summary.json").write_text(json.dumps(self.summary(), indent=1,
                                                              default=str))
        from cogrun.runtime.plots import plot_run

        plot_run(self.run_dir)
        return self.history

    def summary(self) -> dict[str, Any]:
        """The life so far: counters, the first and last trips against the reference, and
        every trip's row."""
        return {"trips": self.trips, "steps": self.steps, "updates": self.updates,
                "device": str(self.device), "reference": self.reference,
                "totals": summarize(self.history), "history": self.history}

    def _write_metrics(self, row: dict[str, Any]) -> None:
        terms = sorted(k for k in row if k.startswith("mean_") and k != "mean_eta")
        _append_csv(self.run_dir / "metrics.csv", TRIP_FIELDS + terms, [row])

    # ------------------------------------------------------------------ nothing is lost
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": self.config.identity(),  # checked on resume
            "loss": self.loss.state_dict(),  # actor, critic and their target networks
            "optim_actor": self.optim_actor.state_dict(),
            "optim_critic": self.optim_critic.state_dict(),
            "noise": self.noise.state_dict(),
            "counters": {"trips": self.trips, "steps": self.steps, "updates": self.updates},
            "history": self.history,
            # what the life's numbers depend on beyond the config: a resume under another
            # thread count is no longer the same life to the last digit
            "torch_threads": torch.get_num_threads(),
            # the Rational-Agent's memory of this forest (sensed obstacles, felt hazards)
            "map": None if getattr(self.base, "runtime_map", None) is None
            else self.base.runtime_map.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
                    "python": random.getstate(), "env": _env_rng(self.base)},
        }

    def checkpoint(self) -> Path:
        """Writes the whole life (networks, optimisers, targets, both buffers with their
        samplers, RNG states, counters, config) atomically."""
        if self._worker is not None:  # its networks, paused; its buffers dumped below
            self.learning.load_state_dict(self._worker.learning_state())
            self.updates = self._worker.updates
            self._sync_acting()

        def extra(folder: Path) -> None:
            self.replay.dumps(folder / "replay")
            if self._worker is not None:
                self._worker.dump(folder / "replay-learner")

        return write_checkpoint(self.run_dir, self.state_dict(), extra)

    def resume(self) -> None:
        """Continues from the run folder's checkpoint (refusing another config's)."""
        # a checkpoint written before a config field existed holds that field's default
        ckpt = read_checkpoint(self.run_dir, config=self.config.identity(),
                               normalise=lambda saved: RunConfig.from_dict(saved).identity())
        state, path = ckpt["state"], ckpt["path"]
        learner_replay = path / "replay-learner"
        self._replay_from = learner_replay if learner_replay.exists() else path / "replay"
        self.loss.load_state_dict(state["loss"])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.noise.load_state_dict(state["noise"])
        self.replay.loads(path / "replay")
        counters = state["counters"]
        self.trips, self.steps, self.updates = (counters["trips"], counters["steps"],
                                                counters["updates"])
        self.history = list(state["history"])
        threads = state.get("torch_threads")
        if threads is not None and threads != torch.get_num_threads():
            warnings.warn(f"{self.run_dir} ran with {threads} torch thread(s), this process "
                          f"runs {torch.get_num_threads()}: the resumed life is not the "
                          f"uninterrupted one to the last digit (set loop.torch_threads)",
                          RuntimeWarning, stacklevel=3)
        runtime_map = getattr(self.base, "runtime_map", None)
        if state.get("map") is not None and runtime_map is not None:
            runtime_map.load_state_dict(state["map"])
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        _set_env_rng(self.base, rng["env"])
        self._sync_acting()
        self._rewrite_metrics()

    def _rewrite_metrics(self) -> None:
        """metrics.csv and steps.csv as of the checkpoint (rows of trips lost in a crash are
        dropped)."""
        path = self.run_dir / "metrics.csv"
        if path.exists():
            path.unlink()
        for row in self.history:
            self._write_metrics(row)
        steps = self.run_dir / "steps.csv"
        if steps.exists():
            with steps.open(newline="") as f:
                kept = [r for r in csv.DictReader(f) if int(r["trip"]) <= self.trips]
            steps.unlink()
            _append_csv(steps, STEP_FIELDS, kept)


class _LearnerThread(threading.Thread):
    """Gradient updates beside the acting loop: at most ``updates_per_step`` per stored step
    (so the learner never runs ahead of the data), from the warm-up on."""

    def __init__(self, learner: RuntimeLearner) -> None:
        super().__init__(name="cogrun-learner", daemon=True)
        self.learner = learner
        self._stop_event = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        learner, cfg = self.learner, self.learner.config.loop
        base = learner.updates - learner.steps * cfg.updates_per_step
        try:
            while not self._stop_event.is_set():
                allowed = base + learner.steps * cfg.updates_per_step
                if len(learner.replay) >= cfg.warmup_steps and learner.updates < allowed:
                    learner.update()
                else:
                    self._stop_event.wait(0.001)
        except BaseException as err:  # surfaced in the acting thread by stop()
            self.error = err

    def stop(self) -> None:
        self._stop_event.set()
        self.join()
        if self.error is not None:
            raise RuntimeError("the learner thread failed") from self.error


def summarize(history: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals over trips: safety events, goals, and the first and last thirds' goals, mean
    return and mean time to goal over the trips that reached it (the improvement a
    runtime-learning life should show)."""
    if not history:
        return {}
    third = max(1, len(history) // 3)

    def mean(rows, key):
        values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
        return float(np.mean(values)) if values else None

    first, last = history[:third], history[-third:]
    return {"collisions": int(sum(int(r["collisions"]) for r in history)),
            "loss_of_balance": int(sum(bool(r["loss_of_balance"]) for r in history)),
            "dead_zone_encounters": int(sum(int(r.get("dead_zone_encounters", 0))
                                            for r in history)),
            "goals": int(sum(bool(r["goal_reached"]) for r in history)),
            "first_trips": len(first), "last_trips": len(last),
            "first_goals": int(sum(bool(r["goal_reached"]) for r in first)),
            "last_goals": int(sum(bool(r["goal_reached"]) for r in last)),
            "first_return": mean(first, "return"), "last_return": mean(last, "return"),
            "first_time_to_goal": mean(first, "time_to_goal"),
            "last_time_to_goal": mean(last, "time_to_goal"),
            "best_time_to_goal": min((float(r["time_to_goal"]) for r in history
                                      if r.get("time_to_goal") not in (None, "")),
                                     default=None),
            "mean_rational_fraction": mean(history, "rational_fraction")}


#: what a life writes in its folder besides its checkpoints (and the folder's lock)
RECORD_FILES = ("config.yaml", "metrics.csv", "steps.csv", "summary.json", "reference.json",
                "meanreward.png", "replay-storage")


def set_aside_records(run_dir: Path) -> Path | None:
    """Moves the records of a life that never checkpointed (killed during its first trip, or
    a fresh clone's stored results, whose checkpoints are not committed) into
    ``run_dir/replaced-<UTC time>/``, with a warning naming it, so a new life starts on clean
    files instead of appending to another's; returns that folder (``None``: nothing there).

    Examples:
        >>> import tempfile, warnings
        >>> run = Path(tempfile.mkdtemp())
        >>> _ = (run / "metrics.csv").write_text("trip\\n1\\n")
        >>> with warnings.catch_warnings(record=True):
        ...     moved = set_aside_records(run)
        >>> sorted(p.name for p in moved.iterdir()), (run / "metrics.csv").exists()
        (['metrics.csv'], False)
    """
    run_dir = Path(run_dir)
    found = [run_dir / name for name in RECORD_FILES if (run_dir / name).exists()]
    found += sorted(run_dir.glob("episodes*.rrd"))
    if not found:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    aside = run_dir / f"replaced-{stamp}"
    n = 1
    while aside.exists():
        n += 1
        aside = run_dir / f"replaced-{stamp}-{n}"
    aside.mkdir()
    for path in found:
        path.rename(aside / path.name)
    warnings.warn(f"{run_dir} held the records of a life with no checkpoint "
                  f"({', '.join(p.name for p in found)}); they are moved to {aside} and a new "
                  f"life starts", RuntimeWarning, stacklevel=3)
    return aside


def _append_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    """Appends ``rows``; a file that exists keeps its own header (a life begun before a
    column was added goes on without it, its columns never shifted)."""
    new = not path.exists()
    if not new:
        with path.open(newline="") as f:
            fields = next(csv.reader(f), None) or fields
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerows(rows)


def _transition(td: TensorDictBase) -> TensorDictBase:
    """The step's transition as a batch of one, for ``DualReplayBuffer.extend``."""
    return td.exclude("collector").unsqueeze(0)


def _env_rng(base) -> dict[str, Any]:
    rng = getattr(base, "_rng", None)
    state = {"bit_generator": rng.bit_generator.state} if rng is not None else {}
    episode = getattr(base, "_episode", None)
    if episode is not None:
        state["episode"] = episode
    return state


def _set_env_rng(base, state: dict[str, Any]) -> None:
    rng = getattr(base, "_rng", None)
    if rng is not None and "bit_generator" in state:
        rng.bit_generator.state = state["bit_generator"]
    if "episode" in state:
        base._episode = state["episode"]
