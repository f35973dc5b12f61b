"""The incremental activation table against the full pass, and inside the sampler."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from cogrun.replay import CognitiveSampler
from cogrun.replay.activation import ActivationTracker, binomial_coefficients
from cogrun.replay.memory import age, family_activation
from tests.replay.helpers import flat_instance, reference_ranks, ring_write_steps, transitions
from tests.replay.test_sampler import assert_is_topk


def test_binomial_series_reproduces_the_power():
    lam, x = 0.7, 0.05
    c = binomial_coefficients(lam, 12)
    assert sum(cj * x**j for j, cj in enumerate(c)) == pytest.approx((1 + x) ** -lam, rel=1e-14)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    decay=st.sampled_from([0.2, 0.5, 1.0, 3.0]),
    capacity=st.integers(300, 700),
    chunks=st.lists(st.integers(1, 9), min_size=5, max_size=40),
)
def test_tracker_matches_the_full_pass_through_ring_overwrites(seed, decay, capacity, chunks):
    """A ring buffer written in chunks; after each write the tracker's table equals the full
    computation (families drawn at random, some slots quarantined)."""
    F = 4
    g = torch.Generator().manual_seed(seed)
    tr = ActivationTracker(F, decay, window=256, terms=8, min_items=0)
    assert tr.max_shift >= 4
    family = torch.full((capacity,), -1, dtype=torch.int32)
    write = torch.full((capacity,), -1, dtype=torch.int64)
    count = 0
    for n in chunks:
        idx = torch.arange(count, count + n) % capacity
        tr.touch(idx, write[idx], family[idx])
        write[idx] = torch.arange(count, count + n)
        family[idx] = torch.randint(0, F + 2, (n,), generator=g, dtype=torch.int32)  # F+1: out
        count += n
        stored = min(count, capacity)
        got = tr.table(family[:stored], write[:stored], count - 1)
        valid = family[:stored] <= F
        want = family_activation(family[:stored][valid], age(write[:stored][valid], count - 1),
                                 F, decay)
        finite = torch.isfinite(want)
        assert torch.equal(finite, torch.isfinite(got))
        assert torch.allclose(got[finite], want[finite], rtol=1e-10, atol=1e-12)
    if tr.max_shift >= 9:  # every chunk fits the series range: most tables were incremental
        assert tr.full_passes <= 1 + sum(chunks) // tr.max_shift


def test_tracker_rebases_beyond_the_series_range():
    tr = ActivationTracker(2, 0.5, window=512, min_items=0)
    assert tr.max_shift == int(512 * (1e-12 / abs(binomial_coefficients(0.5, 9)[8])) ** 0.125)
    fam = torch.zeros(600, dtype=torch.int32)
    ws = torch.arange(600)
    tr.table(fam, ws, 599)
    assert tr.full_passes == 1
    tr.table(fam, ws, 599 + tr.max_shift)  # still in range: no new pass
    assert tr.full_passes == 1
    tr.table(fam, ws, 600 + tr.max_shift)
    assert tr.full_passes == 2


def _sampler_rb(capacity):
    sampler = CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5)
    sampler._tracker = ActivationTracker(10, 0.5, window=64, tol=1e-9, min_items=0)
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=sampler), sampler


def test_sampler_with_the_incremental_table_matches_the_reference():
    cap = 300
    rb, sampler = _sampler_rb(cap)
    total = 0
    for i, n in enumerate([250, 1, 1, 3, 60, 1, 2, 1, 1]):
        rb.extend(transitions(n, seed=100 + i, reward_scale=2.0))
        total += n
        stored = rb.storage.get(slice(0, len(rb)))
        query = flat_instance(stored[(total - 1) % cap])
        ranks, sims, acts = reference_ranks(stored, ring_write_steps(total, cap), total - 1,
                                            query, 10, 1.0, 0.5)
        batch = rb.sample(20)
        assert_is_topk(batch, ranks, 20, sims, acts)
    assert sampler._tracker.max_shift >= 3
    assert sampler._tracker.full_passes < 7  # the incremental path was taken


def test_lone_mark_update_and_reload_stay_exact(tmp_path):
    rb, sampler = _sampler_rb(300)
    rb.extend(transitions(300, seed=200))
    rb.sample(5)
    rb.extend(transitions(3, seed=201))
    rb.sample(5)
    # change an old slot's content without a write: the tracker must not double count it
    new = transitions(1, seed=202, reward_scale=5.0)
    rb.storage[50] = new[0]
    rb.mark_update(torch.tensor([50]))
    passes = sampler._tracker.full_passes
    batch = rb.sample(300)
    assert sampler._tracker.full_passes == passes + 1  # the lone update forced a full pass
    fam = sampler._family[:300].long()
    want = family_activation(fam, age(sampler._write_step[:300], sampler._count - 1), 10, 0.5)
    got = batch["activation"].double()
    assert torch.allclose(got, want[fam[batch["index"]]], rtol=1e-6)
    # state with a live tracker base survives a reload: identical next batches
    rb.extend(transitions(2, seed=203))
    rb.dumps(tmp_path / "rb")
    rb2, _ = _sampler_rb(300)
    rb2.loads(tmp_path / "rb")
    for i in range(3):
        a, b = rb.sample(30), rb2.sample(30)
        assert torch.equal(a["index"], b["index"]) and torch.equal(a["rank"], b["rank"])
        more = transitions(1, seed=204 + i)
        rb.extend(more)
        rb2.extend(more.clone())
    assert not math.isnan(float(a["rank"][0]))


def test_default_tracker_in_a_large_buffer_matches_the_full_pass():
    """Above `min_items` the sampler's default tracker takes over; its activations must equal
    the full computation through ring overwrites (vectorised reference: too big for loops)."""
    cap = 70_000
    sampler = CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(cap), sampler=sampler)
    rb.extend(transitions(cap, seed=300, reward_scale=2.0))
    rb.sample(8)
    assert sampler._tracker.full_passes == 1
    for i in range(12):
        rb.extend(transitions(1 + 7 * i, seed=301 + i, reward_scale=2.0))  # overwrites old slots
        batch = rb.sample(64)
        fam = sampler._family[:cap].long()
        want = family_activation(fam, age(sampler._write_step[:cap], sampler._count - 1), 10, 0.5)
        got = sampler._table(cap)[:11]
        assert torch.allclose(got, want, rtol=1e-11), i
        assert torch.allclose(batch["activation"].double(), want[fam[batch["index"]]], rtol=1e-6)
    assert sampler._tracker.full_passes <= 1 + (12 * 13 // 2 * 7) // sampler._tracker.max_shift
