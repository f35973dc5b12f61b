"""The passes over every row: the compiled kernels against their torch form and the closed form."""

from __future__ import annotations

import pytest
import torch

import cogrun.replay.topk_kernels as kernels
from cogrun.replay import memory
from cogrun.replay.topk import rank_error


def _pieces(parts, q):
    out, start = [], 0
    for p in parts:
        out.append((p, q[start:start + p.shape[1]].float()))
        start += p.shape[1]
    return out


@pytest.mark.parametrize("n_parts", [1, 4, 6])  # six: two kernel groups, summed through acc
def test_the_compiled_pass_is_the_torch_pass_and_the_closed_form_within_the_bound(n_parts):
    g = torch.Generator().manual_seed(0)
    n = 5000
    parts = [torch.randn(n, 3, generator=g) * 5 for _ in range(n_parts)]
    q = torch.randn(3 * n_parts, generator=g, dtype=torch.float64)
    fam = torch.randint(0, 4, (n,), generator=g, dtype=torch.int32)
    table = torch.tensor([0.5, -1.0, 2.0, 0.0])
    pieces = _pieces(parts, q)
    d_c, d_t = torch.empty(n), torch.empty(n)
    compiled = kernels.compiled_pass(pieces, fam, table, excluded=3, threads=2, distances=d_c)
    plain = kernels.torch_pass(pieces, fam, table, excluded=3, distances=d_t)
    x = torch.cat(parts, 1).double()
    exact = memory.rank(memory.similarity(x, q.float().double()), table.double()[fam.long()])
    err = rank_error(3 * n_parts, n_parts, 2.0)
    keep = fam != 3
    assert bool((compiled[~keep] == -torch.inf).all() and (plain[~keep] == -torch.inf).all())
    assert float((compiled[keep].double() - exact[keep]).abs().max()) <= err
    assert float((plain[keep].double() - exact[keep]).abs().max()) <= err
    # the distances of the rows ranked (the compiled pass skips excluded rows)
    dist = torch.linalg.vector_norm(x - q.float().double(), dim=-1)[keep]
    assert torch.allclose(d_c[keep].double(), dist, rtol=1e-5)
    assert torch.allclose(d_t[keep].double(), dist, rtol=1e-5)
    # pass_ranks takes the compiled pass for float32 data on the CPU
    assert torch.equal(kernels.pass_ranks(pieces, fam, table, 3, threads=1), compiled)


def test_upper_ranks_and_at_least_compiled_and_in_torch(monkeypatch):
    g = torch.Generator().manual_seed(1)
    dist = torch.rand(3000, generator=g) * 10
    fam = torch.randint(0, 3, (3000,), generator=g, dtype=torch.int32)
    table = torch.tensor([0.0, 1.0, -0.5])
    compiled = kernels.upper_ranks(dist, fam, table, 0.999, 0.25, excluded=2)
    x = torch.randn(5000, generator=g)
    threshold = x.sort().values[-40]
    keep = kernels.at_least(x, threshold)
    monkeypatch.setattr(kernels, "_kernels", lambda: None)  # as on CUDA or without numba
    plain = kernels.upper_ranks(dist, fam, table, 0.999, 0.25, excluded=2)
    low = (dist.double() * 0.999 - 0.25).clamp_min(0)
    want = memory.rank(memory.similarity_from_distance(low), table.double()[fam.long()])
    valid = fam != 2
    for got in (compiled, plain):
        assert bool((got[~valid] == -torch.inf).all())
        assert torch.allclose(got[valid].double(), want[valid], rtol=0, atol=1e-6)
    assert torch.equal(keep, kernels.at_least(x, threshold))
    assert keep.tolist() == [i for i, v in enumerate(x.tolist()) if v >= float(threshold)]


_EVERY_KERNEL = """
import torch
import cogrun.replay.topk_kernels as k
g = torch.Generator().manual_seed(0)
fam = torch.zeros(100, dtype=torch.int32)
table, q = torch.zeros(1), torch.zeros(3)
for n_parts in (1, 6):  # rank_rows; sq_rows then rank_rows
    k.compiled_pass([(torch.randn(100, 3, generator=g), q)] * n_parts, fam, table)
k.upper_ranks(torch.rand(100, generator=g), fam, table, 1.0, 0.1)
k.at_least(torch.rand(100, generator=g), torch.tensor(0.5))
"""


def test_a_second_process_loads_every_kernel_from_numbas_cache(tmp_path):
    """The kernels are module-level functions: the first process compiles and stores each one,
    the next loads them all and stores nothing new (a kernel that missed the cache was compiled
    again in every process and left one more file)."""
    import os
    import subprocess
    import sys

    cache = tmp_path / "numba-cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "NUMBA_DEBUG_CACHE": "1"}

    def run() -> str:
        done = subprocess.run([sys.executable, "-c", _EVERY_KERNEL], env=env, text=True,
                              capture_output=True, timeout=300)
        assert done.returncode == 0, done.stderr
        return done.stdout + done.stderr

    first = run()
    files = sorted(p.name for p in cache.rglob("*.nb?"))
    for name in ("rank_rows", "sq_rows", "upper_ranks", "at_least"):
        assert f"topk_numba.{name}" in first and any(f"topk_numba.{name}-" in f for f in files)
    second = run()
    assert "data saved" not in second and "data loaded" in second, second
    assert sorted(p.name for p in cache.rglob("*.nb?")) == files
