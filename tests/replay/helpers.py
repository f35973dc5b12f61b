"""Test data and the reference ranking of a whole replay buffer."""

from __future__ import annotations

import itertools

import pytest
import torch
from tensordict import TensorDict

from tests.replay import reference as ref

KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"))


def transitions(
    n: int,
    *,
    obs_dim: int = 4,
    act_dim: int = 2,
    seed: int = 0,
    offset: float = 0.0,
    scale: float = 1.0,
    reward_scale: float = 1.0,
    rational: torch.Tensor | None = None,
) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = offset + scale * torch.randn(n, obs_dim, generator=g)
    data = {
        "observation": obs,
        "action": torch.randn(n, act_dim, generator=g).clamp(-1, 1),
        "next": {
            "observation": obs + 0.1 * scale * torch.randn(n, obs_dim, generator=g),
            "reward": reward_scale * torch.randn(n, 1, generator=g),
        },
    }
    if rational is not None:
        data["next"]["rational"] = rational.reshape(n, 1).bool()
    return TensorDict(data, [n])


def ring_write_steps(total_writes: int, capacity: int) -> dict[int, int]:
    """slot -> step of its newest write, for a round-robin ring of `capacity` slots."""
    steps: dict[int, int] = {}
    for i in range(total_writes):
        steps[i % capacity] = i
    return steps


def reference_ranks(stored: TensorDict, write_steps: dict[int, int], now: int, query,
                    F: int, c: float, decay: float, exclude=()):
    """(rank, similarity, activation) per slot of `stored` from the plain implementation."""
    slots = [i for i in range(stored.shape[0]) if i not in set(exclude)]
    rows = stored[torch.tensor(slots)] if slots else stored[:0]
    inst = [
        ref.flat(o) + ref.flat(a) + ref.flat(no) + ref.flat(r)
        for o, a, no, r in zip(*(rows.get(k).double().tolist() for k in KEYS), strict=True)
    ]
    inf_in = [
        (ref.flat(o), ref.flat(a), ref.flat(r)[0])
        for o, a, r in zip(*(rows.get(k).double().tolist() for k in
                             ("observation", "action", ("next", "reward"))), strict=True)
    ]
    steps = [write_steps[i] for i in slots]
    rank, sim, act = ref.ranks(inst, inf_in, steps, now, query, F, c, decay)
    return dict(zip(slots, rank, strict=True)), dict(zip(slots, sim, strict=True)), \
        dict(zip(slots, act, strict=True))


def flat_instance(td: TensorDict) -> list[float]:
    return [v for k in KEYS for v in ref.flat(td.get(k).double().tolist())]


def assert_is_topk(batch, ranks, k, sims=None, acts=None, tol=2e-5):
    """`batch` (index, rank, similarity, activation) is the top-`k` of `ranks` (slot -> rank)."""
    idx = batch["index"].tolist()
    assert len(idx) == k
    assert len(set(idx)) == k, "top-K indices must be distinct"
    got = batch["rank"].tolist()
    assert all(a >= b for a, b in itertools.pairwise(got)), "ranks must be decreasing"
    for i, r in zip(idx, got, strict=True):
        assert r == pytest.approx(ranks[i], abs=tol)
    if sims is not None:
        assert batch["similarity"].tolist() == pytest.approx([sims[i] for i in idx], abs=tol)
    if acts is not None:
        assert batch["activation"].tolist() == pytest.approx([acts[i] for i in idx], abs=tol)
    rest = [r for i, r in ranks.items() if i not in set(idx)]
    if rest:
        assert min(ranks[i] for i in idx) >= max(rest) - tol, "a better instance was left out"
