"""Runtime learning end to end: the config, crash-safe checkpoints (and, next, the loop)."""

from cogrun.runtime.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    read_checkpoint,
    write_checkpoint,
)
from cogrun.runtime.config import AgentConfig, EnvConfig, LoopConfig, ReplayConfig, RunConfig

__all__ = [
    "AgentConfig",
    "CheckpointError",
    "EnvConfig",
    "LoopConfig",
    "ReplayConfig",
    "RunConfig",
    "latest_checkpoint",
    "read_checkpoint",
    "write_checkpoint",
]
