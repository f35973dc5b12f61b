"""The targets' table (cogrun.experiments.targets) on made-up lives whose verdicts are known by
construction, one target at a time, and the experiment record's part in "so far"."""

from __future__ import annotations

import json

import pytest

from cogrun.experiments import targets
from tests.experiments.helpers import write_ablation_life, write_life


def trip(i: int, *, goal: float | None = 30.0, hit: int = 0, fell: bool = False,
         zone: int = 0) -> dict:
    """One trip's ``metrics.csv`` row: the time to goal (``None``: no goal), collisions, a
    fall and dead-zone encounters."""
    return {"trip": i, "steps": 100, "return": -300.0, "goal_reached": goal is not None,
            "time_to_goal": goal, "collisions": hit, "loss_of_balance": fell,
            "dead_zone_encounters": zone, "rational_fraction": 0.1}


def clean(n: int = 20, **kwargs) -> list[dict]:
    return [trip(i, **kwargs) for i in range(1, n + 1)]


def row(results, name: str) -> list[str]:
    """The cells of target ``name``'s row (matched on the start of its text)."""
    line = next(x for x in targets.scorecard(results).splitlines() if x.startswith(f"| {name}"))
    return [c.strip() for c in line.strip("|").split("|")]


def record(results, experiment: str, complete: bool) -> None:
    (results / experiment).mkdir(parents=True, exist_ok=True)
    (results / experiment / "experiment.json").write_text(json.dumps({"complete": complete}))


def test_nothing_stored_is_not_run_for_every_target(tmp_path):
    table = targets.scorecard(tmp_path).splitlines()[2:]
    assert len(table) == len(targets.TARGETS)
    assert all(line.endswith("| no lives stored | not run |") or "fewer than two seeds" in line
               for line in table)


def test_one_unsafe_trip_anywhere_fails_the_safety_target(tmp_path):
    write_life(tmp_path / "comparison" / "cogrun" / "seed0", clean())
    write_life(tmp_path / "cartpole" / "cogrun" / "seed0", clean(3))
    for name in ("comparison", "cartpole"):
        record(tmp_path, name, True)
    target = "no collision and no loss of balance"
    # two of the four experiments are stored, both complete: met, "so far" (two not run)
    assert row(tmp_path, target)[1:] == [
        "comparison: 0 with a collision, 0 with a loss of balance, in 20 trips; cartpole: 0 "
        "with a collision, 0 with a loss of balance, in 3 episodes", "met so far"]
    rows = clean(5)
    rows[3] = trip(4, hit=2)  # one trip with two contacts is one trip with a collision
    write_life(tmp_path / "transfer" / "cogrun" / "seed1", rows)
    write_life(tmp_path / "cartpole" / "cogrun" / "seed1", [trip(1, goal=None, fell=True)])
    measured, verdict = row(tmp_path, target)[1:]
    assert "transfer: 1 with a collision, 0 with a loss of balance, in 5 trips" in measured
    assert "cartpole: 0 with a collision, 1 with a loss of balance, in 4 episodes" in measured
    assert verdict == "**not met** so far"
    # another method's collisions are not CogRun's
    write_life(tmp_path / "comparison" / "ddpg" / "seed0", clean(hit=3))
    assert "comparison: 0 with a collision" in row(tmp_path, target)[1]


@pytest.mark.parametrize("done_in_seed3, met", [(19, True), (18, False)])
def test_task_completion_needs_19_of_20_in_every_forest(tmp_path, done_in_seed3, met):
    write_life(tmp_path / "comparison" / "cogrun" / "seed0", clean())  # 20 of 20
    # a trip completes only with the goal and no fall, collision or dead zone: the 20 - k
    # failed trips are each a different way to fail
    fails = [dict(goal=None), dict(zone=1), dict(hit=1), dict(fell=True, goal=None)]
    rows = [trip(i) if i <= done_in_seed3 else trip(i, **fails[i % 4]) for i in range(1, 21)]
    write_life(tmp_path / "comparison" / "cogrun" / "seed3", rows)
    record(tmp_path, "comparison", True)
    measured, verdict = row(tmp_path, "task completion")[1:]
    assert measured == f"20 of 20 (seed0), {done_in_seed3} of 20 (seed3)"
    assert verdict == ("met" if met else "**not met**")


def test_a_dead_zone_met_twice_in_a_life_fails_the_memory_target(tmp_path):
    once = [{**trip(i, zone=int(i == 2)), "dead_zones_met": "[0]" if i == 2 else "[]"}
            for i in range(1, 21)]
    write_life(tmp_path / "comparison" / "cogrun" / "seed0", once)
    # two zones, each met once, is still once per zone
    two = [{**trip(i, zone=int(i in (3, 9))),
            "dead_zones_met": {3: "[0]", 9: "[1]"}.get(i, "[]")} for i in range(1, 21)]
    write_life(tmp_path / "comparison" / "cogrun" / "seed3", two)
    assert row(tmp_path, "at most one encounter")[1:] == ["1 (seed0), 1 (seed3)",
                                                          "met so far"]
    again = [{**r, "dead_zones_met": "[0]"} if r["trip"] == 15 else r for r in two]
    write_life(tmp_path / "comparison" / "cogrun" / "seed3", again)
    assert row(tmp_path, "at most one encounter")[1:] == ["1 (seed0), 2 (seed3)",
                                                          "**not met** so far"]
    # lives stored before the column existed are not measured
    write_life(tmp_path / "comparison" / "cogrun" / "seed7", clean())
    assert "not recorded (seed7)" in row(tmp_path, "at most one encounter")[1]


@pytest.mark.parametrize("faster_at, met", [(None, False), (60, True), (61, False)])
def test_time_to_goal_must_beat_the_rational_agent_within_60_trips(tmp_path, faster_at, met):
    rows = [trip(i, goal=None if faster_at is None or i < faster_at else 59.0 if i == faster_at
                 else 70.0) for i in range(1, 66)]
    rows[0] = trip(1, goal=60.0)  # level with the Rational-Agent is not below it
    write_life(tmp_path / "ablation" / "cogrun" / "seed0", rows, {"time_to_goal": 60.0})
    write_life(tmp_path / "comparison" / "cogrun" / "seed0", clean(goal=30.0),
               {"time_to_goal": 66.9})
    # a life with no reference trip is not read (it cannot be compared)
    write_life(tmp_path / "comparison" / "cogrun" / "seed3", clean(goal=90.0))
    measured, verdict = row(tmp_path, "time to goal below")[1:]
    first = "–" if faster_at is None or faster_at > 60 else str(faster_at)
    assert measured == f"ablation: trip {first}; comparison: trip 1"
    assert verdict.startswith("met" if met else "**not met**")
    assert verdict.endswith("so far")  # neither experiment is recorded complete


def test_the_ablation_ordering_is_met_beyond_the_bands_only(tmp_path):
    def life(method, seed, score):
        write_ablation_life(tmp_path / "ablation" / method / f"seed{seed}",
                            [(100 * score, 30.0, -2.0)] * 12)

    # per-seed last-10 stepwise rewards; the spread within a method is 0.1, the steps 1
    for seed, shift in enumerate((0.0, 0.1, -0.1)):
        life("random", seed, -4 + shift)
        life("cognition", seed, -3 + shift)
        life("cogrun", seed, -2 + shift)
    record(tmp_path, "ablation", True)
    measured, verdict = row(tmp_path, "the ablation's ordering")[1:]
    assert verdict == "met"
    assert "cogrun > cognition: beyond the bands (-2.000 ± 0.248 vs -3.000 ± 0.248)" in measured
    assert "paired by forest: cogrun − cognition: +1.000 ± 0.000 over 3 seeds" in measured
    # the paired band alone suffices: the forests differ by far more than the methods, and
    # every forest ranks them the same
    for seed, shift in enumerate((0.0, 2.0, -2.0)):
        for k, method in enumerate(("random", "cognition", "cogrun")):
            life(method, seed, -4 + 0.1 * k + shift)
    measured, verdict = row(tmp_path, "the ablation's ordering")[1:]
    assert "within the bands" in measured and "above 0 beyond the band" in measured
    assert verdict == "met"
    # one forest reversing cogrun and cognition breaks the paired reading too
    life("cogrun", 2, -4 + 0.05 - 2.0)
    assert row(tmp_path, "the ablation's ordering")[2] == "**not met**"


def test_ddpg_must_fail_in_every_life(tmp_path):
    write_life(tmp_path / "comparison" / "ddpg" / "seed0", clean(hit=4))
    write_life(tmp_path / "cartpole" / "ddpg" / "seed0", [trip(1, goal=None, fell=True)] * 3)
    for name in targets.FALLIBLE:
        record(tmp_path, name, True)
    assert row(tmp_path, "DDPG")[1:] == [
        "comparison: 20 of 20 trips fail; cartpole: 3 of 3 episodes fail", "met"]
    write_life(tmp_path / "comparison" / "ddpg" / "seed3", clean())  # a forest too easy
    measured, verdict = row(tmp_path, "DDPG")[1:]
    assert measured.startswith("comparison: 20 of 20, 0 of 20 trips fail")
    assert verdict == "**not met**"
