"""DualReplayBuffer: routing, batch composition, every sampler kind, persistence, bad input."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, RandomSampler

from cogrun.replay import BufferStorage, CognitiveSampler, DualReplayBuffer, EnergySplit
from tests.replay import reference as ref
from tests.replay.helpers import flat_instance, transitions


def cognitive():
    return CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5)


def routed(n, every=4, seed=0, **kw):
    flags = torch.arange(n) % every == 0
    return transitions(n, seed=seed, rational=flags, **kw), flags


def test_routing_by_the_rational_flag():
    rb = DualReplayBuffer(capacity=100, k_learning=6, k_rational=2)
    data, flags = routed(40)
    idx_l, idx_r = rb.extend(data)
    assert (len(rb.learning), len(rb.rational)) == (30, 10)
    assert idx_l.numel() == 30 and idx_r.numel() == 10
    assert torch.equal(rb.rational.storage.get(slice(0, 10))["observation"],
                       data["observation"][flags])
    assert torch.equal(rb.learning.storage.get(slice(0, 30))["observation"],
                       data["observation"][~flags])
    assert len(rb) == 40


def test_custom_routing_key():
    rb = DualReplayBuffer(capacity=50, k_learning=2, k_rational=2).set_keys(routing="teacher")
    data = transitions(10, seed=1)
    data["teacher"] = torch.arange(10) < 3
    rb.extend(data)
    assert (len(rb.learning), len(rb.rational)) == (7, 3)


@pytest.mark.parametrize("factory", [RandomSampler, cognitive,
                                     lambda: PrioritizedSampler(200, alpha=0.7, beta=0.5)],
                         ids=["random", "cognitive", "prioritized"])
def test_batch_is_k_learning_then_k_rational_with_source(factory):
    rb = DualReplayBuffer(capacity=200, k_learning=12, k_rational=4, sampler=factory)
    data, _ = routed(120, seed=2)
    rb.extend(data)
    batch = rb.sample()
    assert batch["source"].tolist() == [0] * 12 + [1] * 4
    # every item is the stored item at its index in its own buffer
    for s, buf in ((0, rb.learning), (1, rb.rational)):
        part = batch[batch["source"] == s]
        stored = buf.storage.get(part["index"])
        assert torch.equal(stored["observation"], part["observation"])
        assert bool(stored["next", "rational"].all()) == bool(s)
    # another batch size keeps the ratio K_R / (K_L + K_R)
    assert batch.shape == (16,)
    assert rb.sample(8)["source"].tolist() == [0] * 6 + [1] * 2


def test_short_buffer_is_filled_from_the_other():
    rb = DualReplayBuffer(capacity=100, k_learning=10, k_rational=6, sampler=cognitive)
    data, _ = routed(40, every=20, seed=3)  # 2 rational transitions
    rb.extend(data)
    batch = rb.sample()
    assert batch["source"].tolist() == [0] * 14 + [1] * 2
    # only rational data: the learning share comes from B_R
    rb2 = DualReplayBuffer(capacity=100, k_learning=10, k_rational=6, sampler=cognitive)
    data, _ = routed(30, every=1, seed=4)
    rb2.extend(data)
    assert rb2.sample()["source"].tolist() == [1] * 16
    # both short: everything there is
    rb3 = DualReplayBuffer(capacity=100, k_learning=10, k_rational=6, sampler=cognitive)
    data, _ = routed(9, every=3, seed=5)
    rb3.extend(data)
    assert rb3.sample().shape == (9,)


def test_both_buffers_rank_against_the_newest_transition_of_either():
    rb = DualReplayBuffer(capacity=300, k_learning=5, k_rational=5, sampler=cognitive)
    data, _ = routed(100, every=3, seed=6)
    data["next", "rational"][-1] = True  # the newest transition goes to B_R
    rb.extend(data)
    query = flat_instance(data[-1])
    batch = rb.sample()
    learn = batch[batch["source"] == 0]
    stored = rb.learning.storage.get(slice(0, len(rb.learning)))
    sims = [ref.similarity(flat_instance(stored[i]), query) for i in range(len(rb.learning))]
    for i, s in zip(learn["index"].tolist(), learn["similarity"].tolist(), strict=True):
        assert s == pytest.approx(sims[i], abs=1e-5)
    # the newest transition itself is the top rational item, with similarity 1
    rat = batch[batch["source"] == 1]
    assert rat["similarity"].max().item() == pytest.approx(1.0)
    # an explicit query overrides it for both buffers
    other = transitions(1, seed=7)[0]
    rb.set_query(other)
    learn = rb.sample()
    q2 = flat_instance(other)
    part = learn[learn["source"] == 0]
    for i, s in zip(part["index"].tolist(), part["similarity"].tolist(), strict=True):
        assert s == pytest.approx(ref.similarity(flat_instance(stored[i]), q2), abs=1e-5)


def test_prioritized_updates_go_back_to_the_right_buffer():
    torch.manual_seed(0)
    rb = DualReplayBuffer(capacity=64, k_learning=48, k_rational=16,
                          sampler=lambda: PrioritizedSampler(64, alpha=1.0, beta=0.5))
    data, _ = routed(64, every=2, seed=8)
    rb.extend(data)
    batch = rb.sample()
    # give one learning item and one rational item all the priority
    target = {0: int(batch["index"][0]), 1: int(batch["index"][-1])}
    td_error = torch.full((batch.shape[0],), 1e-6)
    for s, i in target.items():  # a batch drawn with replacement may repeat the target
        td_error[(batch["source"] == s) & (batch["index"] == i)] = 1e3
    batch["td_error"] = td_error
    rb.update_tensordict_priority(batch)
    after = rb.sample()
    for s in (0, 1):
        picked = after[after["source"] == s]["index"]
        frac = float((picked == target[s]).float().mean())
        assert frac > 0.9, (s, frac)


def test_energy_split_is_real_drl_teacher_share():
    P = torch.diag(torch.tensor([1.0, 2.0]))
    rule = EnergySplit(P, rho1=10.0, rho2=0.1)
    rb = DualReplayBuffer(capacity=100, k_learning=60, k_rational=4, split=rule)
    data, _ = routed(160, every=4, seed=9)  # 120 learning, 40 rational: neither runs short
    data["state"] = torch.zeros(160, 2)
    data["state"][-1] = torch.tensor([0.1, 0.05])
    rb.extend(data)
    s = torch.tensor([0.1, 0.05], dtype=torch.float64)
    expected = max(1, min(63, math.floor(64 * (10 * float(s @ P.double() @ s) + 0.1))))
    assert rb.split_sizes() == (64 - expected, expected)
    assert int(rb.sample()["source"].sum()) == expected
    # a high-energy state clips at L - 1, a zero state at floor(L * rho2)
    assert rule(64, data[-1].clone().set("state", torch.tensor([5.0, 5.0]))) == 63
    assert rule(64, data[-1].clone().set("state", torch.zeros(2))) == 6


def test_memmap_dumps_loads_next_batch_identical(tmp_path):
    rb = DualReplayBuffer(capacity=64, k_learning=12, k_rational=4, sampler=cognitive,
                          storage=BufferStorage("memmap", scratch_dir=tmp_path / "scratch"))
    for i in range(4):
        rb.extend(routed(30, seed=10 + i)[0])  # wraps both rings
    rb.sample()
    rb.dumps(tmp_path / "saved")
    fresh = DualReplayBuffer(capacity=64, k_learning=12, k_rational=4, sampler=cognitive,
                             storage=BufferStorage("memmap", scratch_dir=tmp_path / "scratch2"))
    fresh.loads(tmp_path / "saved")
    assert (len(fresh.learning), len(fresh.rational)) == (len(rb.learning), len(rb.rational))
    a, b = rb.sample(), fresh.sample()
    for key in ("index", "source", "rank", "observation"):
        assert torch.equal(a[key], b[key]), key
    # and the lives go on identically
    more = routed(7, seed=20)[0]
    rb.extend(more)
    fresh.extend(more.clone())
    assert torch.equal(rb.sample()["index"], fresh.sample()["index"])


def test_state_dict_round_trip_keeps_every_item():
    rb = DualReplayBuffer(capacity=50, k_learning=3, k_rational=3, sampler=cognitive)
    rb.extend(routed(40, seed=21)[0])
    fresh = DualReplayBuffer(capacity=50, k_learning=3, k_rational=3, sampler=cognitive)
    fresh.load_state_dict(rb.state_dict())
    for a, b in ((rb.learning, fresh.learning), (rb.rational, fresh.rational)):
        assert torch.equal(a.storage.get(slice(0, len(a)))["observation"],
                           b.storage.get(slice(0, len(b)))["observation"])
    assert torch.equal(rb.sample()["index"], fresh.sample()["index"])


def test_loading_into_other_sampler_kinds_is_refused(tmp_path):
    rb = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2, sampler=cognitive)
    rb.extend(routed(10, seed=22)[0])
    rb.dumps(tmp_path / "a")
    other = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2)
    with pytest.raises(ValueError, match="samplers"):
        other.loads(tmp_path / "a")
    with pytest.raises(FileNotFoundError, match="no DualReplayBuffer"):
        other.loads(tmp_path / "nothing")


# --------------------------------------------------------------------------- bad input
def test_missing_or_non_boolean_routing_key():
    rb = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2)
    with pytest.raises(KeyError, match="routing key"):
        rb.extend(transitions(4, seed=23))
    data = transitions(4, seed=23)
    data["next", "rational"] = torch.zeros(4, 1, dtype=torch.long)
    with pytest.raises(TypeError, match="must be bool or a float share"):
        rb.extend(data)
    data["next", "rational"] = torch.full((4, 1), 1.5)
    with pytest.raises(ValueError, match=r"share in \[0, 1\]"):
        rb.extend(data)
    share = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2, routing_rule="all")
    data["next", "rational"] = torch.ones(4, 1, dtype=torch.bool)
    with pytest.raises(TypeError, match="reads a share"):
        share.extend(data)
    with pytest.raises(ValueError, match="routing_rule"):
        DualReplayBuffer(capacity=20, k_learning=2, k_rational=2, routing_rule="most")
    assert len(rb) == 0 and len(share) == 0


@pytest.mark.parametrize("rule, to_rational", [
    ("any", [False, True, True, True, True]),
    ("majority", [False, False, False, True, True]),  # a tie stays with the learning agent
    ("all", [False, False, False, False, True])])
def test_a_partly_rational_step_goes_where_the_rule_says(rule, to_rational):
    # the Rational-Agent acted in 0, 1, 5, 6 and all 10 of a step's fast sub-steps
    data = transitions(5, seed=26)
    data["next", "rational_fraction"] = torch.tensor([[0.0], [0.1], [0.5], [0.6], [1.0]])
    rb = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2, routing_rule=rule
                          ).set_keys(routing=("next", "rational_fraction"))
    rb.extend(data)
    wanted = torch.tensor(to_rational)
    assert len(rb.rational) == int(wanted.sum()) and len(rb.learning) == int((~wanted).sum())
    assert torch.equal(rb.rational.storage.get(slice(0, len(rb.rational)))["observation"],
                       data["observation"][wanted])


def test_non_finite_data_is_rejected_before_anything_is_written():
    rb = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2, sampler=cognitive)
    rb.extend(routed(6, seed=24)[0])
    data, _ = routed(6, seed=25)
    data["next", "reward"][4] = float("nan")
    with pytest.raises(ValueError, match=r"reward'\) at index \[4\]"):
        rb.extend(data)
    assert len(rb) == 6  # the earlier experience is intact, the bad batch was not half-written


def test_empty_and_bad_configuration():
    rb = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2)
    with pytest.raises(RuntimeError, match="empty"):
        rb.sample()
    with pytest.raises(TypeError, match="factory"):
        DualReplayBuffer(capacity=20, sampler=cognitive())
    with pytest.raises(ValueError, match="k_learning"):
        DualReplayBuffer(capacity=20, k_learning=-1)
    with pytest.raises(ValueError, match="capacity"):
        DualReplayBuffer(capacity=0)
    with pytest.raises(ValueError, match="storage"):
        DualReplayBuffer(capacity=10, storage="disk")
    bad = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2, split=lambda n, t: n + 1)
    bad.extend(routed(5, seed=26)[0])
    with pytest.raises(ValueError, match="split rule"):
        bad.sample()


def test_dumps_and_loads_with_one_buffer_never_written(tmp_path):
    rb = DualReplayBuffer(100, 4, 4, sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    n = 12
    rb.extend(TensorDict({"observation": torch.randn(n, 3), "action": torch.randn(n, 1),
                          "next": {"observation": torch.randn(n, 3), "reward": torch.randn(n, 1),
                                   "rational": torch.zeros(n, 1, dtype=torch.bool)}}, [n]))
    assert len(rb.rational) == 0
    rb.dumps(tmp_path / "rb")
    again = DualReplayBuffer(100, 4, 4, sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
    again.loads(tmp_path / "rb")
    assert (len(again.learning), len(again.rational)) == (12, 0)
    assert torch.equal(again.sample()["index"], rb.sample()["index"])


def test_one_buffer_takes_every_transition_and_draws_them_all():
    rb = DualReplayBuffer(capacity=100, k_learning=8, k_rational=0).set_keys(routing=None)
    data, _ = routed(40)  # 10 of them rational: into the one buffer all the same
    rb.extend(data)
    assert (len(rb.learning), len(rb.rational)) == (40, 0)
    assert torch.equal(rb.learning.storage.get(slice(0, 40))["observation"],
                       data["observation"])
    batch = rb.sample()
    assert batch.shape == (8,) and int(batch["source"].sum()) == 0


def test_rational_transitions_kept_but_never_drawn():
    rb = DualReplayBuffer(capacity=100, k_learning=8, k_rational=0, draw_rational=False)
    data, flags = routed(40, every=2)  # 20 and 20
    rb.extend(data[:3])  # B_L holds 1, B_R 2: a batch is the one learning item, not filled
    assert (len(rb.learning), len(rb.rational)) == (1, 2)
    assert int(rb.sample()["source"].sum()) == 0 and rb.sample().shape == (1,)
    rb.extend(data[3:])
    assert (len(rb.learning), len(rb.rational)) == (20, 20)  # nothing lost
    for _ in range(5):
        assert not bool(rb.sample(16)["source"].any())
    only_rational = DualReplayBuffer(capacity=10, k_learning=4, k_rational=0,
                                     draw_rational=False)
    only_rational.extend(data[flags][:3])
    with pytest.raises(RuntimeError, match="draw_rational=False"):
        only_rational.sample()
    with pytest.raises(ValueError, match="k_rational must be 0"):
        DualReplayBuffer(capacity=10, k_learning=4, k_rational=2, draw_rational=False)


def test_energy_split_on_an_envelope_uses_its_energy():
    from cogrun.safety import SafetySet, safety_envelope

    envelope = safety_envelope(SafetySet(torch.eye(2), [0.5, -1.0], [2.5, 1.0]))
    envelope.one_sided = torch.tensor([True, False])
    rule = EnergySplit(envelope, rho1=10.0, rho2=0.1)
    far = TensorDict({"state": torch.tensor([9.0, 0.0])}, [])  # one-sided: far counts 0
    near = TensorDict({"state": torch.tensor([1.4, 0.1])}, [])
    assert rule(100, far) == 10
    # the envelope is the box's inscribed ellipse: centre (1.5, 0), semi-axes (1, 1)
    assert rule(100, near) == math.floor(100 * (10 * (0.1 ** 2 + 0.1 ** 2) + 0.1))


def test_keys_store_only_what_is_named_and_the_newest_keeps_everything():
    """``keys``: the buffers hold the named leaves only (after the applied-action swap); the
    newest transition, which the split rule and the query read, keeps every key; a write that
    lacks an instance key is still refused whole (the sampler names it)."""
    P = torch.diag(torch.tensor([1.0, 2.0]))
    keys = ["observation", "action", "action_learning", ("next", "observation"),
            ("next", "reward")]
    rb = DualReplayBuffer(capacity=100, k_learning=6, k_rational=2, sampler=cognitive,
                          split=EnergySplit(P, rho1=10.0, rho2=0.1), keys=keys)
    data, flags = routed(40, seed=11)
    data["state"] = torch.full((40, 2), 0.05)
    data["next", "action_applied"] = data["action"] + 1.0
    rb.extend(data)
    stored = rb.learning.storage.get(slice(0, len(rb.learning)))
    assert set(stored.keys(True, True)) - {"index"} == {"observation", "action", "action_learning",
                                            ("next", "observation"), ("next", "reward")}
    assert torch.equal(stored["action"], data["action"][~flags] + 1.0)  # the applied one
    assert torch.equal(stored["action_learning"], data["action"][~flags])
    assert "state" in rb.latest and rb.split_sizes()[1] >= 1  # the split reads it
    assert set(rb.sample().keys(True, True)) >= set(stored.keys(True, True))
    before = len(rb)
    with pytest.raises(KeyError, match="missing"):
        rb.extend(data.exclude(("next", "reward")))
    assert len(rb) == before
    with pytest.raises(ValueError, match="at least one key"):
        DualReplayBuffer(capacity=10, keys=[])


def test_a_query_is_ranked_as_it_would_be_stored_with_the_applied_action():
    """An env step's output holds the proposal in ``action`` and the applied action beside it:
    stored, the applied one is ``action``; a query set from such an output ranks the same
    way, so the newest stored transition is found again with similarity 1."""
    rb = DualReplayBuffer(capacity=300, k_learning=5, k_rational=0, sampler=cognitive)
    data = transitions(60, seed=3, rational=torch.zeros(60, dtype=torch.bool))  # all to B_L
    data["next", "action_applied"] = data["action"] + 1.0
    rb.extend(data)
    stored = rb.learning.storage.get(slice(0, len(rb.learning)))
    assert torch.equal(stored["action"], data["next", "action_applied"])
    assert torch.equal(stored["action_learning"], data["action"])
    rb.set_query(data[17])  # as an env step gives it: the proposal in "action"
    assert torch.equal(rb.query["action"], data["next", "action_applied"][17])
    assert torch.equal(data[17]["action"], data["action"][17])  # the caller's is untouched
    batch = rb.sample()
    assert batch["index"][0].item() == 17 and batch["similarity"][0].item() == pytest.approx(1.0)
    plain = rb.as_stored(data[:2].exclude(("next", "action_applied")))
    assert torch.equal(plain["action"], data["action"][:2])  # nothing applied: as it comes


def test_set_keys_names_what_is_wrong_and_the_applied_action_key_moves():
    rb = DualReplayBuffer(capacity=20, k_learning=2, k_rational=2)
    with pytest.raises(ValueError, match="DualReplayBuffer has no key 'route'; its keys"):
        rb.set_keys(route="r")
    data = transitions(4, seed=3)
    data["next", "rational"] = torch.ones(4, 1, dtype=torch.bool)
    data["next", "applied"] = data["action"] + 1.0  # the applied action, under another key
    rb.set_keys(applied_action=("next", "applied")).extend(data)
    stored = rb.rational.storage.get(slice(0, 4))
    assert torch.equal(stored["action"], data["action"] + 1.0)  # stored: the applied action
    assert torch.equal(stored["action_learning"], data["action"])  # the proposal kept
