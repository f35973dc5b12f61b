"""Runtime learning end to end: the config, the loop (``cogrun.runtime.loop``), crash-safe
checkpoints and the rerun episode recorder."""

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
from cogrun.runtime.lock import RunDirBusyError, RunDirLock
from cogrun.runtime.presets import PRESETS, apply_preset, register_preset
from cogrun.runtime.recording import EpisodeRecorder

__all__ = [
    "PRESETS",
    "AgentConfig",
    "CheckpointError",
    "CoordinatorConfig",
    "EnvConfig",
    "EpisodeRecorder",
    "LoopConfig",
    "ReplayConfig",
    "RunConfig",
    "RunDirBusyError",
    "RunDirLock",
    "apply_preset",
    "latest_checkpoint",
    "read_checkpoint",
    "register_preset",
    "write_checkpoint",
]
