"""Replay: cognition-driven batch sampling (eq. 5, Algorithm 1) and the dedicated buffers
(eq. 3). Layer 2 of 8 (safety → **replay** → modules → navigation → envs → runtime →
experiments → cli): it imports only the safety layer. :class:`CognitiveSampler` is a TorchRL
``Sampler`` for any buffer, storage, writer and kind of data TorchRL's own samplers serve (the
math of the paper in :mod:`.memory`, pure functions; the exact top-K in :mod:`.topk`);
:class:`DualReplayBuffer` holds B_L and B_R and draws one batch from both (its keys
:class:`DualKeys`, its storage :class:`BufferStorage`); :class:`EnergySplit`
routes transitions by the envelope's energy; :class:`CompactStorageCheckpointer` saves a
storage's filled rows only.
"""

from cogrun.replay.checkpointer import CompactStorageCheckpointer
from cogrun.replay.dual import DualReplayBuffer, EnergySplit
from cogrun.replay.sampler import CognitiveSampler
from cogrun.replay.split import DualKeys
from cogrun.replay.storages import BufferStorage

__all__ = ["BufferStorage", "CognitiveSampler", "CompactStorageCheckpointer", "DualKeys",
           "DualReplayBuffer", "EnergySplit"]
