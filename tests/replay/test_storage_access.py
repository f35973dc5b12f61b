"""The two private TorchRL attributes cogrun reads, checked against TorchRL's public API.

``CognitiveSampler`` reads ``TensorStorage._storage`` (the public ``storage.get(slice)`` builds
a new TensorDict of every leaf twice, as much as a draw costs) and
``CompactStorageCheckpointer.loads`` sets ``TensorStorage._len`` (no public setter). These tests
fail when a TorchRL release renames either, and show that cogrun then raises a clear error
instead of going on with a wrong result.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

import cogrun.replay.instances as instances
from cogrun.replay import CognitiveSampler, CompactStorageCheckpointer
from tests.replay.helpers import KEYS, transitions


@pytest.mark.parametrize("kind", [LazyTensorStorage, LazyMemmapStorage])
def test_the_sampler_reads_the_views_that_the_public_get_returns(kind, tmp_path):
    storage = kind(100, scratch_dir=tmp_path) if kind is LazyMemmapStorage else kind(100)
    rb = TensorDictReplayBuffer(storage=storage, sampler=CognitiveSampler())
    rb.extend(transitions(37, seed=1))
    # TorchRL 0.15: TensorStorage keeps every slot in a TensorDict named `_storage`
    assert isinstance(getattr(storage, "_storage", None), TensorDictBase), (
        "TorchRL's TensorStorage no longer holds its TensorDict in `_storage`: update "
        "cogrun.replay.instances.key_tensors (and docs/DESIGN.md)")
    got = instances.key_tensors(storage, KEYS, 37, ("next", "reward"))
    public = storage.get(slice(0, 37))
    for key in KEYS:
        want = public.get(key).as_subclass(torch.Tensor).reshape(37, -1)
        assert torch.equal(got[key], want), key
        assert got[key].data_ptr() == want.data_ptr(), f"{key}: a copy, not the stored rows"


def test_a_renamed_storage_attribute_is_a_clear_error(monkeypatch):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=CognitiveSampler())
    rb.extend(transitions(10, seed=2))
    monkeypatch.setattr(instances, "_STORAGE_ATTR", "_slots")  # a TorchRL that renamed it
    with pytest.raises(RuntimeError, match=r"no attribute '_slots'.*needs updating"):
        rb.sample(4)


class _LengthElsewhere(LazyTensorStorage):
    """A storage whose length no longer lives in ``_len`` (setting it does nothing)."""

    _len = property(LazyTensorStorage._len.fget, lambda self, value: None)


def test_the_checkpointer_sets_the_length_torchrl_reports(tmp_path):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100),
                                checkpointer=CompactStorageCheckpointer())
    rb.extend(transitions(37, seed=3))
    rb.dumps(tmp_path)
    fresh = LazyTensorStorage(100)
    CompactStorageCheckpointer().loads(fresh, tmp_path / "storage")
    assert len(fresh) == 37  # TorchRL 0.15 keeps the length in `_len`
    assert (fresh.get(slice(0, 37)) == rb.storage.get(slice(0, 37))).all()
    with pytest.raises(RuntimeError, match="did not take the loaded length 37"):
        CompactStorageCheckpointer().loads(_LengthElsewhere(100), tmp_path / "storage")
