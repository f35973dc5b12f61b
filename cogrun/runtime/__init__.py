"""Runtime: one robot's life of trips, end to end. Layer 6 of 8 (safety → replay → modules →
navigation → envs → **runtime** → experiments → cli): it builds the env through the env
contract, the policy, the buffers and the learner from a :class:`RunConfig`, and
:class:`RuntimeLife` drives the trips (acting, storing, the updates in line, on a thread or in
a :class:`LearnerProcess`, the :class:`DDPGLearner`), with crash-safe checkpoints, rerun
recordings (:class:`EpisodeRecorder`, :class:`RerunLogger`, a TorchRL ``Logger``) and Fig. 3
(:func:`plot_run`); the baselines are presets of the same parts. What a user can get wrong is
a :class:`UserError` (``cogrun.runtime.errors``).
"""

from cogrun.runtime.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    read_checkpoint,
    write_checkpoint,
)
from cogrun.runtime.config import (
    AgentConfig,
    CoordinatorConfig,
    EnvConfig,
    LoopConfig,
    ReplayConfig,
    RunConfig,
)
from cogrun.runtime.errors import ConfigError, MissingError, RunExistsError, UserError
from cogrun.runtime.learner import DDPGLearner, make_replay
from cogrun.runtime.lock import RunDirBusyError, RunDirLock
from cogrun.runtime.loop import RuntimeLife
from cogrun.runtime.plots import plot_run
from cogrun.runtime.presets import PRESETS, apply_preset, register_preset
from cogrun.runtime.recording import EpisodeRecorder, RerunLogger
from cogrun.runtime.worker import LearnerProcess

__all__ = [
    "PRESETS",
    "AgentConfig",
    "CheckpointError",
    "ConfigError",
    "CoordinatorConfig",
    "DDPGLearner",
    "EnvConfig",
    "EpisodeRecorder",
    "LearnerProcess",
    "LoopConfig",
    "MissingError",
    "ReplayConfig",
    "RerunLogger",
    "RunConfig",
    "RunDirBusyError",
    "RunDirLock",
    "RunExistsError",
    "RuntimeLife",
    "UserError",
    "apply_preset",
    "latest_checkpoint",
    "make_replay",
    "plot_run",
    "read_checkpoint",
    "register_preset",
    "write_checkpoint",
]
