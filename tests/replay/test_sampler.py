"""CognitiveSampler inside a stock TorchRL TensorDictReplayBuffer, against the plain reference."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer

from cogrun.replay import CognitiveSampler
from tests.replay.helpers import (
    KEYS,
    assert_is_topk,
    flat_instance,
    reference_ranks,
    ring_write_steps,
    transitions,
)

F, C, DECAY = 10, 1.0, 0.5


def make_rb(capacity=1000, storage=None, **kwargs):
    sampler = CognitiveSampler(num_families=kwargs.pop("F", F),
                               family_criterion=kwargs.pop("c", C),
                               decay=kwargs.pop("decay", DECAY), **kwargs)
    storage = storage if storage is not None else LazyTensorStorage(capacity)
    return TensorDictReplayBuffer(storage=storage, sampler=sampler), sampler


def check_against_reference(rb, total_writes, capacity, k, query=None, exclude=(), **cfg):
    stored = rb.storage.get(slice(0, len(rb)))
    steps = ring_write_steps(total_writes, capacity)
    now = total_writes - 1
    if query is None:
        newest = (total_writes - 1) % capacity
        query = flat_instance(stored[newest])
    ranks, sims, acts = reference_ranks(stored, steps, now, query, cfg.get("F", F),
                                        cfg.get("c", C), cfg.get("decay", DECAY), exclude)
    batch = rb.sample(k)
    assert_is_topk(batch, ranks, min(k, len(ranks)), sims, acts)
    return batch


def test_topk_matches_reference_on_a_random_buffer():
    rb, _ = make_rb(500)
    rb.extend(transitions(300, seed=0))
    batch = check_against_reference(rb, 300, 500, 64)
    # the newest instance is identical to the query: similarity 1, rank first in its family
    assert batch["similarity"].max().item() == pytest.approx(1.0)


def test_ring_overwrite_keeps_write_steps_in_step_with_the_storage():
    cap = 64
    rb, _ = make_rb(cap)
    total = 0
    for i, n in enumerate([30, 50, 7, 100, 3]):  # wraps the ring several times
        rb.extend(transitions(n, seed=10 + i, reward_scale=2.0))
        total += n
        check_against_reference(rb, total, cap, 16)
    assert len(rb) == cap


def test_overflow_family_and_ties():
    # identical transitions tie on every term; large rewards push items into family F
    base = transitions(40, seed=3, reward_scale=4.0)
    data = torch.cat([base, base[:10].clone(), base[:10].clone()])
    rb, sampler = make_rb(200)
    rb.extend(data)
    check_against_reference(rb, 60, 200, 25)
    # some instances must sit in the overflow family for this test to mean anything
    assert int((sampler._family[:60] == F).sum()) > 0


def test_near_duplicates_far_from_the_origin_are_ranked_exactly():
    """‖I‖ ≈ 1e3 while distances are ≈ 1e-2: the fp32 dot-product shortcut alone misorders
    these; the certified refinement must return the exact top-K."""
    rb, _ = make_rb(2000)
    data = transitions(1500, seed=4, offset=1000.0, scale=0.01, obs_dim=8)
    rb.extend(data)
    stored = rb.storage.get(slice(0, 1500))
    query = flat_instance(stored[1499])
    ranks, sims, _ = reference_ranks(stored, ring_write_steps(1500, 2000), 1499, query, F, C,
                                     DECAY)
    batch = rb.sample(32)
    assert_is_topk(batch, ranks, 32, sims, tol=1e-6)


def test_set_query_ranks_against_another_instance():
    rb, sampler = make_rb(300)
    rb.extend(transitions(200, seed=5))
    other = transitions(1, seed=99)[0]
    sampler.set_query(other)
    check_against_reference(rb, 200, 300, 10, query=flat_instance(other))
    sampler.set_query(None)
    check_against_reference(rb, 200, 300, 10)


def test_a_query_of_the_wrong_width_is_refused_by_name():
    """A query whose instance keys do not have the stored widths is refused where it is set
    (or, set before any draw, at the first draw), naming the key and both widths; the
    sampler keeps its previous query."""
    other = transitions(1, seed=99)[0]
    wide = other.clone()
    wide.set("observation", torch.zeros(other["observation"].numel() + 2))
    rb, sampler = make_rb(300)
    rb.extend(transitions(50, seed=5))
    sampler.set_query(wide)  # no draw yet: the widths are not known
    with pytest.raises(ValueError, match=r"'observation' has \d+ values, the stored instances"):
        rb.sample(4)
    sampler.set_query(other)
    rb.sample(4)
    with pytest.raises(ValueError, match="'observation' has"):
        sampler.set_query(wide)
    check_against_reference(rb, 50, 300, 10, query=flat_instance(other))


def test_more_than_stored_returns_everything_sorted():
    rb, _ = make_rb(100)
    rb.extend(transitions(12, seed=6))
    batch = check_against_reference(rb, 12, 100, 50)
    assert batch.shape == (12,)


def test_memmap_storage(tmp_path):
    rb, _ = make_rb(storage=LazyMemmapStorage(400, scratch_dir=str(tmp_path / "mm")))
    rb.extend(transitions(250, seed=7))
    check_against_reference(rb, 250, 400, 20)


def test_sampler_state_is_twelve_bytes_per_slot():
    rb, sampler = make_rb(1000)
    rb.extend(transitions(1000, seed=8))
    rb.sample(4)
    assert sampler.state_bytes() == 12 * 1000


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 80), k=st.integers(1, 100), cap=st.integers(5, 60),
       seed=st.integers(0, 10_000))
def test_topk_has_k_distinct_valid_indices(n, k, cap, seed):
    rb, _ = make_rb(cap)
    rb.extend(transitions(n, seed=seed))
    batch = rb.sample(k)
    idx = batch["index"].tolist()
    assert len(idx) == min(k, len(rb))
    assert len(set(idx)) == len(idx)
    assert all(0 <= i < len(rb) for i in idx)


# --------------------------------------------------------------------------- options
def test_stochastic_retrieval_follows_softmax_of_rank():
    tau = 0.05
    rb, _sampler = make_rb(50, temperature=tau)
    rb.extend(transitions(5, seed=9))
    stored = rb.storage.get(slice(0, 5))
    ranks, _, _ = reference_ranks(stored, ring_write_steps(5, 50), 4, flat_instance(stored[4]),
                                  F, C, DECAY)
    z = torch.tensor([ranks[i] for i in range(5)]) / tau
    p = torch.softmax(z, 0)
    torch.manual_seed(0)
    draws = 4000
    counts = torch.zeros(5)
    for _ in range(draws):
        counts[rb.sample(1)["index"].item()] += 1
    freq = counts / draws
    # 4000 draws: 4 standard errors of a binomial frequency are at most 0.032
    assert torch.allclose(freq, p.float(), atol=0.032), (freq, p)


def test_stochastic_batches_are_distinct_and_reproducible():
    rb, _ = make_rb(500, temperature=1.0)
    rb.extend(transitions(300, seed=10))
    torch.manual_seed(1)
    a = rb.sample(40)
    torch.manual_seed(1)
    b = rb.sample(40)
    assert torch.equal(a["index"], b["index"])
    assert len(set(a["index"].tolist())) == 40


def test_candidate_pool_covering_the_buffer_is_exact_and_small_pool_is_a_subset():
    rb, _ = make_rb(500, candidate_pool=10_000)
    rb.extend(transitions(300, seed=11))
    check_against_reference(rb, 300, 500, 30)
    rb_small, _ = make_rb(500, candidate_pool=60)
    rb_small.extend(transitions(300, seed=11))
    stored = rb_small.storage.get(slice(0, 300))
    ranks, _, _ = reference_ranks(stored, ring_write_steps(300, 500), 299,
                                  flat_instance(stored[299]), F, C, DECAY)
    batch = rb_small.sample(30)
    assert batch.shape == (30,)
    got = batch["rank"].tolist()
    assert got == sorted(got, reverse=True)
    for i, r in zip(batch["index"].tolist(), got, strict=True):
        assert r == pytest.approx(ranks[i], abs=2e-5)


# --------------------------------------------------------------------------- persistence
def test_dumps_loads_gives_the_identical_next_batch(tmp_path):
    rb, _ = make_rb(128)
    rb.extend(transitions(200, seed=12))  # wrapped
    rb.sample(8)
    rb.extend(transitions(5, seed=13))  # pending, not yet featurised when saved
    rb.dumps(tmp_path / "rb")
    rb2, _ = make_rb(128)
    rb2.loads(tmp_path / "rb")
    a, b = rb.sample(32), rb2.sample(32)
    assert torch.equal(a["index"], b["index"])
    assert torch.equal(a["rank"], b["rank"])
    # and both go on identically after more writes
    rb.extend(transitions(9, seed=14))
    rb2.extend(transitions(9, seed=14))
    assert torch.equal(rb.sample(16)["index"], rb2.sample(16)["index"])


def test_state_dict_round_trip():
    rb, sampler = make_rb(100)
    rb.extend(transitions(150, seed=15))
    sampler.set_query(transitions(1, seed=16)[0])
    state = rb.state_dict()
    rb2, sampler2 = make_rb(100)
    rb2.load_state_dict(state)
    assert torch.equal(rb.sample(20)["index"], rb2.sample(20)["index"])
    assert sampler2._query is not None


def test_loading_state_of_another_configuration_is_refused():
    rb, sampler = make_rb(100)
    rb.extend(transitions(10, seed=17))
    other = CognitiveSampler(num_families=5, family_criterion=1.0, decay=0.5)
    with pytest.raises(ValueError, match="another configuration"):
        other.load_state_dict(sampler.state_dict())


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"decay": 0.0}, "decay"),
        ({"decay": -1.0}, "decay"),
        ({"family_criterion": 0.0}, "family_criterion"),
        ({"family_criterion": -2.0}, "family_criterion"),
        ({"num_families": 0}, "num_families"),
        ({"num_families": 2.5}, "num_families"),
        ({"temperature": 0.0}, "temperature"),
        ({"candidate_pool": 0}, "candidate_pool"),
    ],
)
def test_bad_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CognitiveSampler(**kwargs)


def test_empty_buffer_is_a_clear_error():
    rb, _ = make_rb(10)
    with pytest.raises(RuntimeError, match="empty"):
        rb.sample(4)


def test_missing_instance_key_is_named():
    """Keys given are read as given: a missing one is named. Without them the sampler reads
    what is stored (here the three float leaves left; tests/replay/test_compositions.py)."""
    data = transitions(5, seed=18)
    del data["action"]
    rb, _ = make_rb(10, instance_keys=KEYS)
    rb.extend(data)
    with pytest.raises(KeyError, match=r"instance key .*action.* is missing"):
        rb.sample(2)
    rb, sampler = make_rb(10)
    rb.extend(data)
    assert rb.sample(2).shape == (2,)
    assert sampler.instance_keys == (("next", "observation"), ("next", "reward"), "observation")
    assert sampler.infusion_keys is None  # no action: the infusion is the instance's norm


def test_non_finite_reward_is_reported_by_index_and_excluded():
    rb, sampler = make_rb(50)
    data = transitions(20, seed=19)
    data["next", "reward"][7] = float("nan")
    data["observation"][11, 0] = float("inf")
    with pytest.raises(ValueError, match=r"index \[7\]"):
        sampler.check_instances(data)
    rb.extend(data)  # a stock TorchRL buffer writes it; the sampler reports it at sampling
    with pytest.raises(ValueError, match=r"'observation' at index \[11\]"):
        rb.sample(4)
    # the bad slots are excluded, nothing else is lost
    batch = rb.sample(100)
    assert sorted(batch["index"].tolist()) == [i for i in range(20) if i not in (7, 11)]
    assert all(math.isfinite(r) for r in batch["rank"].tolist())
    # overwriting a bad slot with valid data brings it back
    good = transitions(1, seed=20)
    rb.storage[7] = good[0]  # a direct write, outside the writer
    rb.mark_update(torch.tensor([7]))
    assert 7 in rb.sample(100)["index"].tolist()


def test_can_sample_says_false_when_every_stored_instance_is_excluded():
    rb, _ = make_rb(10)
    assert not rb.can_sample(2)  # empty
    data = transitions(3, seed=22)
    data["next", "reward"][:] = float("nan")
    rb.extend(data)
    assert rb.can_sample(2)  # not featurised yet: checked at the draw
    with pytest.raises(ValueError, match="non-finite"):
        rb.sample(2)
    assert not rb.can_sample(2)
    with pytest.raises(RuntimeError, match="every stored instance is excluded"):
        rb.sample(2)
    rb.extend(transitions(1, seed=23))
    assert rb.can_sample(2) and rb.sample(2)["index"].tolist() == [3]


def test_non_finite_query_is_refused():
    _, sampler = make_rb(10)
    q = transitions(1, seed=21)[0]
    q["next", "reward"][0] = float("inf")
    with pytest.raises(ValueError, match="query"):
        sampler.set_query(q)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(60, 250), k=st.integers(1, 24),
       offset=st.sampled_from([0.0, 30.0, 1000.0]), scale=st.sampled_from([1e-3, 0.1, 3.0]),
       dup=st.integers(0, 40))
def test_certified_topk_is_exact_on_hard_buffers(seed, n, k, offset, scale, dup):
    """Far from the origin, tightly clustered, with duplicates: the certified path (not the
    small-buffer shortcut: k is small against n) still returns the reference top-K."""
    data = transitions(n, seed=seed, offset=offset, scale=scale, obs_dim=6)
    if dup:
        data = torch.cat([data, data[:dup].clone()])
    total = data.shape[0]
    rb, _ = make_rb(total + 10)
    rb.extend(data)
    check_against_reference(rb, total, total + 10, k)


def test_the_certificate_is_tight_far_from_the_origin():
    """Positions ≈ 30 with a spread of 0.1 (a robot far from its map origin): the direct pass's
    error is relative to each distance, so a few candidates certify the top-K."""
    rb, sampler = make_rb(20_000)
    rb.extend(transitions(20_000, seed=40, offset=30.0, scale=0.1, obs_dim=36))
    rb.sample(64)
    assert sampler.last_slack == 0.0 and sampler.last_candidates <= 64 + 16


def test_a_drifting_robot_stays_exact():
    cap = 3000
    rb, sampler = make_rb(cap)
    total = 0
    for leg, offset in enumerate([0.0, 100.0, 100.0, 100.0]):  # the robot drives far away
        rb.extend(transitions(700, seed=50 + leg, offset=offset, scale=0.1, obs_dim=6))
        total += 700
        check_against_reference(rb, total, cap, 8)
        assert sampler.last_slack == 0.0


def _wide_with_a_tight_cluster(n, cluster, spread, radius, seed, obs_dim=8):
    """Instances spread ``spread`` wide, with ``cluster`` of them within ``radius`` of the
    newest one (the query): neighbours far closer than the spread, as a robot's own recent
    experience is, so the centred pass's round-off bound cannot separate them."""
    data = transitions(n, seed=seed, obs_dim=obs_dim, scale=spread, reward_scale=spread)
    g = torch.Generator().manual_seed(seed + 1)
    centre = data[n - 1].clone()
    for i in range(n - cluster, n - 1):
        for key in ("observation", ("next", "observation"), ("next", "reward")):
            value = centre.get(key)
            data.set_at_(key, value + radius * torch.randn(value.shape, generator=g), i)
    return data


def test_neighbours_far_closer_than_the_spread_are_certified_from_few_candidates():
    """Instances 50 wide, 300 of them within 0.05 of the query: an expansion
    ‖x‖² − 2x·q + ‖q‖² in float32 could not order them; the direct pass does."""
    n = 4000
    rb, sampler = make_rb(n + 10)
    rb.extend(_wide_with_a_tight_cluster(n, 300, spread=50.0, radius=0.05, seed=3))
    for k in (64, 16):
        check_against_reference(rb, n, n + 10, k)
        assert sampler.last_slack == 0.0 and sampler.last_candidates <= k + 16


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), spread=st.sampled_from([10.0, 50.0, 300.0]),
       radius=st.sampled_from([1e-4, 0.01, 0.3]), cluster=st.integers(2, 120),
       k=st.integers(1, 40))
def test_certified_topk_is_exact_when_neighbours_are_far_closer_than_the_spread(
        seed, spread, radius, cluster, k):
    n = 600
    rb, _ = make_rb(n)
    rb.extend(_wide_with_a_tight_cluster(n, cluster, spread, radius, seed))
    check_against_reference(rb, n, n, k)


@pytest.mark.parametrize("shape", ["wide_cluster", "isotropic", "far"])
def test_the_pass_error_bounds_hold_for_every_instance(shape):
    """An independent check of the bounds' soundness on every row: each exact rank is within
    rank_error of its float32 rank, and at most left_out_bound of it; both are tight."""
    from cogrun.replay.topk import (
        approx_ranks,
        exact_ranks,
        left_out_bound,
        rank_error,
        relative_sqdist_error,
    )

    n = 3000
    rb, sampler = make_rb(n)
    if shape == "wide_cluster":
        data = _wide_with_a_tight_cluster(n, 500, spread=100.0, radius=0.01, seed=9)
    else:
        data = transitions(n, seed=10, obs_dim=36, offset=1000.0 if shape == "far" else 0.0)
    rb.extend(data)
    rb.sample(8)  # featurises, sets the tables
    size, tensors = sampler._prepare(rb.storage)
    parts = [tensors[key] for key in sampler.instance_keys]
    q = sampler._query_features(parts, size)
    fam = sampler._family[:size]
    table64 = sampler._table(size)
    approx, dq = approx_ranks(parts, q, fam, table64.float())
    exact, _ = exact_ranks(parts, torch.arange(size), q, fam, table64)
    dim = sum(p.shape[1] for p in parts)
    err = rank_error(dim, len(parts), float(table64[:F + 1].abs().max()))
    assert float((approx.double() - exact).abs().max()) <= err
    rho = relative_sqdist_error(dim, len(parts))
    values = table64.float().tolist()
    bounds = torch.tensor([left_out_bound(float(a), values, rho, dq) for a in approx])
    assert bool((exact <= bounds.double()).all())
    assert float((bounds.double() - exact).max()) < 1e-4  # tight: a few float32 roundings


def test_near_ties_return_the_topk_up_to_the_stated_slack():
    """Many exact duplicates straddle the boundary, so no certificate exists: the cost stays
    bounded (at most 8·(k + 16) rows ranked in float64) and no row left out ranks above the
    k-th returned one plus ``last_slack``, itself at most twice rank_error."""
    from cogrun.replay.topk import rank_error

    base = transitions(3, seed=60, obs_dim=6)
    data = torch.cat([base] * 1000)  # each instance 1000 times, the query's too
    n = data.shape[0]
    rb, sampler = make_rb(n)
    rb.extend(data)
    k = 70  # cuts through the query's 1000 copies: more than 8·(k + 16) tied rows
    stored = rb.storage.get(slice(0, n))
    ranks, _, _ = reference_ranks(stored, ring_write_steps(n, n), n - 1,
                                  flat_instance(stored[n - 1]), F, C, DECAY, ())
    batch = rb.sample(k)
    assert sampler.last_candidates <= 8 * (k + 16)
    got = set(batch["index"].tolist())
    kth = min(ranks[i] for i in got)
    best_left_out = max(r for i, r in ranks.items() if i not in got)
    assert sampler.last_slack > 0.0  # no certificate: the stated guarantee is what holds
    assert best_left_out <= kth + sampler.last_slack + 1e-12
    table_max = max(abs(float(v)) for v in sampler._table(n)[:F + 1] if math.isfinite(v))
    assert sampler.last_slack <= 2 * rank_error(sum(p for p in (6, 2, 6, 1)), 4, table_max)


def test_the_torch_and_compiled_passes_and_any_worker_count_agree():
    """The pass on CUDA (torch ops) and on the CPU (compiled, any number of workers) must give
    the same top-K; the compiled one must be identical whatever the workers."""
    import cogrun.replay.topk as topk
    from cogrun.replay.topk_kernels import torch_pass

    n = 70_000  # above two kernel chunks: the workers really split it
    data = _wide_with_a_tight_cluster(n, 400, spread=20.0, radius=0.05, seed=11)
    results = []
    for threads in (1, 2, 3):
        rb, sampler = make_rb(n, threads=threads)
        rb.extend(data)
        results.append(rb.sample(48))
    for other in results[1:]:
        assert torch.equal(results[0]["index"], other["index"])
        assert torch.equal(results[0]["rank"], other["rank"])
    rb, sampler = make_rb(n)
    rb.extend(data)
    sampler.sample(rb.storage, 1)  # featurises
    size, tensors = sampler._prepare(rb.storage)
    parts = [tensors[key] for key in sampler.instance_keys]
    q, fam = sampler._query_features(parts, size), sampler._family[:size]
    table32 = sampler._table(size).float()
    compiled, _ = topk.approx_ranks(parts, q, fam, table32, threads=2)
    pieces, start = [], 0
    for p in parts:
        pieces.append((p, q[start:start + p.shape[1]].float()))
        start += p.shape[1]
    plain = torch_pass(pieces, fam, table32)
    assert float((compiled - plain).abs().max()) < 1e-5  # both within the float32 bound
    assert torch.equal(results[0]["index"], rb.sample(48)["index"])


def test_threads_is_validated_and_a_draw_leaves_torch_threads_as_they_were():
    with pytest.raises(ValueError, match="threads"):
        make_rb(10, threads=0)
    rb, _ = make_rb(100)
    rb.extend(transitions(100, seed=12))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rb.sample(5)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_saved_state_holds_the_written_slots_only_and_loads_to_the_same_sampler(tmp_path):
    rb, sampler = make_rb(100_000)  # arrays sized to the capacity at the first draw
    rb.extend(transitions(300, seed=30))
    rb.sample(16)
    rb.extend(transitions(7, seed=31))  # queued, not yet featurised
    state = sampler.state_dict()
    assert sampler._write_step.numel() == 100_000
    assert [state[k].numel() for k in ("write_step", "family")] == [307] * 2
    assert state["size"] == 100_000 and state["version"] == 2
    rb.dumps(tmp_path / "rb")
    saved = (tmp_path / "rb" / "sampler" / "cognitive_sampler.pt").stat().st_size
    assert saved < 12 * 100_000 / 50  # the full arrays would be 1.2 MB
    rb2, sampler2 = make_rb(100_000)
    rb2.loads(tmp_path / "rb")
    for name in ("_write_step", "_family"):  # every slot, the unwritten ones too
        assert torch.equal(getattr(sampler, name), getattr(sampler2, name)), name
    for more in (None, transitions(40, seed=32)):
        if more is not None:
            rb.extend(more)
            rb2.extend(more)
        a, b = rb.sample(32), rb2.sample(32)
        assert torch.equal(a["index"], b["index"]) and torch.equal(a["rank"], b["rank"])


def _version_one(state: dict, capacity: int) -> dict:
    """``state`` as the first (unversioned, full-length) layout wrote it: with per-slot centred
    norms, a centre, two maxima, and no ``size``."""
    old = dict(state)
    del old["version"], old["size"]
    high = old["write_step"].numel()
    for name, fill, dtype in (("write_step", -1, torch.int64), ("family", -2, torch.int32),
                              ("sqnorm", 0.0, torch.float32)):
        full = torch.full((capacity,), fill, dtype=dtype)
        if name in old:
            full[:high] = old[name]
        old[name] = full
    old.update(sqnorm_max=1.0, norm_max=1.0, center=torch.zeros(15), centered_at=0)
    return old


def test_a_state_of_the_first_layout_still_loads():
    rb, sampler = make_rb(500)
    rb.extend(transitions(120, seed=33))
    rb.sample(8)
    old = _version_one(sampler.state_dict(), 500)
    rb2, sampler2 = make_rb(500)
    rb2.storage.load_state_dict(rb.storage.state_dict())
    sampler2.load_state_dict(old)
    assert torch.equal(rb.sample(24)["index"], rb2.sample(24)["index"])
    with pytest.raises(ValueError, match="schema version 3"):
        make_rb(500)[1].load_state_dict({**sampler.state_dict(), "version": 3})
    old["family"] = old["family"][:50]  # fewer rows than the slots it says were written
    with pytest.raises(ValueError, match="inconsistent: per-slot arrays"):
        make_rb(500)[1].load_state_dict(old)


def test_a_moving_robot_draws_from_the_anchor_and_stays_exact(monkeypatch):
    """A drive, one transition written before each draw (the query moves a step): most draws
    are answered from the distances to the last full pass's query, and every one is the
    reference top-K."""
    import cogrun.replay.anchor as anchor_module

    monkeypatch.setattr(anchor_module, "_MIN_ITEMS", 0)  # (a small buffer, for speed)
    cap, total = 2500, 1500
    walk = torch.randn(cap, 6, generator=torch.Generator().manual_seed(70)).mul_(0.05).cumsum(0)
    data = transitions(cap, seed=71, obs_dim=6)
    data["observation"], data["next", "observation"] = walk, walk + 0.01
    data["action"] = walk[:, :2].sin()  # commands and rewards change smoothly too
    data["next", "reward"] = walk[:, 2:3].cos()
    rb, sampler = make_rb(cap)
    rb.extend(data[:total])
    passes = []
    for i in range(total, total + 12):
        rb.extend(data[i:i + 1])
        check_against_reference(rb, i + 1, cap, 24)
        passes.append(sampler.last_pass)
    assert passes.count("anchored") >= 8, passes


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), jump=st.sampled_from([0.0, 0.01, 0.3, 3.0]),
       k=st.integers(1, 30), spread=st.sampled_from([0.1, 1.0, 50.0]))
def test_the_anchored_topk_is_exact_or_declines(seed, jump, k, spread):
    """Against the float64 brute force, for queries near and far from the anchor's: the
    anchored top-K is the exact one, or None (then the full pass runs)."""
    from cogrun.replay.topk import anchored_topk, approx_ranks, exact_ranks

    g = torch.Generator().manual_seed(seed)
    n = 3000
    parts = [spread * torch.randn(n, 5, generator=g), torch.randn(n, 1, generator=g)]
    fam = torch.randint(0, 4, (n,), generator=g, dtype=torch.int32)
    table = torch.randn(4, generator=g, dtype=torch.float64)
    anchor_q = torch.cat([p[0] for p in parts]).double()
    query = anchor_q + jump * torch.randn(6, generator=g, dtype=torch.float64)
    anchor = torch.empty(n)
    _, dq = approx_ranks(parts, anchor_q, fam, table.float(), distances=anchor)
    found = anchored_topk(parts, query, fam, table, k, anchor, anchor_q, anchor_dq=dq)
    exact, _ = exact_ranks(parts, torch.arange(n), query, fam, table)
    if found is None:
        assert jump > 0
        return
    kth = float(found.rank[-1])
    left_out = torch.ones(n, dtype=torch.bool)
    left_out[found.index] = False
    assert float(exact[left_out].max()) <= kth + 1e-12
    assert torch.allclose(found.rank, exact[found.index], rtol=0, atol=1e-12)
