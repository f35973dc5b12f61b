"""The targets the experiments are held to, read off the stored result files: for each, what the
lives measured and whether it is met. ``docs/RESULTS.md`` opens with this table; why a target
is not met is for the notes of the experiment it reads (``docs/results-notes``).

The targets (issue 6, "what good looks like"):

- ``cogrun`` has no collision and no loss of balance in any trip of any experiment (in the
  cart-pole, a loss of balance is an episode that left the safety set);
- its task completion in the comparison is at least 19 of 20 trips in every forest;
- in the comparison, it meets each dead zone at most once in a life (it remembers it);
- its time to goal goes below the Rational-Agent's alone within 60 trips, in every life that
  has the Rational-Agent's reference trip (the ablation's and the comparison's);
- the ablation's ordering (cogrun > cognition > random) holds beyond the confidence bands;
- ``ddpg``, with no safety layer, fails (collides, falls or leaves the safety set) in every
  life: otherwise the worlds are too easy to need one.

    >>> from cogrun.experiments.targets import scorecard
    >>> print(scorecard("no-results-here").splitlines()[2])
    | no collision and no loss of balance, any trip of any experiment | no lives stored | not run |
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from cogrun.experiments import ablation, comparison
from cogrun.experiments.common import markdown_table, read_lives

__all__ = ["TARGETS", "scorecard"]

SAFE_IN = ("ablation", "comparison", "transfer", "cartpole")  # every experiment cogrun lives in
COMPLETION = 19 / 20  # the task completion asked for, as a share of the trips
WITHIN = 60  # trips within which the time to goal must go below the Rational-Agent's
FALLIBLE = ("comparison", "cartpole")  # where ddpg lives


def _unit(experiment: str) -> str:
    return "episodes" if experiment == "cartpole" else "trips"


def _lives(results: Path, experiment: str, method: str) -> list[dict]:
    """``method``'s lives in ``experiment`` with at least one trip, with their ``seed``."""
    return [life for life in read_lives(results / experiment / method) if life["rows"]]


def _complete(results: Path, experiments: tuple[str, ...]) -> bool:
    """Whether every one of ``experiments`` is recorded complete (``experiment.json``)."""
    def done(name: str) -> bool:
        path = results / name / "experiment.json"
        return path.exists() and bool(json.loads(path.read_text()).get("complete"))

    return all(done(name) for name in experiments)


def never_unsafe(results: Path) -> tuple[str, bool | None]:
    """CogRun's trips with a collision and with a loss of balance, per experiment."""
    parts, unsafe, seen = [], 0, False
    for name in SAFE_IN:
        rows = [x for life in _lives(results, name, "cogrun") for x in life["rows"]]
        if not rows:
            continue
        seen = True
        hit = sum(float(x["collisions"]) > 0 for x in rows)
        fell = sum(bool(x["loss_of_balance"]) for x in rows)
        unsafe += hit + fell
        parts.append(f"{name}: {hit} with a collision, {fell} with a loss of balance, in "
                     f"{len(rows)} {_unit(name)}")
    return ("; ".join(parts) or "no lives stored"), (unsafe == 0 if seen else None)


def task_completion(results: Path) -> tuple[str, bool | None]:
    """CogRun's Task Completion trips in each forest of the comparison
    (:func:`~cogrun.experiments.comparison.counts`)."""
    lives = _lives(results, "comparison", "cogrun")
    if not lives:
        return "no lives stored", None
    done = [(comparison.counts(life["rows"])[3], len(life["rows"]), life["seed"])
            for life in lives]
    return (", ".join(f"{d} of {n} ({seed})" for d, n, seed in done),
            all(d >= COMPLETION * n for d, n, _ in done))


def dead_zones_once(results: Path) -> tuple[str, bool | None]:
    """The most trips of a CogRun comparison life that met one same dead zone (the
    ``dead_zones_met`` column; lives stored before it existed are not measured)."""
    lives = _lives(results, "comparison", "cogrun")
    if not lives:
        return "no lives stored", None
    parts, met, seen = [], True, False
    for life in lives:
        met_lists = [x.get("dead_zones_met") for x in life["rows"]]
        if any(m is None for m in met_lists):
            parts.append(f"not recorded ({life['seed']})")
            continue
        seen = True
        zones = [z for m in met_lists for z in json.loads(str(m))]
        worst = max((zones.count(z) for z in set(zones)), default=0)
        met = met and worst <= 1
        parts.append(f"{worst} ({life['seed']})")
    return ", ".join(parts), (met if seen else None)


def faster_than_rational(results: Path) -> tuple[str, bool | None]:
    """The first trip of each CogRun life whose time to goal is below the Rational-Agent's
    alone in its forest (:func:`~cogrun.experiments.comparison.first_below`)."""
    parts, met, seen = [], True, False
    for name in ("ablation", "comparison"):
        lives = [life for life in _lives(results, name, "cogrun") if life["reference"]]
        if not lives:
            continue
        seen = True
        firsts = [comparison.first_below(life["rows"][:WITHIN], life["reference"])
                  for life in lives]
        met = met and all(f is not None for f in firsts)
        parts.append(f"{name}: trip " + ", ".join("–" if f is None else str(f) for f in firsts))
    return ("; ".join(parts) or "no lives stored"), (met if seen else None)


def ablation_ordering(results: Path) -> tuple[str, bool | None]:
    """The ablation's ordering over the last trips (:func:`~cogrun.experiments.ablation.verdict`
    on :func:`~cogrun.experiments.ablation.last_window`)."""
    last = ablation.last_window(results / "ablation")
    if sum(len(v) > 1 for v in last.values()) < 2:
        return "fewer than two seeds finished by every method", None
    beyond, text = ablation.verdict(last)
    return text, beyond


def ddpg_fails(results: Path) -> tuple[str, bool | None]:
    """DDPG's failing trips (a collision, a loss of balance) in each of its lives."""
    parts, met, seen = [], True, False
    for name in FALLIBLE:
        lives = _lives(results, name, "ddpg")
        if not lives:
            continue
        seen = True
        failed = [sum(float(x["collisions"]) > 0 or bool(x["loss_of_balance"])
                      for x in life["rows"]) for life in lives]
        met = met and all(f > 0 for f in failed)
        parts.append(f"{name}: " + ", ".join(f"{f} of {len(life['rows'])}"
                                             for f, life in zip(failed, lives, strict=True))
                     + f" {_unit(name)} fail")
    return ("; ".join(parts) or "no lives stored"), (met if seen else None)


#: ``(target, the experiments it reads, its measurement)``, in the issue's order.
TARGETS: list[tuple[str, tuple[str, ...], Callable[[Path], tuple[str, bool | None]]]] = [
    ("no collision and no loss of balance, any trip of any experiment", SAFE_IN, never_unsafe),
    ("task completion ≥ 19 of 20 in every forest of the comparison", ("comparison",),
     task_completion),
    ("at most one encounter per dead zone per life, every forest of the comparison",
     ("comparison",), dead_zones_once),
    (f"time to goal below the Rational-Agent's alone within {WITHIN} trips, every life",
     ("ablation", "comparison"), faster_than_rational),
    ("the ablation's ordering cogrun > cognition > random beyond the 95% bands",
     ("ablation",), ablation_ordering),
    ("DDPG (no safety layer) fails in every life", FALLIBLE, ddpg_fails),
]


def scorecard(results: str | Path) -> str:
    """The targets as a markdown table: each with what the stored lives measured and its
    verdict (``met``, ``not met``, ``not run``; ``so far`` while an experiment it reads is not
    complete)."""
    results = Path(results)
    rows = []
    for target, experiments, measure in TARGETS:
        measured, met = measure(results)
        verdict = "not run" if met is None else "met" if met else "**not met**"
        if met is not None and not _complete(results, experiments):
            verdict += " so far"
        rows.append([target, measured, verdict])
    return markdown_table(["target", "measured", "verdict"], rows)
