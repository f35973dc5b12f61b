"""Replay: the dedicated buffers (eq. bsma) and cognition-driven batch sampling (eq. rank)."""

from cogrun.replay.checkpointer import CompactStorageCheckpointer
from cogrun.replay.dual import DualReplayBuffer, EnergySplit
from cogrun.replay.sampler import CognitiveSampler

__all__ = ["CognitiveSampler", "CompactStorageCheckpointer", "DualReplayBuffer", "EnergySplit"]
