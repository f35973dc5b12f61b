"""CompactStorageCheckpointer: filled rows on disk, and a loaded buffer that is the saved one."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

from cogrun.replay import BufferStorage, CompactStorageCheckpointer, DualReplayBuffer
from tests.replay.helpers import transitions

CAPACITY = 1000


def _buffer(storage=None, compact: bool = True) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(
        storage=storage if storage is not None else LazyTensorStorage(CAPACITY),
        checkpointer=CompactStorageCheckpointer() if compact else None)


def _bytes_per_row(data: TensorDict) -> int:
    return sum(t[0].numel() * t.element_size() for t in data.values(True, True))


def _memmap_bytes(folder) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*.memmap"))


def _same_buffer(a: TensorDictReplayBuffer, b: TensorDictReplayBuffer) -> None:
    assert len(a) == len(b) and a.storage.max_size == b.storage.max_size
    assert (a[:] == b[:]).all()


def test_a_partly_filled_storage_saves_its_rows_only(tmp_path):
    data = transitions(37)
    rb = _buffer()
    rb.extend(data)
    rb.dumps(tmp_path)
    saved = TensorDict.load_memmap(tmp_path / "storage")
    assert saved.shape == torch.Size([37])
    assert (saved.exclude("index") == data).all()
    # the disk holds 37 rows, the full-size checkpoint CAPACITY rows
    row = _bytes_per_row(rb.storage.get(slice(0, 1)))
    assert _memmap_bytes(tmp_path / "storage") == 37 * row
    full = _buffer(compact=False)
    full.extend(data)
    full.dumps(tmp_path / "full")
    assert _memmap_bytes(tmp_path / "full" / "storage") == CAPACITY * row


@pytest.mark.parametrize("initialised", [False, True])
def test_loading_gives_the_saved_buffer_and_writing_goes_on_where_it_stopped(tmp_path,
                                                                             initialised):
    first, later = transitions(37, seed=1), transitions(20, seed=2)
    rb = _buffer()
    rb.extend(first)
    rb.dumps(tmp_path)
    fresh = _buffer()
    if initialised:  # a storage already holding other data is overwritten, not appended to
        fresh.extend(transitions(500, seed=3))
    fresh.loads(tmp_path)
    _same_buffer(fresh, rb)
    rb.extend(later)
    fresh.extend(later)
    _same_buffer(fresh, rb)
    assert (fresh[37:57].exclude("index") == later).all()


def test_a_full_storage_that_wrapped_round_trips(tmp_path):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10),
                                checkpointer=CompactStorageCheckpointer())
    rb.extend(transitions(25, seed=4))
    rb.dumps(tmp_path)
    fresh = TensorDictReplayBuffer(storage=LazyTensorStorage(10),
                                   checkpointer=CompactStorageCheckpointer())
    fresh.loads(tmp_path)
    _same_buffer(fresh, rb)
    more = transitions(3, seed=5)
    rb.extend(more)
    fresh.extend(more)
    _same_buffer(fresh, rb)
    assert (fresh[5:8].exclude("index") == more).all()  # the ring's cursor was at 25 % 10 = 5


def test_a_memmap_storage_round_trips(tmp_path):
    data = transitions(41, seed=6)
    rb = _buffer(LazyMemmapStorage(CAPACITY, scratch_dir=tmp_path / "scratch_a"))
    rb.extend(data)
    rb.dumps(tmp_path / "ckpt")
    assert TensorDict.load_memmap(tmp_path / "ckpt" / "storage").shape == torch.Size([41])
    fresh = _buffer(LazyMemmapStorage(CAPACITY, scratch_dir=tmp_path / "scratch_b"))
    fresh.loads(tmp_path / "ckpt")
    _same_buffer(fresh, rb)


def test_a_full_size_checkpoint_written_by_torchrl_still_loads(tmp_path):
    """The checkpoints written before this checkpointer existed (a life being resumed)."""
    data = transitions(37, seed=7)
    old = _buffer(compact=False)
    old.extend(data)
    old.dumps(tmp_path)
    assert TensorDict.load_memmap(tmp_path / "storage").shape == torch.Size([CAPACITY])
    fresh = _buffer()
    fresh.loads(tmp_path)
    _same_buffer(fresh, old)


def test_an_emptied_storage_round_trips(tmp_path):
    rb = _buffer()
    rb.extend(transitions(5))
    rb.empty()
    rb.dumps(tmp_path)
    fresh = _buffer()
    fresh.extend(transitions(8))
    fresh.loads(tmp_path)
    assert len(fresh) == 0


def test_a_storage_too_large_for_the_buffer_is_refused(tmp_path):
    big = TensorDictReplayBuffer(storage=LazyTensorStorage(50),
                                 checkpointer=CompactStorageCheckpointer())
    big.extend(transitions(50))  # full: saved whole, 50 rows
    big.dumps(tmp_path)
    small = TensorDictReplayBuffer(storage=LazyTensorStorage(20),
                                   checkpointer=CompactStorageCheckpointer())
    with pytest.raises(ValueError, match="does not fit a storage of capacity 20"):
        small.loads(tmp_path)


def test_a_length_longer_than_the_rows_saved_is_refused(tmp_path):
    rb = _buffer()
    rb.extend(transitions(10))
    rb.dumps(tmp_path)
    meta = tmp_path / "storage" / "storage_metadata.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "len": 11}))
    with pytest.raises(ValueError, match="length 11"):
        _buffer().loads(tmp_path)


@pytest.mark.parametrize("storage", ["memory", "memmap"])
def test_the_dual_buffer_saves_the_filled_rows_of_both_buffers(tmp_path, storage):
    def dual(scratch):
        return DualReplayBuffer(CAPACITY, 8, 4, storage=BufferStorage(storage, scratch_dir=scratch))

    rational = torch.arange(30) % 3 == 0
    data = transitions(30, seed=8, rational=rational)
    rb = dual(tmp_path / "scratch_a")
    rb.extend(data)
    rb.dumps(tmp_path / "ckpt")
    row = _bytes_per_row(rb.learning.storage.get(slice(0, 1)))
    assert _memmap_bytes(tmp_path / "ckpt" / "learning" / "storage") == 20 * row
    assert _memmap_bytes(tmp_path / "ckpt" / "rational" / "storage") == 10 * row
    fresh = dual(tmp_path / "scratch_b")
    fresh.loads(tmp_path / "ckpt")
    _same_buffer(fresh.learning, rb.learning)
    _same_buffer(fresh.rational, rb.rational)
    torch.manual_seed(0)
    a = rb.sample()
    torch.manual_seed(0)
    b = fresh.sample()
    assert (a == b).all()
