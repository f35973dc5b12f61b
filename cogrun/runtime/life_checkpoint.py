"""A life's checkpoint: what it holds (:func:`life_state_dict`), writing it
(:func:`write_life_checkpoint`) and continuing a life from it (:func:`resume_life`), over the
crash-safe checkpoint folders of :mod:`cogrun.runtime.checkpoint`.

The state holds the actor, the critic, their targets and both optimisers, the exploration
noise, the counters, the history, the rerun recording's id, the torch thread count, the
Rational-Agent's map and every random state (torch, numpy, Python, the env's); the folder holds
the buffers with their samplers (and a learner process's own, ``replay-learner``). A resumed
life under another torch thread count is not the uninterrupted one to the last digit: a note
on the ``cogrun`` logger says so.
"""

from __future__ import annotations

import logging
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cogrun.runtime.checkpoint import read_checkpoint, write_checkpoint
from cogrun.runtime.config import RunConfig
from cogrun.runtime.recording import drop_trips_after
from cogrun.runtime.trip_log import rewrite_records

__all__ = ["carry_over", "life_state_dict", "resume_life", "write_life_checkpoint"]

log = logging.getLogger(__name__)


def life_state_dict(life) -> dict[str, Any]:
    """The whole state of ``life`` (a :class:`~cogrun.runtime.loop.RuntimeLife`) but its
    buffers."""
    return {
        "config": life.config.identity(),  # checked on resume
        # the actor, the critic, their targets and both optimisers
        **life.learner.state_dict(),
        "noise": life.noise.state_dict(),
        "counters": {"trips": life.trips, "steps": life.steps, "updates": life.updates},
        "history": life.history,
        "recording_id": life.recording_id,
        # what the life's numbers depend on beyond the config: a resume under another
        # thread count is no longer the same life to the last digit
        "torch_threads": torch.get_num_threads(),
        # the Rational-Agent's memory of this forest (sensed obstacles, felt hazards)
        "map": None if getattr(life.base, "runtime_map", None) is None
        else life.base.runtime_map.state_dict(),
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
                "python": random.getstate(),
                "env": life.base.random_state() if hasattr(life.base, "random_state")
                else {}},
    }


def write_life_checkpoint(life) -> Path:
    """Writes the whole of ``life`` (networks, optimisers, targets, both buffers with their
    samplers, RNG states, counters, config) atomically; returns the checkpoint folder."""
    life.update_place.collect()

    def extra(folder: Path) -> None:
        life.replay.dumps(folder / "replay")
        life.update_place.dump(folder)

    return write_checkpoint(life.run_dir, life.state_dict(), extra)


def resume_life(life) -> None:
    """Continues ``life`` from its run folder's checkpoint (refusing another config's)."""
    # a checkpoint written before a config field existed holds that field's default
    ckpt = read_checkpoint(life.run_dir, config=life.config.identity(),
                           normalise=lambda saved: RunConfig.from_dict(saved).identity())
    state, path = ckpt["state"], ckpt["path"]
    learner_replay = path / "replay-learner"
    life.replay_from = learner_replay if learner_replay.exists() else path / "replay"
    life.learner.load_state_dict(state)
    life.noise.load_state_dict(state["noise"])
    life.replay.loads(path / "replay")
    counters = state["counters"]
    life.trips, life.steps, life.updates = (counters["trips"], counters["steps"],
                                            counters["updates"])
    life.history = list(state["history"])
    life.recording_id = state.get("recording_id", life.recording_id)
    threads = state.get("torch_threads")
    if threads is not None and threads != torch.get_num_threads():
        log.warning("%s ran with %d torch thread(s), this process runs %d: the resumed life is "
                    "not the uninterrupted one to the last digit (set loop.torch_threads)",
                    life.run_dir, threads, torch.get_num_threads())
    runtime_map = getattr(life.base, "runtime_map", None)
    if state.get("map") is not None and runtime_map is not None:
        runtime_map.load_state_dict(state["map"])
    rng = state["rng"]
    torch.set_rng_state(rng["torch"])
    np.random.set_state(rng["numpy"])
    random.setstate(rng["python"])
    if hasattr(life.base, "set_random_state"):
        life.base.set_random_state(rng["env"])
    life.sync_acting()
    rewrite_records(life.run_dir, life.history, life.trips)
    drop_trips_after(life.run_dir / "recordings", life.trips)  # the trips lost, redone


#: what two lives must share for one to go on from the other's learner and experience
_CARRIED = ("agent", "replay")


def carry_over(life, other: Path, resume: bool = False) -> dict[str, Any]:
    """Starts ``life`` (a new one) from what the life in ``other`` learnt: its networks,
    targets and optimisers, its exploration noise and both buffers with their samplers, as its
    last checkpoint holds them: a life in simulation goes on on a robot (``cogrun train
    --from``). Its trips, counters and map stay its own (the robot's site is another). The two
    must share the agent and replay settings (the networks' shapes and the buffers' layout) and
    the observation and action specs; returns the other's counters (a resumed life goes on
    from its own checkpoint: ``resume`` is refused)."""
    from cogrun.runtime.errors import ConfigError

    if resume:
        raise ConfigError("a resumed life goes on from its own checkpoint, not from another's")
    ckpt = read_checkpoint(other)
    state, path = ckpt["state"], ckpt["path"]
    theirs = RunConfig.from_dict(state["config"]).to_dict()
    ours = life.config.to_dict()
    differ = [f"{part}.{key}" for part in _CARRIED for key in ours[part]
              if key != "device" and ours[part][key] != theirs[part][key]]
    if differ:
        raise ConfigError(f"--from {other}: that life's {', '.join(differ)} differ from this "
                          f"one's; a life goes on from another with the same agent and replay")
    try:
        life.learner.load_state_dict(state)
    except RuntimeError as err:  # (the specs differ: another observation or action)
        raise ConfigError(f"--from {other}: its networks do not fit this env's observation and "
                          f"action ({' '.join(str(err).splitlines()[:2])})") from None
    life.noise.load_state_dict(state["noise"])
    life.replay.loads(path / "replay")
    life.replay_from = path / "replay"
    life.sync_acting()
    counters = dict(state["counters"])
    log.warning("this life goes on from %s: its networks after %d updates, its %d "
                "transitions", other, counters["updates"], len(life.replay))
    return counters
