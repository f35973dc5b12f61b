"""The experiments at their --quick size: every life's result files, tables that agree with an
independent recount of the stored trips, the figure, resumability, parallel lives equal to
serial ones, and docs/RESULTS.md generated from the stored results."""

from __future__ import annotations

import csv
import json
import math
import re

import numpy as np
import pytest
import torch
from scipy.stats import t as student

from cogrun.experiments import EXPERIMENTS, Life, run_experiment, run_lives
from cogrun.experiments.results import write_results
from cogrun.experiments.targets import scorecard
from cogrun.runtime import RunConfig
from cogrun.runtime.presets import PRESETS
from tests.experiments.helpers import write_ablation_life, write_life

TIMINGS = {"wall_seconds", "control_hz", "step_ms_p99", "deadline_misses", "updates_per_s"}


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """Every experiment run once at its --quick size."""
    root = tmp_path_factory.mktemp("results")
    reports = {name: run_experiment(name, root / name, quick=True, log=None)
               for name in EXPERIMENTS}
    return root, reports


def metrics(folder):
    with (folder / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_every_life_is_stored_with_its_methods_config(quick, name):
    root, _ = quick
    module = EXPERIMENTS[name]
    size = module.QUICK_SIZE
    folders = sorted((root / name).glob("*/seed*"))
    assert len(folders) == len(module.METHODS) * size["seeds"]
    for folder in folders:
        method = folder.parent.name
        summary = json.loads((folder / "summary.json").read_text())
        trips = size["trips"] * (3 if name == "transfer" else 1)
        assert summary["trips"] == trips and len(metrics(folder)) == trips
        cfg = RunConfig.load(folder / "config.yaml")
        wanted = PRESETS[method]
        assert cfg.coordinator.trigger == wanted["coordinator"]["trigger"]
        assert cfg.replay.sampler == wanted["replay"]["sampler"]
        assert cfg.agent.blend == wanted["agent"]["blend"]
        assert cfg.seed == int(folder.name.removeprefix("seed"))
    record = json.loads((root / name / "experiment.json").read_text())
    assert record["complete"] and record["sizes"]["quick"] and record["machine"]["cpus"]
    assert (root / name / "report.md").read_text().strip() == quick[1][name].strip()


def test_comparison_table_is_the_recount_of_the_stored_trips(quick):
    root, reports = quick
    for method in EXPERIMENTS["comparison"].METHODS:
        rows = metrics(root / "comparison" / method / "seed0")
        fell = sum(r["loss_of_balance"] == "True" for r in rows)
        hit = sum(int(r["collisions"]) > 0 for r in rows)
        zone = sum(int(r["dead_zone_encounters"]) > 0 for r in rows)
        done = sum(r["goal_reached"] == "True" and r["loss_of_balance"] == "False"
                   and int(r["collisions"]) == 0 and int(r["dead_zone_encounters"]) == 0
                   for r in rows)
        line = next(x for x in reports["comparison"].splitlines()
                    if x.startswith(f"| {method} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[3:7] == [f"{v:.1f} ({v})" for v in (fell, hit, zone, done)]
        # every method on the same safety set: the paper's with the rate rows
        cfg = RunConfig.load(root / "comparison" / method / "seed0" / "config.yaml")
        assert cfg.env.safety_bounds == EXPERIMENTS["comparison"].TILT_RATES


def test_comparison_time_to_goal_table_is_the_recount_of_the_stored_trips(quick):
    root, reports = quick
    module = EXPERIMENTS["comparison"]
    for method in module.METHODS:
        folder = root / "comparison" / method / "seed0"
        rows = metrics(folder)
        reference = json.loads((folder / "reference.json").read_text())
        goals = [r for r in rows if r["goal_reached"] == "True"]
        clear = [float(r["time_to_goal"]) for r in goals if int(r["dead_zone_encounters"]) == 0]
        line = next(x for x in reports["comparison"].splitlines()
                    if x.startswith(f"| {method} |") and f"{len(goals)}/{len(rows)}" in x)
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1] == f"{len(goals)}/{len(rows)}"
        assert cells[2] == (f"{np.mean([float(r['time_to_goal']) for r in goals]):.2f}"
                            if goals else "–")
        assert cells[3] == (f"{np.mean(clear):.2f}" if clear else "–")
        alone = reference["time_to_goal"]
        first = next((i for i, r in enumerate(rows, 1) if r["goal_reached"] == "True"
                      and alone is not None and float(r["time_to_goal"]) < alone), None)
        assert cells[4] == ("–" if first is None else str(first))
    # first_below on a made-up life: the first goal trip under the Rational-Agent's time
    trips = [{"goal_reached": False, "time_to_goal": None},
             {"goal_reached": True, "time_to_goal": 70.0},
             {"goal_reached": True, "time_to_goal": 50.0}]
    assert module.first_below(trips, {"time_to_goal": 60.0}) == 3
    assert module.first_below(trips, {"time_to_goal": 40.0}) is None
    assert module.first_below(trips, {"time_to_goal": None}) is None


def test_comparison_time_to_goal_table_on_made_up_lives(tmp_path):
    """Goal trips with and without a dead zone, two seeds, a Rational-Agent time each."""
    module = EXPERIMENTS["comparison"]
    lives = {0: ([(True, 80.0, 1, 0.5), (True, 50.0, 0, 0.3), (False, None, 0, 0.1)], 60.0),
             1: ([(True, 30.0, 0, 0.2), (True, 40.0, 2, 0.4)], 35.0)}
    for seed, (trips, alone) in lives.items():
        rows = [{"trip": i, "goal_reached": goal, "time_to_goal": t,
                 "dead_zone_encounters": dz, "rational_fraction": rational}
                for i, (goal, t, dz, rational) in enumerate(trips, 1)]
        write_life(tmp_path / "cogrun" / f"seed{seed}", rows,
                   {"time_to_goal": alone, "dead_zone_encounters": seed}, finished=False)
    md = module.speed_table(tmp_path)
    line = next(x for x in md.splitlines() if x.startswith("| cogrun |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    # goals 80, 50, 30, 40 (mean 50); without a dead zone 50, 30 (mean 40); the first trip
    # under 60 s in seed 0 is trip 2, under 35 s in seed 1 trip 1; rational: mean of 5 trips
    assert cells == ["cogrun", "4/5", "50.00", "40.00", "2, 1", "30.0%"]
    assert "time to goal 60.0 s, 35.0 s; dead-zone encounters 0, 1" in md


def test_ablation_band_is_the_t_interval_over_seeds(quick):
    root, reports = quick
    module = EXPERIMENTS["ablation"]
    bands = {}
    for method in module.METHODS:
        per_seed = []
        for seed in range(module.QUICK_SIZE["seeds"]):
            rows = metrics(root / "ablation" / method / f"seed{seed}")[-module.WINDOW:]
            per_seed.append(np.mean([float(r["return"]) / float(r["steps"]) for r in rows]))
        mean = np.mean(per_seed)
        half = student.ppf(0.975, len(per_seed) - 1) * np.std(per_seed, ddof=1) / math.sqrt(
            len(per_seed))
        line = next(x for x in reports["ablation"].splitlines()
                    if x.startswith(f"| {method} |"))
        assert line.rstrip(" |").endswith(f"{mean:.3f} ± {half:.3f}")
        # the goal-reaching term's share: xi_3 = 0.01 times its per-step mean, over the trip's
        # stepwise reward, averaged over the last trips of every seed
        shares = [0.01 * float(r["mean_goaldistance"]) * float(r["steps"]) / float(r["return"])
                  for seed in range(module.QUICK_SIZE["seeds"])
                  for r in metrics(root / "ablation" / method / f"seed{seed}")[-module.WINDOW:]]
        assert line.split("|")[-3].strip() == f"{100 * np.mean(shares):.0f}%"
        bands[method] = (mean, half)
    # the ordering sentence, recounted from the same bands
    for hi, lo in (("cogrun", "cognition"), ("cognition", "random")):
        (m1, h1), (m2, h2) = bands[hi], bands[lo]
        verdict = ("beyond the bands" if m1 - h1 > m2 + h2 else
                   "within the bands" if m1 > m2 else "reversed")
        assert f"{hi} > {lo}: {verdict} ({m1:.3f} ± {h1:.3f} vs {m2:.3f} ± {h2:.3f})" in \
            reports["ablation"]
    assert module.ordering({"cogrun": (1.0, 0.1), "cognition": (2.0, 0.1)}) == \
        "cogrun > cognition: reversed (1.000 ± 0.100 vs 2.000 ± 0.100)"
    png = root / "ablation" / "ablation.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_transfer_walks_the_worlds_and_cartpole_counts_failures(quick):
    root, reports = quick
    worlds = [r["world"] for r in metrics(root / "transfer" / "cogrun" / "seed0")]
    assert worlds == ["stones", "leaves", "rocky_path"]
    assert [json.loads(p.read_text())["rational_fraction"] for p in
            sorted((root / "transfer" / "references").glob("*.json"))] == [1.0] * 3
    for method in EXPERIMENTS["cartpole"].METHODS:
        rows = metrics(root / "cartpole" / method / "seed0")
        failures = sum(r["loss_of_balance"] == "True" for r in rows)
        per_step = np.mean([float(r["return"]) / float(r["steps"]) for r in rows])
        line = next(x for x in reports["cartpole"].splitlines() if x.startswith(f"| {method} |"))
        assert line.startswith(f"| {method} | 1/1 | {len(rows)} | {failures} ({failures}) |")
        assert f"| {per_step:.2f} |" in line


def test_a_finished_experiment_is_not_rerun(quick):
    root, reports = quick
    folder = root / "cartpole" / "ddpg" / "seed0"
    stamp = (folder / "metrics.csv").stat().st_mtime_ns
    again = run_experiment("cartpole", root / "cartpole", quick=True, log=None)
    assert again == reports["cartpole"]
    assert (folder / "metrics.csv").stat().st_mtime_ns == stamp


def test_an_experiment_run_under_other_package_versions_is_flagged(quick):
    """experiment.json keeps the versions a life's numbers depend on; continuing the
    experiment under another MuJoCo says so before any life runs, and the record then names
    the versions of the command that ran last."""
    import mujoco

    root, _ = quick
    path = root / "cartpole" / "experiment.json"
    record = json.loads(path.read_text())
    assert record["machine"]["versions"]["mujoco"] == mujoco.__version__
    record["machine"]["versions"]["mujoco"] = "0.0.0"
    path.write_text(json.dumps(record))
    said = []
    run_experiment("cartpole", root / "cartpole", quick=True, log=said.append)
    assert said[0].startswith("warning: ")
    assert f"(mujoco 0.0.0 -> {mujoco.__version__})" in said[0]
    assert json.loads(path.read_text())["machine"]["versions"]["mujoco"] == mujoco.__version__
    said.clear()
    run_experiment("cartpole", root / "cartpole", quick=True, log=said.append)
    assert not any(line.startswith("warning") for line in said)


def tiny_life(seed, trips=2):
    return RunConfig.from_dict({
        "env": {"name": "forest-nav", "max_steps": 15}, "agent": {"hidden": [16]},
        "replay": {"batch_size": 16, "capacity": 500}, "seed": seed,
        "loop": {"trips": trips, "warmup_steps": 4, "learner": "sync", "record": False}})


def _rows(folder):
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in metrics(folder)]


def test_killed_lives_resume_and_parallel_lives_equal_serial_ones(tmp_path):
    lives = [Life(f"m/seed{s}", tiny_life(s)) for s in (0, 1)]
    run_lives(lives, tmp_path / "serial", log=None)
    # one life stopped after its first trip (its checkpoint is all that is left)
    run_lives([Life("m/seed0", tiny_life(0, trips=1))], tmp_path / "parallel", log=None)
    (tmp_path / "parallel" / "m" / "seed0" / "summary.json").unlink()
    lines = []
    run_lives(lives, tmp_path / "parallel", jobs=2, log=lines.append)
    assert "1 to resume, 1 to start (2 at a time)" in lines[0]
    for life in lives:
        assert _rows(tmp_path / "parallel" / life.name) == _rows(tmp_path / "serial" / life.name)
    with pytest.raises(ValueError, match="another config"):
        run_lives([Life("m/seed0", tiny_life(5))], tmp_path / "serial", log=None)
    with pytest.raises(ValueError, match="unique"):
        run_lives([lives[0], lives[0]], tmp_path / "x", log=None)
    with pytest.raises(ValueError, match="seeds must be None or an integer >= 1"):
        run_experiment("ablation", tmp_path / "y", quick=True, seeds=0, log=None)
    with pytest.raises(ValueError, match="unknown experiment 'zoo'"):
        run_experiment("zoo", tmp_path / "y")


def test_results_page_is_generated_from_the_stored_results(quick, tmp_path):
    root, reports = quick
    notes = tmp_path / "docs" / "results-notes"
    notes.mkdir(parents=True)
    (notes / "ablation.md").write_text(
        "Why the ordering holds: a note written by people.\n![a path](trip.png) and "
        "![remote](https://example.org/x.png), [another note](other.md), [a section](#why) and "
        "[a site](https://example.org)")
    (root.parent / "empty").mkdir(exist_ok=True)
    (root / "ablation" / "report.md").write_text("a report from older code\n")
    page = write_results(root, tmp_path / "docs" / "RESULTS.md").read_text()
    for name in EXPERIMENTS:
        assert reports[name].strip() in page  # every table, regenerated
        # and each experiment's own report.md with it
        assert (root / name / "report.md").read_text().strip() == reports[name].strip()
    assert page.count("(**--quick**: a smoke-test size") == len(EXPERIMENTS)
    assert "![ablation](figures/ablation.png)" in page
    assert (tmp_path / "docs" / "figures" / "ablation.png").exists()
    assert "a note written by people" in page
    # a note's figure, linked beside the note, is linked from docs/ in the page; URLs stay
    assert "![a path](results-notes/trip.png)" in page
    assert "![remote](https://example.org/x.png)" in page
    # and so is a text link to another note; anchors and URLs stay
    assert "[another note](results-notes/other.md)" in page
    assert "[a section](#why)" in page and "[a site](https://example.org)" in page
    assert "CogRun 0 / 0 / 1 / 19" in page  # the paper's numbers beside ours
    assert re.search(r"code at commit \S+", page)
    # the page opens with the targets, recounted here from the quick lives' metrics.csv
    assert page.index("## Against the targets") < page.index("## Ablation")
    assert scorecard(root) in page
    for name in ("ablation", "comparison", "transfer", "cartpole"):
        rows = [r for p in sorted((root / name / "cogrun").glob("seed*")) for r in metrics(p)]
        hit = sum(float(r["collisions"]) > 0 for r in rows)
        fell = sum(r["loss_of_balance"] == "True" for r in rows)
        unit = "episodes" if name == "cartpole" else "trips"
        assert (f"{name}: {hit} with a collision, {fell} with a loss of balance, in "
                f"{len(rows)} {unit}") in page
    empty = write_results(root.parent / "empty", tmp_path / "other" / "RESULTS.md").read_text()
    assert empty.count("Not run yet") == len(EXPERIMENTS)


def test_the_forest_experiments_run_in_forests_their_safety_set_can_cross():
    from cogrun.envs.forest.world import PRESETS, draw_world
    from cogrun.experiments.common import crossable_seeds, crossing_margin

    def widest(seed, world="stones"):
        return draw_world(PRESETS[world], seed).widest_route()

    # the braking room at 1 m/s: 1 / (2 * 2) for the quadruped, 1 / (2 * 3) for the vehicle
    assert crossing_margin("quadruped") == 0.25
    assert crossing_margin("vehicle") == pytest.approx(1 / 6)
    seeds = crossable_seeds(6, "quadruped", ["stones"])
    # independent of the function: every seed kept crosses with d_min >= 1.2 + 0.25 m, every
    # seed passed over does not
    assert all(widest(s) >= 1.45 for s in seeds)
    assert all(widest(s) < 1.45 for s in range(seeds[-1]) if s not in seeds)
    assert seeds == [0, 3, 7, 9, 10, 11]  # seeds 1 and 2 (1.26 m and 1.36 m) are left out
    lives = EXPERIMENTS["comparison"].lives()
    assert sorted({life.config.seed for life in lives}) == seeds
    assert {life.name.split("/")[1] for life in lives} == {f"seed{s}" for s in seeds}
    # the vehicle's 0.55 m bound: the ablation's and the transfer's seeds are 0, 1, 2, ...
    assert sorted({life.config.seed for life in EXPERIMENTS["ablation"].lives()}) == \
        [0, 1, 2, 3, 4]
    assert sorted({life.config.seed for life in EXPERIMENTS["transfer"].lives()}) == [0, 1, 2]
    with pytest.raises(ValueError, match=r"only 0 of the first 4 forests .* d_min >= 11\.2 m"):
        crossable_seeds(1, "quadruped", ["stones"], margin=10.0, max_seed=4)


def test_life_folders_come_in_the_order_of_their_seeds(tmp_path):
    from cogrun.experiments.common import life_folders

    for name in ("seed10", "seed2", "seed0", "seed1", "seedx"):
        (tmp_path / name).mkdir()
    assert [p.name for p in life_folders(tmp_path)] == ["seed0", "seed1", "seed2", "seed10",
                                                          "seedx"]


def test_a_run_smaller_than_the_experiment_is_recorded_as_a_part_of_it(tmp_path, monkeypatch):
    import cogrun.experiments as experiments
    from cogrun.experiments.common import machine

    here = machine()
    commit = iter(["aaa1111", "bbb2222"])  # each command's code, taken as it starts
    monkeypatch.setattr(experiments, "machine", lambda: {**here, "commit": next(commit)})
    # the cart-pole's quick size is 1 seed x 3 trips: 2 trips is a part, 3 the whole
    out = tmp_path / "results" / "cartpole"
    run_experiment("cartpole", out, quick=True, trips=2, log=None)
    record = json.loads((out / "experiment.json").read_text())
    assert record["sizes"]["trips"] == 2 and record["complete"] is False
    # the CPU and the kernels torch dispatched to are part of the record
    assert record["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert "cpu" in record["machine"]
    page = write_results(tmp_path / "results", tmp_path / "docs" / "RESULTS.md").read_text()
    assert "**part of it**: 1 of its 1 seeds, 2 of 3 trips; `cogrun cartpole --jobs 2`" in page
    run_experiment("cartpole", out, quick=True, log=None)  # the rest: one more trip per life
    record = json.loads((out / "experiment.json").read_text())
    assert record["complete"] is True
    assert record["commits"] == ["aaa1111", "bbb2222"]  # one per command, as each started
    page = write_results(tmp_path / "results", tmp_path / "docs" / "RESULTS.md").read_text()
    assert "(complete)" in page and "part of it" not in page
    assert "code at commit aaa1111, then bbb2222" in page


def test_ablation_reads_the_last_trips_of_finished_lives_only(tmp_path):
    """A life under way has not reached its last trips, and a seed not every method has
    finished is not a paired comparison: the band and the last-window columns leave them out,
    the trip counts keep them."""
    module = EXPERIMENTS["ablation"]
    # (seed, stepwise reward of every trip, trips, finished)
    lives = [(0, -2.0, 12, True), (1, -3.0, 12, True), (2, -9.0, 5, False)]
    for seed, per_step, n, done in lives:
        write_ablation_life(tmp_path / "cogrun" / f"seed{seed}",
                            [(per_step * 100, 30.0, per_step * 90)] * n, finished=done)
    md = module.report(tmp_path)
    line = next(x for x in md.splitlines() if x.startswith("| cogrun |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    half = student.ppf(0.975, 1) * np.std([-2.0, -3.0], ddof=1) / math.sqrt(2)
    # lives done 2/3, every stored trip counted (29), the band over seeds 0 and 1 only;
    # the goal term: 0.01 * 90 * per_step / per_step = 90% of every trip's stepwise reward
    assert cells[1:3] == ["2/3", "29"]
    assert cells[-2:] == ["90%", f"-2.500 ± {half:.3f}"]
    assert "read the seeds every method has finished (seed0, seed1)" in md
    # a second method that has finished seed 0 only: the band is over seed 0 for both
    other = tmp_path / "random" / "seed0"
    other.mkdir(parents=True)
    (other / "metrics.csv").write_text((tmp_path / "cogrun" / "seed0" / "metrics.csv").read_text())
    (other / "summary.json").write_text(json.dumps({"trips": 12}))
    md = module.report(tmp_path)
    line = next(x for x in md.splitlines() if x.startswith("| cogrun |"))
    assert line.rstrip(" |").endswith("-2.000 (one seed)")
    assert "(seed0); the other columns" in md
    assert "paired by forest" not in md  # one shared seed: no paired interval


def test_ablation_pairs_the_methods_by_forest(tmp_path):
    """The paired reading: per seed, the difference of two methods' last-window stepwise
    rewards, their mean and t-interval over the seeds both finished (a seed only one method
    has is left out), against a hand computation."""
    module = EXPERIMENTS["ablation"]
    # per-step reward of every trip of a life: the forests differ by far more than the
    # methods, and cognition is ahead of random in every one of them
    per_step = {"random": {0: -3.0, 1: -2.0, 2: -4.0, 3: -1.0},
                "cognition": {0: -2.9, 1: -1.8, 2: -3.85}}
    for method, lives in per_step.items():
        for seed, value in lives.items():
            # the first two trips fall outside the last 10 and must not count
            v = [-50.0 if i <= 2 else value for i in range(1, 13)]
            write_ablation_life(tmp_path / method / f"seed{seed}",
                                [(x * 100, 30.0 + i, x * 90) for i, x in enumerate(v, start=1)])
    md = module.report(tmp_path)
    diffs = np.array([0.1, 0.2, 0.15])
    half = student.ppf(0.975, 2) * diffs.std(ddof=1) / math.sqrt(3)
    assert (f"cognition − random: {diffs.mean():+.3f} ± {half:.3f} over 3 seeds, "
            "above 0 beyond the band") in md
    # the per-method bands overlap: unpaired, the same lives read "within the bands"
    assert "cognition > random: within the bands" in md


def test_ablation_reports_how_time_to_goal_ranks_against_the_stepwise_reward(tmp_path):
    """The report's rank correlation of time to goal with the stepwise reward, over the goal
    trips of the lives it reads, against the no-ties closed form 1 − 6Σd² / (n(n² − 1)); a
    trip without a goal is left out, and tied times give no correlation (and no sentence)."""
    module = EXPERIMENTS["ablation"]
    rng = np.random.default_rng(0)
    # 12 goal trips a method, every time and score distinct across methods too (no ties)
    times = {m: rng.permutation(12) + 20.0 + 0.25 * k for k, m in enumerate(module.METHODS)}
    scores = {m: -3.0 + rng.permutation(12) / 100 + 0.001 * k
              for k, m in enumerate(module.METHODS)}

    def write(same_time: bool) -> None:
        for method in module.METHODS:
            trips = [(float(s) * 100, 30.0 if same_time else float(t), float(s) * 95)
                     for t, s in zip(times[method], scores[method], strict=True)]
            trips.append((-500.0, None, -480.0))  # no goal
            write_ablation_life(tmp_path / method / "seed0", trips)

    def closed_form(t, s):
        d = np.argsort(np.argsort(t)) - np.argsort(np.argsort(s))
        return 1 - 6 * float(np.sum(d ** 2)) / (len(t) * (len(t) ** 2 - 1))

    write(same_time=False)
    md = module.report(tmp_path)
    pooled = closed_form(np.concatenate([times[m] for m in module.METHODS]),
                         np.concatenate([scores[m] for m in module.METHODS]))
    each = ", ".join(f"{m} {closed_form(times[m], scores[m]):+.2f}" for m in module.METHODS)
    assert "over the 36 goal trips" in md
    assert f"Spearman's rho {pooled:+.2f} (p = " in md
    assert f"per method: {each}." in md
    # every trip the same time to goal: nothing to rank, and the report says nothing
    write(same_time=True)
    assert "Spearman" not in module.report(tmp_path)
