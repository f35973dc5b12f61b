"""Runtime learning end to end: the config, the loop (``cogrun.runtime.loop``), crash-safe
checkpoints and the rerun episode recorder."""

from cogrun.runtime.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    read_checkpoint,
    write_checkpoint,
)
from cogrun.runtime.config import AgentConfig, EnvConfig, LoopConfig, ReplayConfig, RunConfig
from cogrun.runtime.recording import EpisodeRecorder

__all__ = [
    "AgentConfig",
    "CheckpointError",
    "EnvConfig",
    "EpisodeRecorder",
    "LoopConfig",
    "ReplayConfig",
    "RunConfig",
    "latest_checkpoint",
    "read_checkpoint",
    "write_checkpoint",
]
