"""CognitiveSampler composed as TorchRL composes its own samplers.

pytorch/rl's test/test_rb.py (``TestComposableBuffers``) runs each sampler in every buffer
class x storage x kind of data TorchRL serves, with each writer. This is that matrix for
CognitiveSampler: buffers (ReplayBuffer, TensorDictReplayBuffer) x storages (LazyTensorStorage,
LazyMemmapStorage, ListStorage) x writers (RoundRobinWriter, TensorDictRoundRobinWriter,
TensorDictMaxValueWriter) x data (tensordicts with the RL keys and without them, tensorclasses,
plain tensors, pytrees). Every cell that TorchRL's RandomSampler serves is served, and each
draw is checked against an independent brute force: the items returned are the stored ones,
and the top-K, its ranks, similarities and activations are those of tests/replay/reference.py
computed from the data written (write steps counted from the writer's indices, so an item
TensorDictMaxValueWriter did not keep counts for nothing). A ListStorage cell is refused by
one TypeError naming CognitiveSampler and the storage it needs. The buffers that own their
sampler (PrioritizedReplayBuffer, TensorDictPrioritizedReplayBuffer) are tested apart, at the
end: they are not a place for another sampler.
"""

from __future__ import annotations

import itertools

import pytest
import torch
from tensordict import TensorDict, tensorclass
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    ListStorage,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.writers import (
    RoundRobinWriter,
    TensorDictMaxValueWriter,
    TensorDictRoundRobinWriter,
)

from cogrun.replay import CognitiveSampler
from tests.replay import reference as ref
from tests.replay.helpers import assert_is_topk, transitions

F, C, DECAY = 6, 1.5, 0.5
BUFFERS = (ReplayBuffer, TensorDictReplayBuffer)
STORAGES = ("LazyTensorStorage", "LazyMemmapStorage", "ListStorage")
WRITERS = (RoundRobinWriter, TensorDictRoundRobinWriter, TensorDictMaxValueWriter)
KINDS = ("rl", "td", "tc", "tensor", "pytree")
WRITES = {7: (5, 5), 64: (40, 40, 10)}  # capacity -> items per extend (both wrap the ring)
KEYS = {  # the instance's parts, in the documented order (cogrun/replay/layout.py)
    "rl": ("observation", "action", ("next", "observation"), ("next", "reward")),
    "td": ("a", ("next", "reward")),
    "tc": ("a", ("next", "reward")),
    "tensor": ((),),
    "pytree": (30, ("b", "c", 0), ("b", "c", 1, 0)),
}


@tensorclass
class Step:
    """A tensorclass without the RL keys."""

    a: torch.Tensor
    next: TensorDict


def make_data(kind: str, n: int, seed: int):
    g = torch.Generator().manual_seed(seed)

    def randn(*shape):
        return torch.randn(n, *shape, generator=g)

    if kind == "rl":
        return transitions(n, seed=seed, reward_scale=2.0)
    if kind == "td":  # the "done" flag (bool) and TorchRL's "index" (int) are no features
        return TensorDict({"a": randn(3), "done": torch.zeros(n, 1, dtype=torch.bool),
                           "next": {"reward": randn(1)}}, [n])
    if kind == "tc":
        return Step(a=randn(3), next=TensorDict({"reward": randn(1)}, [n]), batch_size=[n])
    if kind == "tensor":
        return randn(2, 3)
    # as TorchRL's test_rb.py builds its pytrees: an integer leaf, nesting, an integer key
    return {"a": torch.randint(100, (n, 1), generator=g), "b": {"c": [randn(3), (randn(2),)]},
            30: randn(2)}


def expected(kind: str, data, i: int) -> tuple[list[float], tuple]:
    """Item ``i`` of ``data`` as the instance (flat floats) and infusion input ``(o, a, r)``
    the docs promise, written out here independently of the library."""
    def flat(t):
        return ref.flat(t[i].double().tolist())

    if kind == "rl":
        o, a = flat(data["observation"]), flat(data["action"])
        r = flat(data["next", "reward"])
        return o + a + flat(data["next", "observation"]) + r, (o, a, r[0])
    if kind == "td":  # float leaves in sorted key order: "a" < ("next", "reward")
        inst = flat(data["a"]) + flat(data["next", "reward"])
    elif kind == "tc":
        inst = flat(data.a) + flat(data.next["reward"])
    elif kind == "tensor":  # the tensor itself, flattened per item
        inst = flat(data)
    else:  # float leaves by path, a position or integer key before a string: 30, b.c.0, b.c.1.0
        inst = flat(data[30]) + flat(data["b"]["c"][0]) + flat(data["b"]["c"][1][0])
    return inst, (inst, [], 0.0)  # no RL keys: the infusion is the instance's norm


def torchrl_serves(buffer, storage: str, writer, kind: str) -> bool:
    """Whether TorchRL composes the cell at all (checked against RandomSampler below)."""
    if buffer is TensorDictReplayBuffer and kind not in ("rl", "td"):
        return False  # it takes TensorDictBase only
    if writer is not RoundRobinWriter and kind in ("tensor", "pytree"):
        return False  # the TensorDict writers need tensor collections
    return not (storage == "ListStorage" and kind == "pytree")  # ListStorage.extend: no dict


CELLS = [cell for cell in itertools.product(BUFFERS, STORAGES, WRITERS, KINDS)
         if torchrl_serves(*cell)]
SERVED = [c for c in CELLS if c[1] != "ListStorage"]
REFUSED = [c for c in CELLS if c[1] == "ListStorage"]


def cell_id(cell) -> str:
    buffer, storage, writer, kind = cell
    return f"{buffer.__name__}-{storage}-{writer.__name__}-{kind}"


def make_storage(name: str, capacity: int, tmp_path):
    if name == "LazyMemmapStorage":
        return LazyMemmapStorage(capacity, scratch_dir=str(tmp_path / "memmap"))
    return {"LazyTensorStorage": LazyTensorStorage, "ListStorage": ListStorage}[name](capacity)


def fill(rb, kind: str, writes) -> dict:
    """Extends ``rb`` with ``writes`` batches; the reference's view of what each slot holds,
    from the indices the writer returns (negative: an item it did not keep)."""
    slots, steps, count, newest = {}, {}, 0, None
    for seed, n in enumerate(writes):
        data = make_data(kind, n, seed)
        index = torch.as_tensor(rb.extend(data)).reshape(-1).tolist()
        assert len(index) == n
        for i, slot in enumerate(index):
            if slot < 0:
                continue
            slots[slot], steps[slot], newest = expected(kind, data, i), count, slot
            count += 1
    return {"slots": slots, "steps": steps, "now": count - 1, "newest": newest}


def reference_ranks(book: dict) -> tuple[dict, dict, dict]:
    order = sorted(book["slots"])
    slots = book["slots"]
    rank, sim, act = ref.ranks([slots[s][0] for s in order], [slots[s][1] for s in order],
                               [book["steps"][s] for s in order], book["now"],
                               slots[book["newest"]][0], F, C, DECAY)
    return tuple(dict(zip(order, values, strict=True)) for values in (rank, sim, act))


@pytest.mark.parametrize("capacity", sorted(WRITES))
@pytest.mark.parametrize("cell", SERVED, ids=cell_id)
def test_every_served_cell_draws_the_reference_topk_of_stored_items(cell, capacity, tmp_path):
    buffer, storage, writer, kind = cell
    sampler = CognitiveSampler(F, C, DECAY)
    rb = buffer(storage=make_storage(storage, capacity, tmp_path), sampler=sampler,
                writer=writer())
    book = fill(rb, kind, WRITES[capacity])
    assert len(rb) == len(book["slots"])
    if writer is TensorDictMaxValueWriter:  # the items it did not keep are not writes
        assert sampler.state_dict()["count"] == book["now"] + 1 < sum(WRITES[capacity])
    ranks, sims, acts = reference_ranks(book)
    for k in (3, len(rb) + 2):  # more than stored: every item, highest rank first
        items, info = rb.sample(k, return_info=True)
        assert_is_topk(info, ranks, min(k, len(rb)), sims, acts)
        for j, slot in enumerate(info["index"].tolist()):  # the stored items themselves
            assert expected(kind, items, j)[0] == book["slots"][slot][0]
    assert sampler.instance_keys == KEYS[kind]  # fixed by the first draw


@pytest.mark.parametrize("cell", REFUSED, ids=cell_id)
def test_a_list_storage_is_refused_by_name_at_the_first_draw(cell):
    buffer, _, writer, kind = cell
    rb = buffer(storage=ListStorage(7), sampler=CognitiveSampler(F, C, DECAY), writer=writer())
    for seed, n in enumerate(WRITES[7]):
        rb.extend(make_data(kind, n, seed))  # written: TorchRL's writers run as usual
    with pytest.raises(TypeError, match=r"CognitiveSampler needs a TensorStorage "
                                        r"\(LazyTensorStorage, LazyMemmapStorage\), got "
                                        r"ListStorage"):
        rb.sample(3)


def test_the_matrix_is_what_torchrl_serves(tmp_path):
    """The cells left out of the matrix are those TorchRL's own RandomSampler cannot compose
    either (the buffer, writer or storage refuses the data), and no others."""
    wrong = []
    for cell in itertools.product(BUFFERS, STORAGES, WRITERS, KINDS):
        buffer, storage, writer, kind = cell
        rb = buffer(storage=make_storage(storage, 7, tmp_path / cell_id(cell)),
                    sampler=RandomSampler(), writer=writer())
        try:
            for seed, n in enumerate(WRITES[7]):
                rb.extend(make_data(kind, n, seed))
            rb.sample(3)
            served = True
        except (AttributeError, RuntimeError, TypeError, ValueError):
            served = False
        if served != torchrl_serves(*cell):
            wrong.append((cell_id(cell), served))
    assert wrong == []


# --------------------------------------------------------------------------- single writes
@pytest.mark.parametrize("writer", [RoundRobinWriter, TensorDictMaxValueWriter])
def test_single_adds_are_the_writes_the_writer_kept(writer):
    """``rb.add`` one item at a time: TensorDictMaxValueWriter returns ``None`` for an item it
    does not keep, which is no write."""
    rb = ReplayBuffer(storage=LazyTensorStorage(5), sampler=CognitiveSampler(F, C, DECAY),
                      writer=writer())
    data = make_data("td", 12, seed=3)
    # once full, a max-value writer keeps the items above its smallest reward: every other one
    data["next", "reward"] = torch.tensor([0, 1, 2, 3, 4, -1, 5, -2, 6, -3, 7, -4.0])[:, None]
    book = {"slots": {}, "steps": {}, "now": -1, "newest": None}
    for i in range(12):
        slot = rb.add(data[i])
        if slot is None:
            continue
        book["now"] += 1
        book["slots"][int(slot)], book["steps"][int(slot)] = expected("td", data, i), book["now"]
        book["newest"] = int(slot)
    if writer is TensorDictMaxValueWriter:
        assert book["now"] + 1 == 8  # the four negative rewards were refused
    ranks, sims, acts = reference_ranks(book)
    _, info = rb.sample(4, return_info=True)
    assert_is_topk(info, ranks, 4, sims, acts)


# --------------------------------------------------------------------------- what is read
def test_integer_tensors_are_read_as_floats():
    rb = ReplayBuffer(storage=LazyTensorStorage(20), sampler=CognitiveSampler(F, C, DECAY))
    data = torch.randint(-5, 5, (15, 2), generator=torch.Generator().manual_seed(4))
    rb.extend(data)
    insts = [[float(v) for v in row] for row in data.tolist()]
    rank, sim, act = ref.ranks(insts, [(x, [], 0.0) for x in insts], list(range(15)), 14,
                               insts[14], F, C, DECAY)
    _, info = rb.sample(6, return_info=True)
    assert_is_topk(info, dict(enumerate(rank)), 6, dict(enumerate(sim)), dict(enumerate(act)))


def test_a_pytree_of_the_rl_keys_is_the_rl_instance():
    """A dict holding the RL keys reads as the RL instance: its draws are those of the same
    transitions in a TensorDictReplayBuffer, bit for bit."""
    data = transitions(60, seed=5)
    tree = {"observation": data["observation"], "action": data["action"],
            "next": {"observation": data["next", "observation"],
                     "reward": data["next", "reward"]}}
    as_td = TensorDictReplayBuffer(storage=LazyTensorStorage(50), sampler=CognitiveSampler())
    as_tree = ReplayBuffer(storage=LazyTensorStorage(50), sampler=CognitiveSampler())
    as_td.extend(data)
    as_tree.extend(tree)
    a, (_, b) = as_td.sample(12), as_tree.sample(12, return_info=True)
    assert as_tree.sampler.instance_keys == as_td.sampler.instance_keys
    assert as_tree.sampler.infusion_keys == ("observation", "action", ("next", "reward"))
    for key in ("index", "rank", "similarity", "activation"):
        assert torch.equal(a[key], b[key]), key


def test_keys_given_are_read_as_given_and_a_missing_one_is_named():
    rb = ReplayBuffer(storage=LazyTensorStorage(20),
                      sampler=CognitiveSampler(instance_keys=["observation"]))
    rb.extend(torch.randn(10, 3))
    with pytest.raises(KeyError, match=r"'observation' is missing from the stored data; "
                                       r"present keys: \['the tensor'\]"):
        rb.sample(2)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(20), sampler=CognitiveSampler(
        F, C, DECAY, instance_keys=[("next", "reward")], infusion_keys=["a", "a", "b"]))
    data = make_data("td", 10, seed=6)
    data["b"] = torch.zeros(10, 1)
    rb.extend(data)
    insts = [[r] for r in data["next", "reward"].double().reshape(-1).tolist()]
    infusions = [(a, a, 0.0) for a in data["a"].double().tolist()]  # (‖a‖ + ‖a‖)·e^b, b = 0
    rank, sim, act = ref.ranks(insts, infusions, list(range(10)), 9, insts[9], F, C, DECAY)
    assert_is_topk(rb.sample(5), dict(enumerate(rank)), 5, dict(enumerate(sim)),
                   dict(enumerate(act)))


def test_data_without_a_float_leaf_is_refused_by_name():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(20), sampler=CognitiveSampler())
    rb.extend(TensorDict({"count": torch.arange(5), "done": torch.ones(5, dtype=torch.bool)},
                         [5]))
    with pytest.raises(ValueError, match=r"CognitiveSampler found no floating-point leaf .*"
                                         r"'count': torch.int64.*instance_keys="):
        rb.sample(2)


def test_the_first_data_checked_fixes_the_instance():
    """Without keys given, the first data checked (DualReplayBuffer checks every batch before
    writing it) fixes the instance: later data lacking its keys is refused by name."""
    sampler = CognitiveSampler()
    sampler.check_instances(transitions(4, seed=7))
    assert sampler.instance_keys == ("observation", "action", ("next", "observation"),
                                     ("next", "reward"))
    with pytest.raises(KeyError, match=r"key .*action.* is missing from the data"):
        sampler.check_instances(transitions(4, seed=8).exclude("action"))
    sampler = CognitiveSampler()
    bad = torch.randn(6, 2)
    bad[4, 1] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite values in the data: the tensor at "
                                         r"index \[4\]"):
        sampler.check_instances(bad)
    assert sampler.instance_keys == ((),)


# --------------------------------------------------------------------------- queries
@pytest.mark.parametrize("kind", ["tensor", "pytree", "td"])
def test_a_query_of_stored_form_ranks_its_copy_first_and_survives_a_reload(kind):
    storage = LazyTensorStorage(40)
    rb = (TensorDictReplayBuffer if kind == "td" else ReplayBuffer)(
        storage=storage, sampler=CognitiveSampler(F, C, DECAY))
    data = make_data(kind, 30, seed=9)
    rb.extend(data)
    item = data[17] if kind != "pytree" else {
        "a": data["a"][17], "b": {"c": [data["b"]["c"][0][17], (data["b"]["c"][1][0][17],)]},
        30: data[30][17]}
    rb.sampler.set_query(item)  # before any draw
    _, info = rb.sample(5, return_info=True)
    query = expected(kind, data, 17)[0]
    insts = [expected(kind, data, i) for i in range(30)]
    rank, sim, act = ref.ranks([x for x, _ in insts], [y for _, y in insts], list(range(30)),
                               29, query, F, C, DECAY)
    assert_is_topk(info, dict(enumerate(rank)), 5, dict(enumerate(sim)), dict(enumerate(act)))
    assert 17 in info["index"].tolist() and float(info["similarity"].max()) == 1.0
    again = (TensorDictReplayBuffer if kind == "td" else ReplayBuffer)(
        storage=LazyTensorStorage(40), sampler=CognitiveSampler(F, C, DECAY))
    again.extend(data)  # (TorchRL cannot save a storage of pytrees: the sampler's state only)
    again.sampler.load_state_dict(rb.sampler.state_dict())
    assert torch.equal(again.sample(5, return_info=True)[1]["index"], info["index"])
    wide = {"tensor": lambda: torch.zeros(7), "pytree": lambda: {**item, 30: torch.zeros(3)},
            "td": lambda: TensorDict({"a": torch.zeros(4), "next": {"reward": torch.zeros(1)}},
                                     [])}[kind]()
    with pytest.raises(ValueError, match=r"the query instance does not match the stored "
                                         r"instances: .* has \d+ values"):
        rb.sampler.set_query(wide)
    if kind == "pytree":
        for other in (torch.zeros(6), TensorDict({"a": torch.zeros(1)}, [])):  # not its form
            with pytest.raises(KeyError, match=r"key 30 is missing from the query instance"):
                rb.sampler.set_query(other)


# --------------------------------------------------------------------------- prioritized buffers
def test_the_prioritized_buffers_own_their_sampler():
    """PrioritizedReplayBuffer exists to own a PrioritizedSampler (alpha, beta, priorities).
    Handed another sampler with sync=True it is a ReplayBuffer (the same draws); with
    sync=False it samples from a sampler it only tells of updates, not of writes, and
    CognitiveSampler, which counts every write, refuses that by name at the first draw.
    TensorDictPrioritizedReplayBuffer takes no sampler at all."""
    data = transitions(60, seed=10)
    plain = ReplayBuffer(storage=LazyTensorStorage(50), sampler=CognitiveSampler())
    synced = PrioritizedReplayBuffer(alpha=0.7, beta=0.9, storage=LazyTensorStorage(50),
                                     sampler=CognitiveSampler())
    for rb in (plain, synced):
        rb.extend(data)
    a, b = plain.sample(10, return_info=True)[1], synced.sample(10, return_info=True)[1]
    assert torch.equal(a["index"], b["index"]) and torch.equal(a["rank"], b["rank"])
    unsynced = PrioritizedReplayBuffer(alpha=0.7, beta=0.9, storage=LazyTensorStorage(50),
                                       sampler=CognitiveSampler(), sync=False)
    unsynced.extend(data)
    with pytest.raises(RuntimeError, match=r"CognitiveSampler is out of step .* needs to be "
                                           r"told of every write .*sync=False"):
        unsynced.sample(10)
    with pytest.raises(TypeError, match="sampler"):
        TensorDictPrioritizedReplayBuffer(alpha=0.7, beta=0.9, sampler=CognitiveSampler())
