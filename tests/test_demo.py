"""The example scripts run end to end, and `make demo`'s config is the forest runtime life."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    """``examples/<name>.py`` as a module (its ``main(argv)`` runs it)."""
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_demo_routes_by_the_safety_set_and_stores_applied_actions(capsys):
    rb = load_example("replay_demo").main(["--frames", "600", "--frames-per-batch", "200",
                                           "--batches", "2"])
    assert len(rb) == 600
    assert len(rb.learning) > 0 and len(rb.rational) > 0
    out = capsys.readouterr().out
    assert "batch 2: 64 items" in out
    # B_R holds exactly the steps that started outside |θ| <= 0.05, B_L the others
    rational = rb.rational.storage.get(slice(0, len(rb.rational)))
    learning = rb.learning.storage.get(slice(0, len(rb.learning)))
    assert bool((rational["observation"][:, 1].abs() > 0.05).all())
    assert bool((learning["observation"][:, 1].abs() <= 0.05).all())
    for stored in (rational, learning):
        assert torch.allclose(stored["action"], stored["next", "action_applied"])


def test_forest_runtime_learning_example_runs_safely(capsys):
    trips = load_example("forest_nav_runtime_learning").main(
        ["--trips", "2", "--steps", "60", "--hidden", "32", "32", "--batch", "16",
         "--warmup", "16"])
    assert len(trips) == 2 and all(t["collisions"] == 0 for t in trips)
    assert all(0.0 <= t["rational"] <= 1.0 for t in trips)
    assert "trip 2:" in capsys.readouterr().out


def test_cartpole_runtime_learning_example_runs_safely(capsys):
    episodes = load_example("cartpole_runtime_learning").main(
        ["--episodes", "2", "--steps", "60", "--hidden", "32", "32", "--batch", "16",
         "--warmup", "16", "--frames-per-batch", "20"])
    assert len(episodes) == 2 and not any(e["failure"] for e in episodes)
    assert all(e["steps"] == 60 and 0.0 <= e["rational"] <= 1.0 for e in episodes)
    out = capsys.readouterr().out
    assert "episode 2:" in out and "0 failures" in out


def test_make_demo_config_is_forest_nav_vehicle_with_rangefinder():
    from cogrun.runtime import RunConfig

    cfg = RunConfig.load(EXAMPLES.parent / "configs" / "demo.yaml")
    assert (cfg.env.name, cfg.env.robot, cfg.env.perception) == ("forest-nav", "vehicle",
                                                                  "rangefinder")
    assert cfg.agent.hidden == [512, 256, 128] and cfg.replay.batch_size == 256
    assert cfg.loop.trips * cfg.env.max_steps <= 6 * 2400  # fits the 10-minute budget


def _tree_digest(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _tiny_forest_life(run: Path, trips: int, **agent):
    """A vehicle life of ``trips`` 30-step trips in ``run`` (tiny networks, sync learner)."""
    from cogrun.runtime import RunConfig
    from cogrun.runtime.loop import RuntimeLife

    cfg = RunConfig.from_dict({
        "env": {"name": "forest-nav", "robot": "vehicle", "max_steps": 30},
        "agent": {"hidden": [16], **agent}, "replay": {"batch_size": 8, "capacity": 400},
        "loop": {"trips": trips, "warmup_steps": 8, "learner": "sync", "record": False}})
    learner = RuntimeLife(cfg, run)
    learner.run()
    learner.close()
    return run


def test_the_blending_probe_drives_each_band_and_leaves_the_life_as_it_was(tmp_path, capsys):
    run = _tiny_forest_life(tmp_path / "life", trips=2)
    before = _tree_digest(run)
    table = load_example("probe_blending").main(["--run", str(run), "--bands", "1", "0.25"])
    assert list(table) == ["band 1 m", "band 0.25 m", "actor alone"]
    for row in table.values():
        assert row["trips"] == 1 and 0 <= row["goals"] <= 1 and 0 <= row["rational"] <= 1
        assert row["collisions"] == 0
    assert table["actor alone"]["mean_eta"] == 0.0
    assert 0.0 <= table["band 0.25 m"]["mean_eta"] <= 1.0
    assert "actor alone" in capsys.readouterr().out
    after = _tree_digest(run)
    assert json.loads(after.pop("probe_blending.json")) == table
    assert after == before  # the life's files (checkpoint, metrics) are untouched
    real_drl = _tiny_forest_life(tmp_path / "real-drl", trips=1, blend=False)
    with pytest.raises(SystemExit, match="without blending"):
        load_example("probe_blending").main(["--run", str(real_drl)])


def test_plot_trip_draws_both_paths_and_redrives_the_reference_trip(tmp_path, capsys):
    run = _tiny_forest_life(tmp_path / "life", trips=1)
    before = _tree_digest(run)
    png = tmp_path / "trip.png"
    out = load_example("plot_trip").main(["--run", str(run), "--out", str(png)])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the Rational-Agent's trip is the life's reference trip, driven again
    reference = json.loads((run / "reference.json").read_text())
    for key in ("steps", "collisions", "dead_zone_encounters", "goal_reached"):
        assert out["alone"][key] == reference[key]
    assert out["learned"]["steps"] == 30 and out["learned"]["collisions"] == 0
    assert out["bound"] == 0.55  # the vehicle's d_min bound
    assert 0.55 < out["widest_route"] <= 5.0  # crossable; at most the fence behind home
    assert "Rational-Agent alone: goal" in capsys.readouterr().out
    assert _tree_digest(run) == before  # the life is untouched


def test_replay_trips_replays_a_life_exactly_and_stops_where_it_does_not(tmp_path, capsys):
    import shutil

    from cogrun.runtime.plots import read_metrics

    run = _tiny_forest_life(tmp_path / "life", trips=2)
    before = _tree_digest(run)
    found = load_example("replay_trips").main(["--run", str(run), "--trips", "2", "--out",
                                               str(tmp_path / "trips.png"),
                                               "--work", str(tmp_path / "work")])
    assert (tmp_path / "trips.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "trip 1: replayed" in out and "trip 2: replayed" in out
    assert list(found) == [2] and found[2]["steps"] == 30  # the life's 30-step trips
    assert 0.0 <= found[2]["eta"] <= 1.0 and found[2]["experience"] >= 0.0
    # the replay's own metrics are the stored ones, row for row (bar the timings)
    timing = {"wall_seconds", "control_hz", "step_ms_p99", "deadline_misses", "updates_per_s"}
    replayed, stored = (read_metrics(p / "metrics.csv") for p in (tmp_path / "work", run))
    assert [{k: v for k, v in r.items() if k not in timing} for r in replayed] == \
        [{k: v for k, v in r.items() if k not in timing} for r in stored]
    assert _tree_digest(run) == before  # the life is untouched
    # a life whose stored trip is not what its config drives: the replay says which
    other = tmp_path / "other"
    shutil.copytree(run, other)
    rows = (other / "metrics.csv").read_text().splitlines()
    head, first = rows[0].split(","), rows[1].split(",")
    first[head.index("return")] = str(float(first[head.index("return")]) + 1.0)
    (other / "metrics.csv").write_text("\n".join([rows[0], ",".join(first), *rows[2:]]) + "\n")
    with pytest.raises(SystemExit, match="trip 1 does not replay"):
        load_example("replay_trips").main(["--run", str(other), "--trips", "2", "--out",
                                           str(tmp_path / "x.png"),
                                           "--work", str(tmp_path / "work-other")])
    with pytest.raises(SystemExit, match="stored trips 1-2"):
        load_example("replay_trips").main(["--run", str(run), "--trips", "3", "--out",
                                           str(tmp_path / "x.png")])
