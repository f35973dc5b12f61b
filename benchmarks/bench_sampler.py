"""CognitiveSampler against TorchRL's samplers and the roofline read, as a printed table.

Instances of 76 floats (o 36, a 3, o' 36, r 1), batch 256, N in {1e4, 1e5, 1e6}. In one run,
for each N:

* ``roofline``: one plain reduction over the stored instance features (the time to read them);
* ``cognitive``: the exact top-K draw, measured *cold*: one new transition is written before
  every draw (as in runtime learning), so the query, the recency terms and the family
  activations all change; ``warm`` repeats the draw with nothing written in between;
* ``random`` / ``prioritized``: TorchRL's RandomSampler and PrioritizedSampler draws;
* ``cycle``: one runtime-learning step, write one transition then draw, cognitive against
  prioritized (each sampler's per-write work is then counted where it happens: the
  prioritized sum tree at the write, the cognitive featurisation at the draw);
* ``extend``: writing the buffer in chunks of 1000 with CognitiveSampler vs RandomSampler;
  the cognitive sampler featurises new items lazily at the next draw, so ``extend+feat``
  adds that deferred work;
* the sampler's own state in bytes per stored item;
* the options against the exact top-K: stochastic retrieval (softmax(rank/τ)) and a bounded
  candidate pool, with their overlap with the exact top-K and mean rank.

* the draw against the one-read floor on isotropic Gaussian features (where distances
  concentrate: the hardest case for a certificate) and on robot-like data (:func:`trajectory`),
  with the candidates ranked in float64 and the slack of the result (0: certified exact);
* the first draws after filling a buffer, on a quiet machine and with another process busy.

Targets (issue 2): cognitive/roofline <= 2 at N = 1e6; cognitive/prioritized <= 3 at N = 1e4;
extend ratio <= 2; state <= 16 bytes per item. Issue 17: draw/floor <= 3 (isotropic, 1e5 and
1e6) and <= 1.5 (robot-like, 1e6); busy first draws <= 2x quiet. Figures are ratios measured
in the same run, since this machine is noisy.

    python benchmarks/bench_sampler.py            # all sizes
    python benchmarks/bench_sampler.py --sizes 10000 --repeats 5
"""

from __future__ import annotations

import argparse
import logging
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, RandomSampler

from cogrun.replay import CognitiveSampler

parser = argparse.ArgumentParser(description="CognitiveSampler benchmark")
parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
parser.add_argument("--batch", type=int, default=256)
parser.add_argument("--repeats", type=int, default=15)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--offset", type=float, default=0.0,
                    help="shift the observations away from the origin (e.g. 30 for positions "
                         "in metres far from the map origin)")
parser.add_argument("--spread", type=float, default=1.0, help="scale of the observations")
parser.add_argument("--busy", type=int, default=1_000_000,
                    help="buffer size of the busy-neighbour check (0: skip it)")


def make_data(n: int, seed: int, offset: float = 0.0, spread: float = 1.0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = offset + spread * torch.randn(n, 36, generator=g)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, 3, generator=g) * 2 - 1,
            "next": {
                "observation": obs + 0.1 * spread * torch.randn(n, 36, generator=g),
                "reward": torch.randn(n, 1, generator=g),
            },
        },
        [n],
    )


def median_ms(fn: Callable[[], object], repeats: int, setup: Callable[[], object] | None = None):
    times = []
    for _ in range(repeats):
        if setup is not None:
            setup()
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def fill(rb: TensorDictReplayBuffer, data: TensorDict, chunk: int = 1000) -> float:
    """Writes ``data`` in chunks; returns the seconds spent after the first chunk (which
    allocates the storage, the same for every sampler)."""
    rb.extend(data[:chunk])
    start = time.perf_counter()
    for s in range(chunk, data.shape[0], chunk):
        rb.extend(data[s:s + chunk])
    return time.perf_counter() - start


def cognitive_rb(n: int, **kwargs) -> tuple[TensorDictReplayBuffer, CognitiveSampler]:
    sampler = CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5, **kwargs)
    return TensorDictReplayBuffer(storage=LazyTensorStorage(n + 1000), sampler=sampler), sampler


def overlap_and_rank(batch, exact) -> tuple[float, float]:
    got, want = set(batch["index"].tolist()), set(exact["index"].tolist())
    return len(got & want) / len(want), float(batch["rank"].mean())


def bench(n: int, args) -> dict[str, float]:
    k, reps = args.batch, args.repeats
    data = make_data(n, args.seed, args.offset, args.spread)
    # the new transitions written before cold draws
    stream = make_data(reps * 8 + 8, args.seed + 1, args.offset, args.spread)
    cursor = iter(range(stream.shape[0]))
    out: dict[str, float] = {"N": n}

    # extend: interleave the two buffers' fills so that both see the same machine state
    rb_rand = TensorDictReplayBuffer(storage=LazyTensorStorage(n + 1000), sampler=RandomSampler())
    rb_cog, sampler = cognitive_rb(n)
    out["extend_random_s"] = fill(rb_rand, data)
    out["extend_cog_s"] = fill(rb_cog, data)
    start = time.perf_counter()
    rb_cog.sample(k)  # featurises every item written so far
    out["extend_feat_cog_s"] = out["extend_cog_s"] + time.perf_counter() - start
    for _ in range(2):  # refill both rings twice more; keep each one's best
        out["extend_random_s"] = min(out["extend_random_s"], fill(rb_rand, data))
        cog = fill(rb_cog, data)
        start = time.perf_counter()
        rb_cog.sample(k)
        feat = time.perf_counter() - start
        out["extend_cog_s"] = min(out["extend_cog_s"], cog)
        out["extend_feat_cog_s"] = min(out["extend_feat_cog_s"], cog + feat)
    out["state_bytes_per_item"] = sampler.state_bytes() / rb_cog.storage.max_size

    rb_prio = TensorDictReplayBuffer(storage=LazyTensorStorage(n + 1000),
                                     sampler=PrioritizedSampler(n + 1000, alpha=0.6, beta=0.4))
    fill(rb_prio, data)

    # roofline: read the stored features once (the same storage tensors the sampler reads)
    view = rb_cog.storage.get(slice(0, len(rb_cog)))
    parts = [view.get(key).as_subclass(torch.Tensor)
             for key in ("observation", "action", ("next", "observation"), ("next", "reward"))]

    def write_one():
        i = next(cursor)
        rb_cog.extend(stream[i:i + 1])

    def cycle(rb):
        """One runtime-learning step: write the newest transition, draw a batch."""
        i = next(cursor)
        rb.extend(stream[i:i + 1])
        rb.sample(k)

    # The timings are interleaved, one of each per round, so that a slow spell of this noisy
    # machine hits all of them alike; the ratios are medians of per-round ratios.
    timed = {
        "roofline": (lambda: [p.sum() for p in parts], None),
        "cog_cold": (lambda: rb_cog.sample(k), write_one),
        "cog_warm": (lambda: rb_cog.sample(k), None),
        "random": (lambda: rb_rand.sample(k), None),
        "prioritized": (lambda: rb_prio.sample(k), None),
        "cog_cycle": (lambda: cycle(rb_cog), None),
        "prio_cycle": (lambda: cycle(rb_prio), None),
    }
    rounds = {name: [] for name in timed}
    for _ in range(reps):
        for name, (fn, setup) in timed.items():
            rounds[name].append(median_ms(fn, 1, setup=setup))
    for name, values in rounds.items():
        out[f"{name}_ms"] = statistics.median(values)
    out["cold_over_roofline"] = statistics.median(
        c / r for c, r in zip(rounds["cog_cold"], rounds["roofline"], strict=True))
    out["cold_over_prioritized"] = statistics.median(
        c / p for c, p in zip(rounds["cog_cold"], rounds["prioritized"], strict=True))
    out["warm_over_prioritized"] = statistics.median(
        c / p for c, p in zip(rounds["cog_warm"], rounds["prioritized"], strict=True))
    out["cycle_over_prioritized"] = statistics.median(
        c / p for c, p in zip(rounds["cog_cycle"], rounds["prio_cycle"], strict=True))
    rb_cog.sample(k)
    out["cog_candidates"] = float(sampler.last_candidates)

    # options against the exact top-K: the same storage and a copy of the same sampler state
    # (so the same query, ages and families); only the retrieval rule differs
    exact = rb_cog.sample(k)
    options = (("tau0.01", {"temperature": 0.01}), ("tau0.1", {"temperature": 0.1}),
               ("pool16384", {"candidate_pool": 16_384}),
               ("pool131072", {"candidate_pool": 131_072}))
    for name, kwargs in options:
        if kwargs.get("candidate_pool", 0) >= n:
            continue
        option = CognitiveSampler(num_families=10, family_criterion=1.0, decay=0.5, **kwargs)
        option.load_state_dict(sampler.state_dict())
        rb_o = TensorDictReplayBuffer(storage=rb_cog.storage, sampler=option)
        out[f"{name}_ms"] = median_ms(lambda rb_o=rb_o: rb_o.sample(k), reps)
        out[f"{name}_overlap"], out[f"{name}_rank"] = overlap_and_rank(rb_o.sample(k), exact)
    out["exact_rank"] = float(exact["rank"].mean())
    return out


def trajectory(n: int, seed: int, step: float = 0.3, stopped: int = 2400,
               noise: float = 0.03, smooth: bool = False) -> TensorDict:
    """Robot-like data: a drive along a random walk (``step`` per dimension per transition),
    and then ``stopped`` transitions held in one place (``noise`` per dimension around it), as
    a robot held at a gap for a whole trip is. The newest transition's nearest thousands lie
    within ``noise·√72 ≈ 0.36``, while the buffer spreads tens of units wide (the comparison's
    buffers: norms up to 72, the top-192 within 0.3 of the query). Actions and rewards are
    drawn afresh for every transition; ``smooth`` makes them change by about 0.05 a step, as
    a robot's commands and rewards do ("drive" in the table)."""
    g = torch.Generator().manual_seed(seed)
    route = torch.cumsum(step * torch.randn(n - stopped + 1, 36, generator=g), 0)
    held = route[-1] + noise * torch.randn(stopped, 36, generator=g)
    obs = torch.cat([route, held])
    if smooth:
        walk = torch.cumsum(0.05 * torch.randn(n, 4, generator=g), 0)
        action, reward = walk[:, :3].sin(), walk[:, 3:].cos()
    else:
        action, reward = torch.rand(n, 3, generator=g) * 2 - 1, torch.randn(n, 1, generator=g)
    return TensorDict({"observation": obs[:n], "action": action,
                       "next": {"observation": obs[1:n + 1], "reward": reward}}, [n])


def bench_floor(n: int, data: TensorDict, args, label: str) -> dict[str, float]:
    """Draws against the one-read floor on the same storage, interleaved round by round, as in
    runtime learning: the next transition of ``data`` (``n + repeats`` rows) is written before
    each draw, so the query moves. ``draw / floor`` is the median of the per-round ratios;
    ``anchored`` the share of draws answered without reading the features."""
    k, reps = args.batch, args.repeats
    rb, sampler = cognitive_rb(n)
    rb.extend(data[:n - 1])
    rb.sample(k)
    floor, draw, anchored = [], [], 0
    for i in range(reps):
        rb.extend(data[n - 1 + i:n + i])
        view = rb.storage.get(slice(0, len(rb)))
        parts = [view.get(key).as_subclass(torch.Tensor) for key in sampler.instance_keys]
        floor.append(median_ms(lambda parts=parts: [p.sum() for p in parts], 1))
        draw.append(median_ms(lambda: rb.sample(k), 1))
        anchored += sampler.last_pass == "anchored"
    return {"N": n, "data": label, "floor_ms": statistics.median(floor),
            "draw_ms": statistics.median(draw),
            "ratio": statistics.median(d / f for d, f in zip(draw, floor, strict=True)),
            "candidates": float(sampler.last_candidates), "slack": sampler.last_slack,
            "anchored": anchored / reps}


_NEIGHBOUR = ("import torch\ntorch.set_num_threads(1)\na = torch.randn(512, 512)\na @ a\n"
              "print('busy', flush=True)\nwhile True:\n    a @ a\n")


def first_draws(n: int, data: TensorDict, stream: TensorDict, args, draws: int = 5):
    """The first ``draws`` draws after filling a fresh buffer (the first one featurises every
    item and computes the activations in full), one new transition written before each."""
    rb, _ = cognitive_rb(n)
    rb.extend(data)
    out = []
    for i in range(draws):
        out.append(median_ms(lambda: rb.sample(args.batch), 1))
        rb.extend(stream[i:i + 1])
    return out


def bench_busy(n: int, args) -> dict[str, object]:
    """First draws on a quiet machine and with another process busy on one core (a torch
    loop on one thread, as a robot's acting process is), alternated twice; each draw's busy
    time against the same draw's quiet time."""
    data, stream = make_data(n, args.seed), make_data(16, args.seed + 1)
    quiet, busy = [], []
    for _ in range(2):
        quiet.append(first_draws(n, data, stream, args))
        neighbour = subprocess.Popen([sys.executable, "-c", _NEIGHBOUR], stdout=subprocess.PIPE,
                                     text=True)
        try:
            neighbour.stdout.readline()  # it has imported torch and is multiplying
            busy.append(first_draws(n, data, stream, args))
        finally:
            neighbour.kill()
            neighbour.wait()
    q = [min(v) for v in zip(*quiet, strict=True)]
    b = [max(v) for v in zip(*busy, strict=True)]
    return {"quiet_ms": q, "busy_ms": b, "worst_ratio": max(x / y for x, y in zip(b, q,
                                                                                strict=True))}


def main(argv: list[str] | None = None) -> list[dict[str, float]]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.manual_seed(args.seed)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch}, "
          f"median of {args.repeats}, observations {args.offset} + {args.spread}·N(0, 1)")
    rows = [bench(n, args) for n in args.sizes]
    for r in rows:
        print(f"N={int(r['N'])}: extend {r['extend_cog_s']:.3f} s cognitive vs "
              f"{r['extend_random_s']:.3f} s random; + featurisation "
              f"{r['extend_feat_cog_s'] - r['extend_cog_s']:.3f} s")
    print(f"\n{'N':>9} {'roofline':>9} {'cog cold':>9} {'cog warm':>9} {'random':>8} "
          f"{'prio':>8} {'cold/roof':>9} {'cold/prio':>9} {'warm/prio':>9} {'cycle/prio':>10} "
          f"{'ext':>6} {'ext+feat':>8} {'B/item':>6} {'cand':>6}")
    for r in rows:
        print(f"{int(r['N']):>9} {r['roofline_ms']:>7.2f}ms {r['cog_cold_ms']:>7.2f}ms "
              f"{r['cog_warm_ms']:>7.2f}ms {r['random_ms']:>6.2f}ms {r['prioritized_ms']:>6.2f}ms "
              f"{r['cold_over_roofline']:>9.2f} {r['cold_over_prioritized']:>9.2f} "
              f"{r['warm_over_prioritized']:>9.2f} {r['cycle_over_prioritized']:>10.2f} "
              f"{r['extend_cog_s'] / r['extend_random_s']:>6.2f} "
              f"{r['extend_feat_cog_s'] / r['extend_random_s']:>8.2f} "
              f"{r['state_bytes_per_item']:>6.1f} {int(r['cog_candidates']):>6}")
    # the issue-17 table: each row with the figure before the one-pass kernel
    print("\nthe draw against the one-read floor (interleaved; before = the centred pass "
          "with a direct fallback, issue 17)")
    before = {("isotropic", 1_000_000): "130 ms (13x)", ("isotropic", 100_000): "16 ms (16x)",
              ("robot-like", 1_000_000): "28 ms"}
    targets = {"isotropic": 3.0, "robot-like": 1.5}
    for n in args.sizes:
        m = n + args.repeats
        for label, data in (("isotropic", make_data(m, args.seed)),
                            ("robot-like", trajectory(m, args.seed + 2, stopped=2400)),
                            ("drive", trajectory(m, args.seed + 3, stopped=2400, smooth=True))):
            f = bench_floor(n, data, args, label)
            rows[args.sizes.index(n)][label] = f
            print(f"  N={n:>8} {label:>10}: draw {f['draw_ms']:7.2f} ms, floor "
                  f"{f['floor_ms']:6.2f} ms, draw/floor {f['ratio']:5.2f} (target <= "
                  f"{targets.get(label, '-')}; before {before.get((label, n), '-')}); "
                  f"anchored {100 * f['anchored']:.0f}% of draws, last: "
                  f"{int(f['candidates'])} ranked in float64, slack {f['slack']:.1e}")
    if args.busy:
        print(f"\nfirst draws at N={args.busy}, quiet vs another process busy on one core "
              f"(target: never more than 2x quiet; before 3-11 s each), per thread count of "
              f"the draw (the neighbour takes one of the cores the quiet draw had)")
        threads = torch.get_num_threads()
        for count in sorted({1, threads}):
            torch.set_num_threads(count)
            b = bench_busy(args.busy, args)
            rows[0]["busy" if count == threads else f"busy_{count}"] = b
            print(f"  {count} thread(s), quiet ms: " + " ".join(f"{v:7.1f}" for v in b["quiet_ms"]))
            print(f"  {count} thread(s), busy  ms: " + " ".join(f"{v:7.1f}" for v in b["busy_ms"]))
            print(f"  {count} thread(s), worst busy/quiet: {b['worst_ratio']:.2f}")
        torch.set_num_threads(threads)
    print("\noptions vs the exact top-K (overlap = share of the exact top-K retrieved; "
          "mean rank of the batch, exact in brackets)")
    for r in rows:
        for name in ("tau0.01", "tau0.1", "pool16384", "pool131072"):
            if f"{name}_ms" in r:
                print(f"  N={int(r['N']):>8} {name:>11}: {r[f'{name}_ms']:7.2f} ms "
                      f"({r[f'{name}_ms'] / r['cog_warm_ms']:.2f}x exact warm), overlap "
                      f"{r[f'{name}_overlap']:.2f}, mean rank {r[f'{name}_rank']:.4f} "
                      f"[{r['exact_rank']:.4f}]")
    return rows


if __name__ == "__main__":
    main()
