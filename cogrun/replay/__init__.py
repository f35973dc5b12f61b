"""Replay: the dedicated buffers (eq. 3) and cognition-driven batch sampling (eq. 5)."""

from cogrun.replay.checkpointer import CompactStorageCheckpointer
from cogrun.replay.dual import DualReplayBuffer, EnergySplit
from cogrun.replay.sampler import CognitiveSampler

__all__ = ["CognitiveSampler", "CompactStorageCheckpointer", "DualReplayBuffer", "EnergySplit"]
