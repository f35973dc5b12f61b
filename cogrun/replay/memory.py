"""The math of cognition-driven batch sampling, as small pure functions.

Every function works on batched torch tensors, on whatever device they live, and names the
equation of the paper (the CogRun paper, section "Cognition-Driven Batch Sampling",
Algorithm 1) it implements. None writes to its inputs. They are what runs:
:class:`~cogrun.replay.CognitiveSampler` featurises new instances with :func:`infusion_from_norms`
and :func:`family_id`, :class:`~cogrun.replay.activation.ActivationTracker` sums eq. 10 with
:func:`age`, :func:`family_decay_sums` and :func:`family_activation`, and the float64 ranks of
:mod:`cogrun.replay.topk` are :func:`similarity` plus the activation by :func:`rank`. The one
other form of eq. 5 is the float32 pass compiled by numba (:mod:`cogrun.replay.topk_kernels`),
which cannot call torch; it is bounded by :func:`cogrun.replay.topk.rank_error` and tested
against these functions.

Conventions (docs/DESIGN.md):

* an experience instance is ``I_i = concat(o_i, a_i, o_{i+1}, r_i)``, flattened;
* the age of an instance is counted in writes to its buffer, ``Δ = t_now - t_write + 1``: the
  newest instance has ``Δ = 1`` and nothing divides by zero;
* families are ``0 .. F - 1`` plus the overflow family ``F``.

Examples:
    >>> import torch
    >>> from cogrun.replay.memory import (
    ...     family_activation, family_id, infusion, rank, similarity, age)
    >>> obs, act, rew = torch.ones(3, 4), torch.zeros(3, 1), torch.tensor([0.0, 1.0, 5.0])
    >>> fam = family_id(infusion(obs, act, rew), num_families=10, criterion=1.0)
    >>> fam.tolist()
    [2, 5, 10]
    >>> table = family_activation(fam, age(torch.tensor([0, 1, 2]), now=2), 10, decay=0.5)
    >>> s = similarity(obs, obs[-1])
    >>> rank(s, table[fam]).shape
    torch.Size([3])
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from cogrun.checks import check_integer

__all__ = [
    "age",
    "family_activation",
    "family_decay_sums",
    "family_id",
    "frequency_recency",
    "infusion",
    "infusion_from_norms",
    "instance_features",
    "rank",
    "similarity",
    "similarity_from_distance",
    "similarity_from_sqdist",
]

# exp(-_POW_SAFE) is still a normal float64; beyond it Δ^(-λ) is summed in log space.
_POW_SAFE = 700.0


def instance_features(td: TensorDictBase, keys: Sequence[NestedKey]) -> torch.Tensor:
    """Stacks the experience instances ``I_i = concat(o_i, a_i, o_{i+1}, r_i)`` (eq. 4).

    Each key's entry is flattened over its feature dimensions; the result has shape
    ``[*td.batch_size, D]`` and the promoted floating dtype of the entries.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"o": torch.ones(2, 3), "next": {"r": torch.zeros(2, 1)}}, [2])
        >>> instance_features(td, ["o", ("next", "r")]).shape
        torch.Size([2, 4])
    """
    nb = td.batch_dims
    parts = []
    for key in keys:
        value = td.get(key, None)
        if value is None:
            raise KeyError(
                f"instance key {key!r} is missing from the data; present keys: "
                f"{sorted(map(str, td.keys(include_nested=True, leaves_only=True)))}"
            )
        parts.append(value.reshape(*td.batch_size, -1))
    dtype = torch.promote_types(torch.get_default_dtype(), parts[0].dtype)
    for p in parts[1:]:
        dtype = torch.promote_types(dtype, p.dtype)
    return torch.cat([p.to(dtype) for p in parts], dim=nb)


def similarity_from_distance(distance: torch.Tensor) -> torch.Tensor:
    """``S = 1 / (1 + d)`` from distances ``d = ‖I_i − I_t‖₂ ≥ 0`` (eq. 5, similarity term).

    Examples:
        >>> import torch
        >>> similarity_from_distance(torch.tensor([0.0, 1.0, 3.0])).tolist()
        [1.0, 0.5, 0.25]
    """
    return distance.add(1).reciprocal_()


def similarity_from_sqdist(sqdist: torch.Tensor) -> torch.Tensor:
    """``S = 1 / (1 + ‖I_i − I_t‖₂)`` from squared distances (eq. 5, similarity term).

    Negative inputs (round-off of a difference of squares) are treated as 0.

    Examples:
        >>> import torch
        >>> similarity_from_sqdist(torch.tensor([0.0, 1.0, 9.0])).tolist()
        [1.0, 0.5, 0.25]
    """
    return similarity_from_distance(sqdist.clamp_min(0).sqrt())


def similarity(instances: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Similarity ``S(I_i, I_t) = (1 + ‖I_i − I_t‖₂)⁻¹`` (eq. 5, similarity term).

    Args:
        instances: ``[N, D]`` experience instances.
        query: ``[D]`` (or broadcastable) real-time experience instance ``I_t``.

    Examples:
        >>> import torch
        >>> s = similarity(torch.tensor([[0.0, 0.0], [3.0, 4.0]]), torch.zeros(2))
        >>> [round(v, 4) for v in s.tolist()]
        [1.0, 0.1667]
    """
    return similarity_from_distance(torch.linalg.vector_norm(instances - query, dim=-1))


def infusion(observation: torch.Tensor, action: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
    """Infusion ``ℐ(I_i) = (‖o_i‖₂ + ‖a_i‖₂) · e^{r_i}`` (eq. 7).

    ``observation`` and ``action`` are ``[N, ...]`` (flattened per item); ``reward`` is ``[N]``
    or ``[N, 1]``. Returns ``[N]``. A large reward overflows to ``inf``, which lands in the
    overflow family, as the paper's rule asks.

    Examples:
        >>> import torch
        >>> infusion(torch.tensor([[3.0, 4.0]]), torch.tensor([[1.0]]), torch.zeros(1)).tolist()
        [6.0]
    """
    n = observation.shape[0]
    norm_o = torch.linalg.vector_norm(observation.reshape(n, -1), dim=-1)
    norm_a = torch.linalg.vector_norm(action.reshape(n, -1), dim=-1)
    return infusion_from_norms(norm_o, norm_a, reward.reshape(n))


def infusion_from_norms(
    observation_norm: torch.Tensor, action_norm: torch.Tensor, reward: torch.Tensor
) -> torch.Tensor:
    """Infusion ``(‖o‖ + ‖a‖) · e^r`` (eq. 7) from precomputed norms, all ``[N]``.

    Examples:
        >>> import torch
        >>> infusion_from_norms(torch.tensor([5.0]), torch.tensor([1.0]), torch.zeros(1)).tolist()
        [6.0]
    """
    return (observation_norm + action_norm) * torch.exp(reward)


def family_id(infusion_value: torch.Tensor, num_families: int, criterion: float) -> torch.Tensor:
    """Family id ``D = ⌊ℐ / c⌋`` if ``ℐ < F·c`` else ``F`` (eq. 8).

    Returns an ``int64`` tensor with values in ``0 .. F`` (``F`` is the overflow family).

    Examples:
        >>> import torch
        >>> family_id(torch.tensor([0.0, 0.99, 1.0, 9.5, 10.0, float("inf")]), 10, 1.0).tolist()
        [0, 0, 1, 9, 10, 10]
    """
    _check_family_args(num_families, criterion)
    limit = num_families * criterion
    fam = torch.floor(infusion_value / criterion)
    # Compare against F·c itself (not the floored ratio) so the boundary follows the paper.
    fam = torch.where(infusion_value < limit, fam, torch.full_like(fam, num_families))
    # The infusion is non-negative; clamp guards the floor against round-off at the top edge.
    return fam.clamp_(0, num_families).to(torch.int64)


def age(write_step: torch.Tensor, now: int | torch.Tensor) -> torch.Tensor:
    """Elapsed time ``Δ = t_now − t_write + 1`` in writes to the buffer (eq. 10; docs/DESIGN.md).

    The newest instance (written at ``t_now``) has ``Δ = 1``.

    Examples:
        >>> import torch
        >>> age(torch.tensor([0, 5, 9]), now=9).tolist()
        [10, 5, 1]
    """
    return (now - write_step) + 1


def family_decay_sums(
    family: torch.Tensor, age_value: torch.Tensor, num_families: int, decay: float
) -> torch.Tensor:
    """Per-family ``Σ_{k ∈ family j} Δ_{j,k}^(−λ)``, the sum inside the log of eq. 10.

    A float64 ``[F + 1]`` tensor (0 for an empty family), summed directly: exact while
    ``Δ^(−λ)`` stays a normal float64 (``λ · log Δ < 700``; :func:`family_activation` goes to
    log space beyond). ``decay`` is not checked here (the callers check it once).

    Examples:
        >>> import torch
        >>> family_decay_sums(torch.tensor([0, 0, 1]), torch.tensor([1, 4, 1]), 2, 0.5).tolist()
        [1.5, 1.0, 0.0]
    """
    out = torch.zeros(num_families + 1, dtype=torch.float64, device=age_value.device)
    return out.index_add_(0, family.reshape(-1),
                          age_value.reshape(-1).to(torch.float64).pow(-decay))


def family_activation(
    family: torch.Tensor,
    age_value: torch.Tensor,
    num_families: int,
    decay: float,
    max_age: int | None = None,
) -> torch.Tensor:
    """Per-family frequency + recency ``log Σ_{k ∈ family j} Δ_{j,k}^(−λ)`` (eq. 10).

    Args:
        family: ``[N]`` integer family ids in ``0 .. F``.
        age_value: ``[N]`` ages ``Δ ≥ 1`` (see :func:`age`).
        num_families: ``F``; the table has ``F + 1`` entries (the overflow family included).
        decay: memory decay ``λ > 0``.
        max_age: an upper bound of the ages, if known (saves a reduction).

    Returns:
        A float64 ``[F + 1]`` table; an empty family gets ``-inf``. It is a scatter
        log-sum-exp of ``−λ · log Δ``: summed directly while ``Δ^(−λ)`` cannot underflow,
        and shifted by each family's maximum otherwise, so long histories stay exact.

    Examples:
        >>> import torch
        >>> t = family_activation(torch.tensor([0, 0, 1]), torch.tensor([1, 4, 1]), 2, 0.5)
        >>> [round(v, 4) for v in t.tolist()]
        [0.4055, 0.0, -inf]
    """
    _check_decay(decay)
    size = num_families + 1
    family = family.reshape(-1)
    a = age_value.reshape(-1).to(torch.float64)
    if a.numel() == 0:
        return torch.full((size,), -torch.inf, dtype=torch.float64, device=a.device)
    top = float(a.max()) if max_age is None else float(max_age)
    if decay * math.log(max(top, 1.0)) < _POW_SAFE:
        return family_decay_sums(family, a, num_families, decay).log_()
    # Log space: x = -λ log Δ, shift by the per-family maximum before exponentiating.
    out = torch.zeros(size, dtype=torch.float64, device=a.device)
    x = a.log().mul_(-decay)
    peak = torch.full((size,), -torch.inf, dtype=torch.float64, device=a.device)
    family = family.long()
    peak.scatter_reduce_(0, family, x, reduce="amax")
    out.index_add_(0, family, (x - peak[family]).exp_())
    return out.log_().add_(peak)


def frequency_recency(
    family: torch.Tensor, age_value: torch.Tensor, num_families: int, decay: float
) -> torch.Tensor:
    """Per-instance ``F(I_i) + R(I_i)``: the activation of the instance's family (eq. 10).

    Examples:
        >>> import torch
        >>> fam = torch.tensor([0, 0, 1])
        >>> frequency_recency(fam, torch.tensor([1, 4, 1]), 2, 0.5).tolist()[2]
        0.0
    """
    return family_activation(family, age_value, num_families, decay)[family.reshape(-1)]


def rank(similarity_value: torch.Tensor, frequency_recency_value: torch.Tensor) -> torch.Tensor:
    """``rank(I_i, I_t) = S(I_i, I_t) + F(I_i) + R(I_i)`` (eq. 5).

    Examples:
        >>> import torch
        >>> rank(torch.tensor([0.5]), torch.tensor([1.0])).tolist()
        [1.5]
    """
    return similarity_value + frequency_recency_value


def _check_family_args(num_families: int, criterion: float) -> None:
    check_integer(num_families, "num_families (F)", 1)
    if not (isinstance(criterion, (int, float)) and criterion > 0 and criterion < float("inf")):
        raise ValueError(f"family_criterion (c) must be a finite number > 0, got {criterion!r}")


def _check_decay(decay: float) -> None:
    if not (isinstance(decay, (int, float)) and decay > 0 and decay < float("inf")):
        raise ValueError(f"decay (λ) must be a finite number > 0, got {decay!r}")
