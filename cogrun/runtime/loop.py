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

import csv
import json
import random
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from cogrun.envs import SafetyCoordinator
from cogrun.modules import BlendedActor, make_ddpg_actor_critic
from cogrun.replay import CognitiveSampler, DualReplayBuffer
from cogrun.runtime.checkpoint import latest_checkpoint, read_checkpoint, write_checkpoint
from cogrun.runtime.config import RunConfig
from cogrun.runtime.recording import EpisodeRecorder

__all__ = ["RuntimeLearner", "make_env"]

TRIP_FIELDS = ["trip", "steps", "return", "rational_fraction", "collisions", "loss_of_balance",
               "dead_zone_encounters", "goal_reached", "time_to_goal", "mean_eta", "updates",
               "control_hz", "step_ms_p99", "deadline_misses", "updates_per_s", "wall_seconds"]


def make_env(config: RunConfig):
    """``(base env, env with the coordinator, blending envelope)`` for ``config.env``."""
    e = config.env
    if e.name == "forest-nav":
        from cogrun.envs.forest import ForestNav

        base = ForestNav(robot=e.robot, world=e.world, action_mode=e.action_mode,
                         perception=e.perception, max_steps=e.max_steps,
                         world_per_episode=e.world_per_episode, seed=config.seed)
        coordinator = SafetyCoordinator(base.rational_agent(), base.safety_set,
                                        activation_weight=base.activation_weight)
        envelope = base.blending_envelope()
    else:
        from cogrun.envs.cartpole import SafeCartPole

        extra = {"friction_shift": (10.0, 40.0), "actuator_noise": 1.0, "disturbance": 5.0} \
            if e.unknown_unknowns else {}
        base = SafeCartPole(max_steps=e.max_steps, seed=config.seed, **extra)
        coordinator = SafetyCoordinator(base.rational_agent(), base.switching_set())
        envelope = base.envelope
    return base, TransformedEnv(base, coordinator), envelope


class RuntimeLearner:
    """One robot's runtime-learning life in ``run_dir`` (see the module docstring).

    Args:
        config: the life's :class:`RunConfig` (validated here; written to
            ``run_dir/config.yaml``).
        run_dir: the run folder: ``config.yaml``, ``metrics.csv`` (one row per trip),
            ``summary.json`` and the checkpoints.
        resume: continue the life from the folder's checkpoint (its config must be this one).
    """

    def __init__(self, config: RunConfig, run_dir: str | Path, *, resume: bool = False
                 ) -> None:
        self.config = config.validate()
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(config.seed)
        np.random.seed(config.seed)
        random.seed(config.seed)
        self.base, self.env, self.envelope = make_env(config)
        spec = self.env.action_spec
        self.actor, self.critic = make_ddpg_actor_critic(
            self.env.observation_spec, spec, hidden=config.agent.hidden)
        k_l, k_r = config.replay.split()
        r = config.replay
        sampler = None
        if r.sampler == "cognitive":
            def sampler():
                return CognitiveSampler(num_families=r.num_families,
                                        family_criterion=r.family_criterion, decay=r.decay)
        self.replay = DualReplayBuffer(
            capacity=r.capacity, k_learning=k_l, k_rational=k_r, sampler=sampler,
            storage=r.storage, scratch_dir=self.run_dir / "replay-storage")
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
        self.loss = DDPGLoss(actor_network=self.actor, value_network=self.critic)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=config.agent.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=config.agent.tau)
        self.optim_actor = torch.optim.Adam(self.loss.actor_network_params.values(True, True),
                                            lr=config.agent.actor_lr)
        self.optim_critic = torch.optim.Adam(self.loss.value_network_params.values(True, True),
                                             lr=config.agent.critic_lr)
        self.trips = 0
        self.steps = 0
        self.updates = 0
        self._params_lock = threading.Lock()
        self.history: list[dict[str, Any]] = []
        self.recorder: EpisodeRecorder | None = None
        if resume:
            self.resume()  # raises before anything is written when the config is not the run's
        elif latest_checkpoint(self.run_dir) is not None:
            raise FileExistsError(f"{self.run_dir} already holds a run: resume it "
                                  f"(resume=True, `cogrun train --resume`) or pick another "
                                  f"folder")
        config.save(self.run_dir / "config.yaml")  # (a resumed life may be longer now)
        if config.loop.record:  # a resumed life records its further trips in a file of its own
            name = "episodes.rrd" if self.trips == 0 else f"episodes-from-trip{self.trips + 1}.rrd"
            self.recorder = EpisodeRecorder(self.run_dir / name)

    # ------------------------------------------------------------------ learning
    def update(self) -> dict[str, float]:
        """One DDPG update on a dual-buffer batch (cognitive ranks against the newest)."""
        batch = self.replay.sample()
        out = self.loss(batch)
        self.optim_actor.zero_grad()
        self.optim_critic.zero_grad()
        # the actor loss reads the critic (detached): both backward before either step
        (out["loss_actor"] + out["loss_value"]).backward()
        with self._params_lock:  # the acting thread never sees a half-written step
            self.optim_critic.step()
            self.optim_actor.step()
            self.target_updater.step()
        self.updates += 1
        return {"loss_actor": float(out["loss_actor"].detach()),
                "loss_value": float(out["loss_value"].detach())}

    def trip(self, *, learn: bool = True) -> dict[str, Any]:
        """One trip: act (the coordinator guarding every fast step), store, learn. With
        ``learn=False`` (evaluation): no exploration noise, nothing stored, no update, no
        checkpoint, and the life's counters stay as they are.

        ``loop.learner="thread"`` runs the updates in a learner thread while the robot acts
        (at most ``updates_per_step`` per stored step, never ahead of the data);
        ``"sync"`` runs them after each step in the acting thread (deterministic: a resumed
        life is bit-identical). Each step's wall time is measured against the learning
        period ``1 / learning_hz``: a step slower than it is a control-deadline miss."""
        if not learn:
            return self._evaluate_trip()
        start = time.perf_counter()
        td = self.env.reset()
        total, rational, eta, steps = 0.0, 0.0, 0.0, 0
        updates_before = self.updates
        cfg = self.config.loop
        period = 1.0 / float(getattr(self.base, "frequency", 20.0))
        latencies: list[float] = []
        learner = _LearnerThread(self) if cfg.learner == "thread" else None
        if learner is not None:
            learner.start()
        if self.recorder is not None:
            self.recorder.start_trip(self.trips + 1, getattr(self.base, "world", None),
                                     getattr(self.base, "_origin", None))
        try:
            while True:
                t0 = time.perf_counter()
                with self._params_lock, torch.no_grad():
                    td = self.policy(td)
                td = self.env.step(td)
                self.replay.extend(_transition(td))
                nxt = td["next"]
                total += float(nxt["reward"])
                rational += float(nxt["rational_fraction"])
                eta += float(td.get("eta", torch.zeros(1)).mean())
                steps += 1
                self.steps += 1
                if learner is None and len(self.replay) >= cfg.warmup_steps:
                    for _ in range(cfg.updates_per_step):
                        self.update()
                # the time from this decision to the next one: what the robot waited
                latencies.append(time.perf_counter() - t0)
                if self.recorder is not None:
                    self.recorder.log_step(steps - 1, td)
                if bool(nxt["done"]):
                    break
                td = step_mdp(td)
        finally:
            if learner is not None:
                learner.stop()  # no update in flight while the trip is recorded and saved
        self.trips += 1
        if self.recorder is not None:
            self.recorder.end_trip()
        wall = time.perf_counter() - start
        summary = self.base.summary() if hasattr(self.base, "summary") else {}
        lat = np.asarray(latencies)
        row = {"trip": self.trips, "steps": steps, "return": total,
               "rational_fraction": rational / steps,
               "collisions": summary.get("collisions", 0),
               "loss_of_balance": bool(summary.get("loss_of_balance",
                                                   bool(nxt.get("failure", False)))),
               "dead_zone_encounters": summary.get("dead_zone_encounters", 0),
               "goal_reached": bool(summary.get("goal_reached", False)),
               "time_to_goal": summary.get("time_to_goal"),
               "mean_eta": eta / steps, "updates": self.updates - updates_before,
               "control_hz": steps / float(lat.sum()),
               "step_ms_p99": 1e3 * float(np.percentile(lat, 99)),
               "deadline_misses": int((lat > period).sum()),
               "updates_per_s": (self.updates - updates_before) / wall,
               "terminated": bool(nxt["terminated"]),
               "wall_seconds": wall}
        self.history.append(row)
        self._write_metrics(row)
        if self.trips % cfg.checkpoint_every == 0:
            self.checkpoint()
        return row

    def _evaluate_trip(self) -> dict[str, Any]:
        start = time.perf_counter()
        policy = self.policy[0]  # the (blended) actor, without the exploration noise
        td = self.env.reset()
        total, rational, steps = 0.0, 0.0, 0
        while True:
            with torch.no_grad():
                td = policy(td)
            td = self.env.step(td)
            nxt = td["next"]
            total += float(nxt["reward"])
            rational += float(nxt["rational_fraction"])
            steps += 1
            if bool(nxt["done"]):
                break
            td = step_mdp(td)
        summary = self.base.summary() if hasattr(self.base, "summary") else {}
        return {"steps": steps, "return": total, "rational_fraction": rational / steps,
                "collisions": summary.get("collisions", 0),
                "loss_of_balance": bool(summary.get("loss_of_balance",
                                                    bool(nxt.get("failure", False)))),
                "goal_reached": bool(summary.get("goal_reached", False)),
                "time_to_goal": summary.get("time_to_goal"),
                "wall_seconds": time.perf_counter() - start}

    def run(self, episodes: int | None = None) -> list[dict[str, Any]]:
        """Trips until the life has ``episodes`` of them (the config's by default), then a
        final checkpoint and ``summary.json``."""
        target = self.config.loop.episodes if episodes is None else episodes
        while self.trips < target:
            self.trip()
        self.checkpoint()
        if self.recorder is not None:
            self.recorder.rec.flush()
        (self.run_dir / "summary.json").write_text(json.dumps(
            {"trips": self.trips, "steps": self.steps, "updates": self.updates,
             "history": self.history}, indent=1, default=str))
        return self.history

    def _write_metrics(self, row: dict[str, Any]) -> None:
        path = self.run_dir / "metrics.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=TRIP_FIELDS, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)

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
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
                    "python": random.getstate(), "env": _env_rng(self.base)},
        }

    def checkpoint(self) -> Path:
        """Writes the whole life (networks, optimisers, targets, both buffers with their
        samplers, RNG states, counters, config) atomically."""
        return write_checkpoint(self.run_dir, self.state_dict(),
                                lambda folder: self.replay.dumps(folder / "replay"))

    def resume(self) -> None:
        """Continues from the run folder's checkpoint (refusing another config's)."""
        ckpt = read_checkpoint(self.run_dir, config=self.config.identity())
        state, path = ckpt["state"], ckpt["path"]
        self.loss.load_state_dict(state["loss"])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.noise.load_state_dict(state["noise"])
        self.replay.loads(path / "replay")
        counters = state["counters"]
        self.trips, self.steps, self.updates = (counters["trips"], counters["steps"],
                                                counters["updates"])
        self.history = list(state["history"])
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        _set_env_rng(self.base, rng["env"])
        self._rewrite_metrics()

    def _rewrite_metrics(self) -> None:
        """metrics.csv as of the checkpoint (rows of trips lost in a crash are dropped)."""
        path = self.run_dir / "metrics.csv"
        if path.exists():
            path.unlink()
        for row in self.history:
            self._write_metrics(row)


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
