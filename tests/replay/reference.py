"""A deliberately plain re-implementation of eq. 5 and Algorithm 1: Python loops, floats.

The tests compare the vectorised library against this. Nothing here imports cogrun.
"""

from __future__ import annotations

import math


def flat(values) -> list[float]:
    """Flattens a nested list (a tensor's .tolist()) into floats."""
    if isinstance(values, (int, float)):
        return [float(values)]
    out: list[float] = []
    for v in values:
        out.extend(flat(v))
    return out


def norm(v: list[float]) -> float:
    return math.sqrt(sum(x * x for x in v))


def similarity(a: list[float], b: list[float]) -> float:
    return 1.0 / (1.0 + math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b, strict=True))))


def infusion(o: list[float], a: list[float], r: float) -> float:
    try:
        return (norm(o) + norm(a)) * math.exp(r)
    except OverflowError:
        return math.inf


def family(inf: float, F: int, c: float) -> int:
    if inf < F * c:
        return math.floor(inf / c)
    return F


def family_activation(families: list[int], ages: list[int], F: int, decay: float) -> list[float]:
    """log sum_k age_k^-decay per family, summed in log space with Python floats."""
    out = []
    for j in range(F + 1):
        logs = [-decay * math.log(a) for f, a in zip(families, ages, strict=True) if f == j]
        if not logs:
            out.append(-math.inf)
            continue
        m = max(logs)
        out.append(m + math.log(sum(math.exp(x - m) for x in logs)))
    return out


def ranks(instances, infusion_inputs, write_steps, now, query, F, c, decay):
    """Ranks of every instance; returns (rank, similarity, activation) lists.

    instances: list of flattened instances; infusion_inputs: list of (o, a, r);
    write_steps: list of ints; now: step of the newest write; query: flattened instance.
    """
    fams = [family(infusion(o, a, r), F, c) for (o, a, r) in infusion_inputs]
    ages = [now - w + 1 for w in write_steps]
    table = family_activation(fams, ages, F, decay)
    sims = [similarity(x, query) for x in instances]
    acts = [table[f] for f in fams]
    return [s + a for s, a in zip(sims, acts, strict=True)], sims, acts
