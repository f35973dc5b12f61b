"""The ablation (paper Fig. 6): Random, Cognition and CogRun on the vehicle.

``forest-nav``/``vehicle`` in the ``stones`` world, safety set d_min ≥ 0.55 m, |pitch rate| and
|roll rate| ≤ 1 rad/s; ``seeds`` lives of ``trips`` trips for each of ``random`` (dual buffers,
uniform), ``cognition`` (dual buffers, CognitiveSampler) and ``cogrun`` (cognition + blending).
The figure is the stepwise reward (a trip's return over its steps) per trip, the mean over seeds
with its 95% confidence band, and the Rational-Agent alone as a dashed line.

    cogrun ablate                      # 5 seeds x 60 trips (hours: resumable, --jobs 2)
    cogrun ablate --quick              # 2 seeds x 2 short trips, small networks (a minute)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cogrun.envs.forest.robots import ROBOTS
from cogrun.experiments.common import (
    base_config,
    ci95,
    crossable_seeds,
    lives_of,
    markdown_table,
    read_lives,
    sizes,
)
from cogrun.experiments.runner import Life
from cogrun.runtime.config import RunConfig

NAME = "ablation"
PAPER_CLAIM = ("Fig. 6, stepwise reward (95% CI) over five seeds of 60 episodes: "
               "'Cognition consistently outperforms Random, while Cognition+Blending further "
               "achieves the highest rewards' (the figure gives no numbers).")
METHODS = ["random", "cognition", "cogrun"]
FULL_SIZE = {"seeds": 5, "trips": 60}
QUICK_SIZE = {"seeds": 2, "trips": 2}
WINDOW = 10  # the last trips over which the ordering is read
GOAL_WEIGHT = ROBOTS["vehicle"].reward_weights["goaldistance"]  # ξ₃ of the paper's vehicle


def base(quick: bool = False) -> RunConfig:
    """Every life's config before its method: the vehicle in ``stones``, twist commands."""
    env = {"name": "forest-nav", "robot": "vehicle", "world": "stones",
           "action_mode": "twist", "perception": "rangefinder"}
    if quick:
        env["max_steps"] = 60
    return base_config(quick, env=env)


def lives(quick: bool = False, seeds: int | None = None, trips: int | None = None) -> list[Life]:
    seeds, trips = sizes(QUICK_SIZE if quick else FULL_SIZE, seeds, trips)
    return lives_of(METHODS, base(quick), crossable_seeds(seeds, "vehicle", ["stones"]), trips)


def stepwise(row: dict[str, Any]) -> float:
    """A trip's stepwise reward: its return over its steps."""
    return float(row["return"]) / max(float(row["steps"]), 1.0)


def goal_share(row: dict[str, Any], weight: float) -> float:
    """The goal-reaching term's part of a trip's stepwise reward: ``ξ₃ · mean(R_gr) / stepwise``
    with ``R_gr = −‖p − p_goal‖²`` (paper eq. 17) and ``weight`` its ξ₃.

    Examples:
        >>> goal_share({"return": -300.0, "steps": 100, "mean_goaldistance": -294.0}, 0.01)
        0.98
    """
    total = stepwise(row)
    return weight * float(row["mean_goaldistance"]) / total if total else float("nan")


def speed_and_score(rows: list[dict[str, Any]]) -> tuple[float, float, int]:
    """Spearman's rank correlation of the time to goal with the stepwise reward over the trips
    in ``rows`` that reached the goal: ``(rho, two-sided p-value, trips)``; NaNs under 3 trips or
    when either is the same in every trip (no ranking).
    A positive rho says the slower trips score higher on the paper's metric.

    Examples:
        >>> rows = [{"return": -300.0 + k, "steps": 100, "time_to_goal": 20.0 + k}
        ...         for k in range(5)] + [{"return": 0.0, "steps": 1, "time_to_goal": None}]
        >>> rho, p, n = speed_and_score(rows)
        >>> round(rho, 6), n
        (1.0, 5)
    """
    from scipy.stats import spearmanr

    goal = [(float(x["time_to_goal"]), stepwise(x)) for x in rows
            if x["time_to_goal"] is not None]
    if len(goal) < 3 or len({t for t, _ in goal}) < 2 or len({s for _, s in goal}) < 2:
        return math.nan, math.nan, len(goal)
    result = spearmanr([t for t, _ in goal], [s for _, s in goal])
    return float(result.statistic), float(result.pvalue), len(goal)


def paired_differences(last: dict[str, dict[str, float]]) -> str:
    """The paper's two orderings read as paired differences: for cogrun − cognition and
    cognition − random, the mean over the seeds both have (the same forest) of the difference
    of their last-window stepwise rewards ``last[method][seed]``, with the 95% t-interval of
    that mean. An interval wholly above 0 is the ordering beyond the paired band. The seeds
    being shared forests, this is the sharper test of the same claim; the figure's bands (one
    per method) are :func:`ordering`'s.

    Examples:
        >>> last = {"random": {"seed0": -3.0, "seed1": -2.0, "seed2": -4.0},
        ...         "cognition": {"seed0": -2.9, "seed1": -1.8, "seed2": -3.8},
        ...         "cogrun": {"seed0": -3.0}}
        >>> paired_differences(last)
        'cognition − random: +0.167 ± 0.143 over 3 seeds, above 0 beyond the band'
    """
    parts = []
    for hi, lo, mean, half, n in _paired(last):
        verdict = ("above 0 beyond the band" if mean - half > 0 else
                   "below 0 beyond the band" if mean + half < 0 else
                   "above 0 within the band" if mean > 0 else "below 0 within the band")
        parts.append(f"{hi} − {lo}: {mean:+.3f} ± {half:.3f} over {n} seeds, {verdict}")
    return "; ".join(parts)


STEPS = (("cogrun", "cognition"), ("cognition", "random"))  # the paper's ordering, step by step


def _paired(last: dict[str, dict[str, float]]) -> list[tuple[str, str, float, float, int]]:
    """``(hi, lo, mean, half-width, seeds)`` of each step's paired difference (two seeds or
    more in common)."""
    steps = []
    for hi, lo in STEPS:
        seeds = sorted(set(last.get(hi, {})) & set(last.get(lo, {})))
        if len(seeds) >= 2:
            steps.append((hi, lo, *ci95([last[hi][k] - last[lo][k] for k in seeds]),
                          len(seeds)))
    return steps


def ordering(bands: dict[str, tuple[float, float]]) -> str:
    """The paper's ordering read off the last-window bands ``{method: (mean, half-width)}``:
    for cogrun > cognition and cognition > random, whether the first's band lies wholly above
    the second's ("beyond the bands"), the means are in that order with the bands overlapping
    ("within the bands"), or the order is reversed. A half-width of NaN (one seed, no
    interval) reads the means alone, and says so ("no band yet").

    Examples:
        >>> text = ordering({"random": (-3.0, 0.1), "cognition": (-2.5, 0.1),
        ...                  "cogrun": (-2.4, 0.2)})
        >>> for part in text.split("; "):
        ...     print(part)
        cogrun > cognition: within the bands (-2.400 ± 0.200 vs -2.500 ± 0.100)
        cognition > random: beyond the bands (-2.500 ± 0.100 vs -3.000 ± 0.100)
        >>> ordering({"cognition": (-2.9, math.nan), "random": (-2.8, math.nan)})
        'cognition > random: reversed, no band yet (-2.900 vs -2.800)'
    """
    parts = []
    for hi, lo in STEPS:
        if hi not in bands or lo not in bands:
            continue
        (m1, h1), (m2, h2) = bands[hi], bands[lo]
        if not (np.isfinite(m1) and np.isfinite(m2)):
            continue
        if not (np.isfinite(h1) and np.isfinite(h2)):  # a method with one seed: no band
            verdict = "in that order, no band yet" if m1 > m2 else "reversed, no band yet"
            parts.append(f"{hi} > {lo}: {verdict} ({m1:.3f} vs {m2:.3f})")
            continue
        if m1 - h1 > m2 + h2:
            verdict = "beyond the bands"
        elif m1 > m2:
            verdict = "within the bands"
        else:
            verdict = "reversed"
        parts.append(f"{hi} > {lo}: {verdict} ({m1:.3f} ± {h1:.3f} vs {m2:.3f} ± {h2:.3f})")
    return "; ".join(parts)


def _lives(out: Path) -> tuple[dict[str, list[dict[str, Any]]], set[str]]:
    """Each method's lives in ``out`` (:func:`read_lives`), and the seeds the last-window
    columns read: the last-window band compares methods on the same forests, so the seeds
    every method with a finished life has finished."""
    data = {m: read_lives(out / m) for m in METHODS}
    finished = [{r["seed"] for r in data[m] if r["done"]} for m in METHODS]
    return data, set.intersection(*[f for f in finished if f]) if any(finished) else set()


def last_score(rows: list[dict[str, Any]]) -> float:
    """A life's mean stepwise reward over its last :data:`WINDOW` trips (what the paper's
    ordering is read on)."""
    return float(np.mean([stepwise(x) for x in rows[-WINDOW:]]))


def last_window(out: Path) -> dict[str, dict[str, float]]:
    """``{method: {seed: last_score}}`` over the finished lives of the seeds every method has
    finished: the values behind the report's last-window bands and its paired differences."""
    data, paired = _lives(out)
    return {m: {r["seed"]: last_score(r["rows"]) for r in data[m]
                if r["done"] and r["seed"] in paired and r["rows"]} for m in METHODS}


def verdict(last: dict[str, dict[str, float]]) -> tuple[bool, str]:
    """Whether the paper's ordering (cogrun > cognition > random) holds beyond the bands over
    ``last`` (:func:`last_window`): both of its steps beyond the per-method bands
    (:func:`ordering`) or both above 0 beyond the paired band (:func:`paired_differences`);
    and the two readings, as text.

    Examples:
        >>> last = {"random": {"seed0": -3.0, "seed1": -3.1}, "cognition": {"seed0": -2.5,
        ...         "seed1": -2.6}, "cogrun": {"seed0": -2.0, "seed1": -2.1}}
        >>> verdict(last)[0]
        True
        >>> last["cogrun"] = {"seed0": -2.8, "seed1": -2.2}
        >>> verdict(last)[0]
        False
    """
    bands = {m: ci95(list(v.values())) for m, v in last.items() if len(v) > 1}
    by_bands = all(hi in bands and lo in bands and bands[hi][0] - bands[hi][1]
                   > bands[lo][0] + bands[lo][1] for hi, lo in STEPS)
    paired = _paired(last)
    by_pairs = len(paired) == len(STEPS) and all(mean - half > 0
                                                 for _, _, mean, half, _ in paired)
    text = [t for t in (ordering(bands), paired_differences(last)) if t]
    if len(text) == 2:
        text[1] = f"paired by forest: {text[1]}"
    return by_bands or by_pairs, "; ".join(text)


def report(out: Path) -> str:
    """``ablation.png`` and the markdown of the table (from the life folders in ``out``)."""
    data, paired = _lives(out)
    table, curves, refs, bands, trips_read, last_by_seed = [], {}, [], {}, {}, {}
    for method in METHODS:
        runs = [r for r in data[method] if r["rows"]]
        refs += [stepwise(r["reference"]) for r in runs if r["reference"]]
        n_trips = max((len(r["rows"]) for r in runs), default=0)
        curve = []
        for i in range(n_trips):
            values = [stepwise(r["rows"][i]) for r in runs if len(r["rows"]) > i]
            curve.append((*ci95(values), len(values)))
        curves[method] = curve
        rows = [row for r in runs for row in r["rows"]]
        # the last trips of finished lives only (a life under way has not reached them), of
        # the seeds every method has finished
        ended = [r for r in runs if r["done"] and r["seed"] in paired]
        trips_read[method] = [x for r in ended for x in r["rows"]]
        last = [last_score(r["rows"]) for r in ended]
        last_by_seed[method] = {r["seed"]: v for r, v in zip(ended, last, strict=True)}
        ttg = [float(x["time_to_goal"]) for r in ended for x in r["rows"][-WINDOW:]
               if x["time_to_goal"] is not None]
        shares = [goal_share(x, GOAL_WEIGHT) for r in ended for x in r["rows"][-WINDOW:]]
        mean, half = ci95(last)
        if ended:
            bands[method] = (mean, half if len(ended) > 1 else math.nan)  # one seed: no band
        table.append([method, f"{sum(r['done'] for r in runs)}/{len(data[method])}", len(rows),
                      int(sum(x["collisions"] for x in rows)),
                      int(sum(x["loss_of_balance"] for x in rows)),
                      f"{int(sum(x['goal_reached'] for x in rows))}/{len(rows)}",
                      f"{100 * np.mean([x['rational_fraction'] for x in rows]):.1f}%"
                      if rows else None,
                      float(np.mean(ttg)) if ttg else None,
                      f"{100 * np.nanmean(shares):.0f}%" if np.isfinite(shares).any()
                      else None,
                      (f"{mean:.3f} ± {half:.3f}" if len(ended) > 1 else
                       f"{mean:.3f} (one seed)") if ended else None])
    _plot(out / "ablation.png", curves, float(np.mean(refs)) if refs else None)
    md = markdown_table(["method", "lives done", "trips", "collisions", "losses of balance",
                         "goals", "rational", f"time to goal, last {WINDOW} (s)",
                         f"goal-reaching term's share of the stepwise reward, last {WINDOW}",
                         f"stepwise reward, last {WINDOW} (95% CI)"], table)
    ref_ttg = [r["reference"]["time_to_goal"] for m in METHODS for r in data[m]
               if r["reference"] and r["reference"]["time_to_goal"] is not None]
    if ref_ttg:
        md += (f"\n\nThe Rational-Agent alone (the same worlds): time to goal "
               f"{np.mean(ref_ttg):.1f} s, stepwise reward {np.mean(refs):.3f}.")
    order = ordering(bands)
    if order:
        md += f"\n\nThe paper's ordering over the last {WINDOW} trips: {order}."
    paired_text = paired_differences(last_by_seed)
    if paired_text:
        md += (f"\n\nThe same, paired by forest (the mean over seeds of each seed's difference, "
               f"95% CI): {paired_text}.")
    rho, p, n = speed_and_score([x for rows in trips_read.values() for x in rows])
    if math.isfinite(rho):  # 3 goal trips or more, not all tied
        per = {m: speed_and_score(trips_read[m]) for m in METHODS}
        each = ", ".join(f"{m} {v[0]:+.2f}" for m, v in per.items() if math.isfinite(v[0]))
        md += (f"\n\nTime to goal against the stepwise reward, over the {n} goal trips of "
               f"the lives the last-{WINDOW} columns read (every trip of them): Spearman's "
               f"rho {rho:+.2f} (p = {p:.1g}); "
               f"per method: {each}. A positive rho: the slower trip scores higher.")
    if any(not (r["done"] and r["seed"] in paired) for m in METHODS for r in data[m]
           if r["rows"]):
        seeds = ", ".join(sorted(paired, key=lambda name: int(name.removeprefix("seed"))))
        md += (f"\n\nThe last-{WINDOW} columns read the seeds every method has finished "
               f"({seeds or 'none yet'}); the other columns count every trip stored, lives "
               f"under way included.")
    return md


def _plot(path: Path, curves: dict[str, list], reference: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for method, curve in curves.items():
        if not curve:
            continue
        x = np.arange(1, len(curve) + 1)
        mean = np.array([c[0] for c in curve])
        half = np.array([c[1] for c in curve])
        ax.plot(x, mean, label=method)
        ax.fill_between(x, mean - half, mean + half, alpha=0.25)
    if reference is not None:
        ax.axhline(reference, color="k", ls="--", lw=1, label="Rational-Agent alone")
    ax.set_xlabel("trip")
    ax.set_ylabel("stepwise reward (return / steps)")
    ax.set_title("Ablation: mean over seeds, 95% confidence band")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
