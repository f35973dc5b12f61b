"""The pure math of cogrun.replay.memory against a plain Python implementation and properties."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cogrun.replay import memory
from tests.replay import reference as ref


def test_similarity_matches_plain_loops():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, 7, generator=g, dtype=torch.float64)
    q = torch.randn(7, generator=g, dtype=torch.float64)
    got = memory.similarity(x, q).tolist()
    want = [ref.similarity(row, q.tolist()) for row in x.tolist()]
    assert got == pytest.approx(want, rel=1e-12)
    # the squared-distance form agrees, and a negative round-off is clamped to S = 1
    d2 = ((x - q) ** 2).sum(-1)
    assert memory.similarity_from_sqdist(d2).tolist() == pytest.approx(want, rel=1e-12)
    assert memory.similarity_from_sqdist(torch.tensor([-1e-9])).item() == 1.0


def test_infusion_and_family_match_plain_loops_including_overflow():
    g = torch.Generator().manual_seed(1)
    o = torch.randn(200, 5, generator=g, dtype=torch.float64)
    a = torch.randn(200, 2, generator=g, dtype=torch.float64)
    r = torch.randn(200, 1, generator=g, dtype=torch.float64) * 2
    r[:3] = torch.tensor([[800.0], [-800.0], [0.0]])  # overflow to inf, underflow to 0
    inf = memory.infusion(o, a, r)
    rows = zip(o.tolist(), a.tolist(), r.tolist(), strict=True)
    want = [ref.infusion(oo, aa, rr[0]) for oo, aa, rr in rows]
    assert inf.tolist() == pytest.approx(want, rel=1e-12)
    for F, c in ((10, 1.0), (3, 0.7), (1, 5.0)):
        fam = memory.family_id(inf, F, c).tolist()
        assert fam == [ref.family(v, F, c) for v in want]
        assert min(fam) >= 0 and max(fam) <= F
    fam = memory.family_id(inf, 10, 1.0)
    assert fam[0] == 10 and fam[1] == 0  # e^800 overflows -> the overflow family
    assert (fam == 10).any() and (fam < 10).any()


def test_family_boundaries_follow_the_paper():
    # ⌊ℐ/c⌋ below F·c, F at and above it
    vals = torch.tensor([0.0, 0.5, 0.9999, 1.0, 2.5, 2.9999, 3.0, 1e9], dtype=torch.float64)
    assert memory.family_id(vals, 3, 1.0).tolist() == [0, 0, 0, 1, 2, 2, 3, 3]


@pytest.mark.parametrize("decay", [0.1, 0.5, 2.0, 80.0])
def test_family_activation_matches_log_sum_exp_reference(decay):
    # decay = 80 with ages up to 3000 takes the log-space path (Δ^-λ underflows float64)
    g = torch.Generator().manual_seed(2)
    n, F = 300, 6
    fam = torch.randint(0, F, (n,), generator=g)  # family F stays empty
    write = torch.randperm(3000, generator=g)[:n]
    now = 3100
    ages = memory.age(write, now)
    got = memory.family_activation(fam, ages, F, decay).tolist()
    want = ref.family_activation(fam.tolist(), ages.tolist(), F, decay)
    assert got[F] == -math.inf and want[F] == -math.inf
    assert got[:F] == pytest.approx(want[:F], rel=1e-9, abs=1e-9)
    per_item = memory.frequency_recency(fam, ages, F, decay)
    assert per_item.tolist() == pytest.approx([want[f] for f in fam.tolist()], rel=1e-9)


def test_age_newest_is_one():
    assert memory.age(torch.tensor([7, 3]), now=7).tolist() == [1, 5]


def test_rank_is_similarity_plus_activation():
    s, a = torch.rand(10), torch.randn(10)
    assert torch.equal(memory.rank(s, a), s + a)


def test_functions_validate_their_parameters():
    with pytest.raises(ValueError, match="num_families"):
        memory.family_id(torch.zeros(1), 0, 1.0)
    with pytest.raises(ValueError, match="family_criterion"):
        memory.family_id(torch.zeros(1), 3, 0.0)
    with pytest.raises(ValueError, match="decay"):
        memory.family_activation(torch.zeros(1, dtype=torch.long), torch.ones(1), 3, -0.5)


def test_instance_features_concatenates_in_key_order():
    from tensordict import TensorDict

    td = TensorDict({"o": torch.ones(4, 2), "a": torch.zeros(4, 1),
                     "next": {"o": torch.full((4, 2), 2.0), "r": torch.full((4,), 3.0)}}, [4])
    f = memory.instance_features(td, ["o", "a", ("next", "o"), ("next", "r")])
    assert f.shape == (4, 6)
    assert f[0].tolist() == [1, 1, 0, 2, 2, 3]
    with pytest.raises(KeyError, match="missing"):
        memory.instance_features(td, ["observation"])


ages_lists = st.lists(st.integers(min_value=1, max_value=10_000), min_size=1, max_size=30)


@settings(max_examples=60, deadline=None)
@given(ages=ages_lists, shift=st.integers(min_value=1, max_value=500),
       decay=st.floats(min_value=0.05, max_value=3.0))
def test_newer_family_members_rank_higher(ages, shift, decay):
    """Family 0 holds the same number of members as family 1, each `shift` writes newer."""
    a0 = torch.tensor(ages)
    a1 = a0 + shift
    fam = torch.cat([torch.zeros(len(ages)), torch.ones(len(ages))]).long()
    table = memory.family_activation(fam, torch.cat([a0, a1]), 1, decay)
    assert table[0] > table[1]


@settings(max_examples=60, deadline=None)
@given(ages=ages_lists, extra=ages_lists, decay=st.floats(min_value=0.05, max_value=3.0))
def test_larger_families_rank_higher_at_equal_ages(ages, extra, decay):
    """Family 0 has every age family 1 has, plus more members."""
    a1 = torch.tensor(ages)
    a0 = torch.cat([a1, torch.tensor(extra)])
    fam = torch.cat([torch.zeros(len(a0)), torch.ones(len(a1))]).long()
    table = memory.family_activation(fam, torch.cat([a0, a1]), 1, decay)
    assert table[0] > table[1]


def test_the_similarity_forms_are_one_formula():
    """S = 1/(1 + d) (eq. 5) from a distance, a squared distance or the instances: the same
    bits, since the two others go through similarity_from_distance."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(40, 6, generator=g, dtype=torch.float64)
    q = torch.randn(6, generator=g, dtype=torch.float64)
    d = torch.linalg.vector_norm(x - q, dim=-1)
    s = memory.similarity_from_distance(d)
    assert s.tolist() == pytest.approx([1 / (1 + v) for v in d.tolist()], rel=1e-15)
    assert torch.equal(memory.similarity(x, q), s)
    assert torch.equal(memory.similarity_from_sqdist(d.square()),
                       memory.similarity_from_distance(d.square().sqrt()))


@pytest.mark.parametrize("decay", [0.1, 0.5, 2.0])
def test_family_decay_sums_are_the_sums_inside_eq_10(decay):
    g = torch.Generator().manual_seed(4)
    F = 5
    fam = torch.randint(0, F, (200,), generator=g)  # family F stays empty
    ages = torch.randint(1, 5000, (200,), generator=g)
    sums = memory.family_decay_sums(fam, ages, F, decay)
    want = [sum(a ** -decay for f, a in zip(fam.tolist(), ages.tolist(), strict=True) if f == j)
            for j in range(F + 1)]
    assert sums.tolist() == pytest.approx(want, rel=1e-12)
    assert sums[F] == 0.0
    # the direct route of family_activation is their log, bit for bit
    assert torch.equal(memory.family_activation(fam, ages, F, decay), sums.log())


@pytest.mark.parametrize("decay", [0.5, 80.0])  # the direct and the log-space routes
def test_the_functions_do_not_write_to_their_inputs(decay):
    g = torch.Generator().manual_seed(5)
    fam = torch.randint(0, 3, (50,), generator=g)
    ages = torch.randint(1, 3000, (50,), generator=g).double()  # float64: no copy on the way in
    x, q = torch.randn(50, 4, generator=g), torch.randn(4, generator=g)
    d = torch.rand(50, generator=g)
    before = [t.clone() for t in (fam, ages, x, q, d)]
    memory.family_activation(fam, ages, 3, decay)
    memory.family_decay_sums(fam, ages, 3, decay)
    memory.frequency_recency(fam, ages, 3, decay)
    memory.similarity(x, q)
    memory.similarity_from_distance(d)
    memory.similarity_from_sqdist(d)
    for b, t in zip(before, (fam, ages, x, q, d), strict=True):
        assert torch.equal(b, t)


def test_the_float64_ranks_of_the_sampler_are_these_functions():
    """topk.exact_ranks, what ranks every returned instance, is rank(similarity, table[family])
    bit for bit; the tracker's tables are family_activation's (tests/replay/test_activation)."""
    from cogrun.replay.topk import exact_ranks

    g = torch.Generator().manual_seed(6)
    parts = [torch.randn(300, 5, generator=g), torch.randn(300, 1, generator=g)]
    fam = torch.randint(0, 4, (300,), generator=g, dtype=torch.int32)
    table = torch.randn(4, generator=g, dtype=torch.float64)
    q = torch.randn(6, generator=g, dtype=torch.float64)
    idx = torch.randperm(300, generator=g)[:50]
    rank, sim = exact_ranks(parts, idx, q, fam, table)
    x = torch.cat(parts, 1)[idx].double()
    want_sim = memory.similarity(x, q)
    assert torch.equal(sim, want_sim)
    assert torch.equal(rank, memory.rank(want_sim, table[fam[idx].long()]))
    assert sim.tolist() == pytest.approx(
        [ref.similarity(row, q.tolist()) for row in x.tolist()], rel=1e-12)
