"""The runtime loop: trips learn and are recorded; a resumed life is the uninterrupted one."""

from __future__ import annotations

import csv
import json
import logging
import re

import numpy as np
import pytest
import torch

from cogrun.runtime import CheckpointError, RunConfig
from cogrun.runtime.loop import RuntimeLife


def tiny(env="cartpole", learner="sync", **loop):
    data = {"env": {"name": env, "max_steps": 25},
            "agent": {"hidden": [32, 32], "blend_k": 8},
            "replay": {"batch_size": 16, "capacity": 2000},
            "loop": {"trips": 3, "warmup_steps": 8, "learner": learner, **loop},
            "seed": 1}
    if env == "forest-nav":
        data["env"]["max_steps"] = 15
    return RunConfig.from_dict(data)


def _params(learner):
    return torch.cat([p.detach().reshape(-1) for p in learner.loss.parameters()])


TIMINGS = {"wall_seconds", "control_hz", "step_ms_p99", "deadline_misses", "updates_per_s"}


def _rows(history):
    return [{k: v for k, v in row.items() if k not in TIMINGS} for row in history]


@pytest.mark.parametrize("env", ["cartpole", "forest-nav"])
def test_resumed_life_equals_the_uninterrupted_one(tmp_path, env):
    whole = RuntimeLife(tiny(env), tmp_path / "whole")
    whole.run()
    first = RuntimeLife(tiny(env), tmp_path / "split")
    first.run(trips=1)  # ... and the process dies here
    del first
    second = RuntimeLife(tiny(env), tmp_path / "split", resume=True)
    assert second.trips == 1
    second.run()
    assert _rows(second.history) == _rows(whole.history)
    assert torch.equal(_params(second), _params(whole))
    assert (len(second.replay.learning), len(second.replay.rational)) == \
        (len(whole.replay.learning), len(whole.replay.rational))
    with (tmp_path / "split" / "metrics.csv").open() as f:
        assert [int(r["trip"]) for r in csv.DictReader(f)] == [1, 2, 3]


def test_trips_learn_and_record(tmp_path):
    learner = RuntimeLife(tiny(), tmp_path / "run")
    before = _params(learner).clone()
    history = learner.run()
    assert len(history) == 3 and learner.updates > 0
    assert not torch.equal(before, _params(learner))  # the networks moved
    assert all(0.0 <= row["rational_fraction"] <= 1.0 for row in history)
    for name in ("config.yaml", "metrics.csv", "summary.json", "LATEST"):
        assert (tmp_path / "run" / name).exists()
    assert RunConfig.load(tmp_path / "run" / "config.yaml") == tiny()


def test_a_run_folder_is_never_overwritten_and_resume_checks_the_config(tmp_path):
    RuntimeLife(tiny(), tmp_path / "run").run(trips=1)
    with pytest.raises(FileExistsError, match="already holds a run"):
        RuntimeLife(tiny(), tmp_path / "run")
    other = tiny()
    other.agent.actor_lr = 3e-4
    with pytest.raises(CheckpointError, match="another config"):
        RuntimeLife(other, tmp_path / "run", resume=True)


def _edit_saved_config(run, edit) -> None:
    """Rewrites the checkpoint's saved config with ``edit`` (and its manifest entry)."""
    import hashlib

    from cogrun.runtime.checkpoint import latest_checkpoint

    ckpt = latest_checkpoint(run)
    state = torch.load(ckpt / "state.pt", weights_only=False)
    edit(state["config"])
    torch.save(state, ckpt / "state.pt")
    manifest = json.loads((ckpt / "MANIFEST.json").read_text())
    manifest["state.pt"] = hashlib.sha256((ckpt / "state.pt").read_bytes()).hexdigest()
    (ckpt / "MANIFEST.json").write_text(json.dumps(manifest))


def test_a_checkpoint_from_before_a_config_field_existed_resumes_with_its_default(tmp_path):
    run = tmp_path / "run"
    RuntimeLife(tiny("forest-nav"), run).run(trips=1)
    # a cogrun without env.safety_bounds wrote this checkpoint: the field's default applies
    _edit_saved_config(run, lambda config: config["env"].pop("safety_bounds"))
    resumed = RuntimeLife(tiny("forest-nav"), run, resume=True)
    assert resumed.trips == 1
    # a field given a value other than its default is still another config
    bounded = tiny("forest-nav").merged({"env": {"safety_bounds": {"roll_rate": [-1, 1]}}})
    with pytest.raises(CheckpointError, match=r"another config \(env.safety_bounds.roll_rate: "
                                              r"the checkpoint has \(absent\), this config "
                                              r"\[-1, 1\]\)"):
        RuntimeLife(bounded, run, resume=True)
    # a saved key this cogrun does not know is named, not ignored
    _edit_saved_config(run, lambda config: config["env"].update(gravity=3.7))
    with pytest.raises(CheckpointError, match=r"no longer validates: unknown config key "
                                              r"'env\.gravity'"):
        RuntimeLife(tiny("forest-nav"), run, resume=True)


def test_threaded_learner_learns_beside_the_acting_loop_and_never_runs_ahead(tmp_path):
    learner = RuntimeLife(tiny(learner="thread", trips=2), tmp_path / "run")
    before = _params(learner).clone()
    history = learner.run()
    assert learner.updates > 0 and not torch.equal(before, _params(learner))
    # never more updates than stored steps allow (one per step after the warm-up)
    assert learner.updates <= learner.steps
    for row in history:
        assert row["control_hz"] > 0 and row["deadline_misses"] >= 0
        assert row["step_ms_p99"] > 0


def test_trips_are_recorded_for_rerun_and_read_back(tmp_path):
    from rerun.chunk import RrdReader

    learner = RuntimeLife(tiny(env="forest-nav", trips=2), tmp_path / "run")
    history = learner.run()
    learner.close()
    folder = tmp_path / "run" / "recordings"
    assert sorted(p.name for p in folder.iterdir()) == ["trip001.rrd", "trip002.rrd"]
    for trip, row in enumerate(history, 1):
        rows: dict[str, int] = {}
        for chunk in RrdReader(folder / f"trip{trip:03d}.rrd").stream().to_chunks():
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        t = f"/trip{trip:03d}"
        assert rows[f"{t}/robot/position"] == row["steps"]
        assert rows[f"{t}/rational"] == rows[f"{t}/eta"] == row["steps"]
        assert rows[f"{t}/reward/sta"] == rows[f"{t}/action/applied/0"] == row["steps"]
        assert rows[f"{t}/world/trees"] == 1 and rows[f"{t}/robot/path"] == 1
        assert rows["/trips/return"] == 1  # the trip's own metrics, in its own file
        assert not any(path.startswith(f"/trip{3 - trip:03d}/") for path in rows)
        assert ("/trips/hparams" in rows) == (trip == 1)
    assert verify_rrd(*folder.iterdir())


def verify_rrd(*paths) -> bool:
    """``rerun rrd verify`` on ``paths`` (footers included): every file whole."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    done = subprocess.run([exe, "rrd", "verify", *map(str, paths)], capture_output=True,
                          text=True, env={"RERUN_ANALYTICS": "0", "PATH": ""}, timeout=120)
    return done.returncode == 0


def test_a_resumed_life_drops_the_lost_trips_recording_and_every_file_verifies(tmp_path):
    from rerun.chunk import RrdReader

    cfg = tiny(env="forest-nav", trips=3)
    first = RuntimeLife(cfg, tmp_path / "run")
    first.run(trips=1)
    with pytest.raises(KeyboardInterrupt):  # killed in trip 2, after 5 steps
        _interrupted_trip(first, after=5)
    folder = tmp_path / "run" / "recordings"
    assert sorted(p.name for p in folder.iterdir()) == ["trip001.rrd", "trip002.rrd"]
    first.close()
    del first
    second = RuntimeLife(cfg, tmp_path / "run", resume=True)
    assert sorted(p.name for p in folder.iterdir()) == ["trip001.rrd"]  # the lost trip
    history = second.run()
    second.close()
    assert sorted(p.name for p in folder.iterdir()) == ["trip001.rrd", "trip002.rrd",
                                                        "trip003.rrd"]
    assert verify_rrd(*folder.iterdir())
    ids = set()
    for trip, row in enumerate(history, 1):
        reader = RrdReader(folder / f"trip{trip:03d}.rrd")
        ids |= {entry.recording_id for entry in reader.recordings()}
        steps = sum(c.num_rows for c in reader.stream().to_chunks()
                    if c.entity_path == f"/trip{trip:03d}/robot/position")
        assert steps == row["steps"]  # trip 2 as redone, not the lost one's 5 steps more
    assert len(ids) == 1  # one recording: the viewer shows the files as one life


def _interrupted_trip(life, after: int) -> None:
    """A learning trip stopped by a KeyboardInterrupt at its ``after``-th step."""
    step, count = life.env.step, [0]

    def stopping(td):
        count[0] += 1
        if count[0] > after:
            raise KeyboardInterrupt
        return step(td)

    life.env.step = stopping
    try:
        life.trip()
    finally:
        life.env.step = step


def test_run_folder_holds_steps_reference_summary_and_plot(tmp_path):
    learner = RuntimeLife(tiny(env="forest-nav", trips=2), tmp_path / "run")
    history = learner.run()
    run = tmp_path / "run"
    with (run / "steps.csv").open() as f:
        steps = list(csv.DictReader(f))
    assert len(steps) == sum(r["steps"] for r in history) == learner.steps
    assert [int(r["trip"]) for r in steps] == [t for r in history for t in [r["trip"]] *
                                               r["steps"]]
    # the per-step rewards add up to each trip's return
    for row in history:
        total = sum(float(s["reward"]) for s in steps if int(s["trip"]) == row["trip"])
        assert total == pytest.approx(row["return"], rel=1e-6)
    # where the robot was: a trip starts at home; the last row is where the life ended
    home = learner.base.world.home
    for row in history:
        first = next(s for s in steps if int(s["trip"]) == row["trip"])
        assert np.hypot(float(first["x"]) - home[0], float(first["y"]) - home[1]) < 0.2
    assert [float(steps[-1][k]) for k in "xy"] == pytest.approx(
        learner.base.position().tolist(), abs=1e-3)
    reference = json.loads((run / "reference.json").read_text())
    assert reference["rational_fraction"] == 1.0 and reference["collisions"] == 0
    assert reference["steps"] == 15  # the Rational-Agent alone, on the life's first trip
    summary = json.loads((run / "summary.json").read_text())
    assert summary["totals"]["collisions"] == sum(r["collisions"] for r in history)
    assert summary["reference"] == reference and summary["device"] == "cpu"
    assert (run / "meanreward.png").stat().st_size > 10_000
    assert {"mean_sta", "mean_pathsafety", "mean_goaldistance", "mean_velocity"} <= set(
        history[0])


def test_a_csv_begun_with_fewer_columns_keeps_its_own(tmp_path):
    from cogrun.runtime.trip_log import append_csv

    path = tmp_path / "steps.csv"
    path.write_text("trip,step,reward\n1,1,-1.5\n")  # a life begun before x and y
    append_csv(path, ["trip", "step", "reward", "x", "y"],
               [{"trip": 1, "step": 2, "reward": -2.0, "x": 3.0, "y": 4.0}])
    with path.open() as f:
        assert list(csv.reader(f)) == [["trip", "step", "reward"], ["1", "1", "-1.5"],
                                       ["1", "2", "-2.0"]]


def test_the_robot_acts_with_the_learned_weights(tmp_path):
    learner = RuntimeLife(tiny(), tmp_path / "run")
    learner.run(trips=1)
    assert learner.updates > 0
    learned = torch.cat([p.reshape(-1) for p in learner.loss.actor_network_params.values(
        True, True)])
    acting = torch.cat([p.detach().reshape(-1) for p in learner.actor.parameters()] +
                       [b.reshape(-1) for b in learner.actor.buffers()])
    assert torch.equal(acting.sort().values, learned.detach().sort().values)
    assert acting.data_ptr() != learned.data_ptr()


def test_resume_drops_the_steps_of_trips_lost_in_a_crash(tmp_path):
    learner = RuntimeLife(tiny(checkpoint_every=2), tmp_path / "run")
    learner.run(trips=2)  # checkpointed after trip 2
    learner.trip()  # trip 3: written to the csv files, not checkpointed ... and a crash
    with (tmp_path / "run" / "steps.csv").open() as f:
        assert {int(r["trip"]) for r in csv.DictReader(f)} == {1, 2, 3}
    del learner
    resumed = RuntimeLife(tiny(checkpoint_every=2), tmp_path / "run", resume=True)
    assert resumed.trips == 2
    with (tmp_path / "run" / "steps.csv").open() as f:
        assert {int(r["trip"]) for r in csv.DictReader(f)} == {1, 2}
    with (tmp_path / "run" / "metrics.csv").open() as f:
        assert [int(r["trip"]) for r in csv.DictReader(f)] == [1, 2]


def test_progress_bar_and_camera_frames(tmp_path, capsys):
    learner = RuntimeLife(tiny(env="forest-nav", trips=1, camera_every=5),
                          tmp_path / "run", progress=True)
    row = learner.trip()
    learner.close()
    err = capsys.readouterr().err
    assert "trip 1/1" in err and "step" in err
    from rerun.chunk import RrdReader

    frames = sum(c.num_rows for c in RrdReader(tmp_path / "run" / "recordings" / "trip001.rrd")
                 .stream().to_chunks() if c.entity_path == "/trip001/camera")
    assert frames == -(-row["steps"] // 5)


def test_a_cuda_device_that_is_not_there_is_an_error(tmp_path):
    from cogrun.runtime.loop import resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        assert resolve_device("auto") == torch.device("cpu")
        cfg = tiny()
        cfg.agent.device = "cuda"
        with pytest.raises(ValueError, match="no CUDA device"):
            RuntimeLife(cfg, tmp_path / "run")
        assert not (tmp_path / "run" / "config.yaml").exists()
    cfg = tiny()
    cfg.agent.device = "gpu"
    with pytest.raises(ValueError, match=r"AgentConfig\.device"):
        cfg.validate()


def test_learner_process_learns_checkpoints_and_resumes(tmp_path):
    learner = RuntimeLife(tiny(learner="process", trips=2, record=False),
                          tmp_path / "run")
    try:
        before = _params(learner).clone()
        history = learner.run()
        # never ahead of the data: at most one update per stored step
        assert 0 < learner.updates <= learner.steps
        assert sum(r["updates"] for r in history) == learner.updates
        # the checkpoint holds the worker's networks (moved) and its buffers
        assert not torch.equal(before, _params(learner))
        acting = torch.cat([p.detach().reshape(-1) for p in learner.actor.parameters()])
        worker = learner.update_place.worker.weights
        assert torch.equal(acting, worker[:acting.numel()])  # the robot acts with them
        latest = tmp_path / "run" / (tmp_path / "run" / "LATEST").read_text().strip()
        assert (latest / "replay-learner").is_dir() and (latest / "replay").is_dir()
        trained = _params(learner).clone()
    finally:
        learner.close()
    resumed = RuntimeLife(tiny(learner="process", trips=3, record=False),
                          tmp_path / "run", resume=True)
    try:
        assert resumed.trips == 2 and torch.equal(_params(resumed), trained)
        updates = resumed.updates
        resumed.run()
        assert resumed.trips == 3 and resumed.updates > updates
        assert resumed.updates <= resumed.steps
    finally:
        resumed.close()


def test_a_failure_in_the_learner_process_is_raised_with_its_traceback(tmp_path):
    import numpy as np

    learner = RuntimeLife(tiny(learner="process", trips=1, record=False),
                          tmp_path / "run")
    try:
        worker = learner.update_place.process()
        worker._inbox.put(("data", {("bogus",): np.zeros((1, 2), dtype=np.float32)}))
        with pytest.raises(RuntimeError, match="learner process failed") as err:
            worker.pause()
        assert "Traceback" in str(err.value)
    finally:
        learner.close()


def test_a_world_schedule_moves_one_learner_through_the_worlds(tmp_path):
    schedule = [["stones", 1], ["leaves", 2], ["rocky_path", 1]]
    cfg = tiny("forest-nav", trips=4).merged({"env": {"world_schedule": schedule}})
    whole = RuntimeLife(cfg, tmp_path / "whole")
    whole.run()
    worlds = ["stones", "leaves", "leaves", "rocky_path"]
    assert [row["world"] for row in whole.history] == worlds
    assert len(whole.replay) == sum(row["steps"] for row in whole.history)  # never reset
    assert whole.updates == sum(row["updates"] for row in whole.history)
    # killed half-way through world 2, the resumed life re-enters the same forest
    first = RuntimeLife(cfg, tmp_path / "split")
    first.run(trips=2)
    del first
    second = RuntimeLife(cfg, tmp_path / "split", resume=True)
    second.run()
    assert _rows(second.history) == _rows(whole.history)
    assert second.base.world.seed == whole.base.world.seed
    with (tmp_path / "split" / "metrics.csv").open() as f:
        assert [r["world"] for r in csv.DictReader(f)] == worlds


def test_an_evaluation_trip_calls_on_step_once_per_step(tmp_path):
    learner = RuntimeLife(tiny(), tmp_path / "run")
    learner.run(trips=1)
    seen = []
    row = learner.trip(learn=False, on_step=lambda env, td: seen.append(bool(td["next", "done"])))
    assert len(seen) == row["steps"] and seen[-1] and not any(seen[:-1])
    with pytest.raises(ValueError, match="on_step is for evaluation trips"):
        learner.trip(on_step=lambda env, td: None)


def test_a_life_without_a_checkpoint_leaves_its_records_aside_for_a_new_one(tmp_path, caplog):
    """A folder with another life's records and no checkpoint (killed in trip 1, or a fresh
    clone's stored results): the new life never appends to them or reuses their reference."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("trip,return\n1,-5\n2,-4\n3,-3\n")
    (run / "reference.json").write_text(json.dumps({"return": -821.6, "time_to_goal": 1.0}))
    (run / "recordings").mkdir()
    (run / "recordings" / "trip001.rrd").write_bytes(b"old")
    with caplog.at_level(logging.WARNING, logger="cogrun"):
        learner = RuntimeLife(tiny(trips=1), run)
    (note,) = [r for r in caplog.records if "held the records" in r.getMessage()]
    assert re.search("moved to .*replaced-", note.getMessage()) and note.name.startswith("cogrun")
    learner.run()
    learner.close()
    with (run / "metrics.csv").open() as f:
        assert [r["trip"] for r in csv.DictReader(f)] == ["1"]
    assert json.loads((run / "reference.json").read_text())["return"] != -821.6
    (aside,) = run.glob("replaced-*")
    assert sorted(p.name for p in aside.iterdir()) == ["metrics.csv", "recordings",
                                                       "reference.json"]
    assert (aside / "metrics.csv").read_text().count("\n") == 4  # kept whole


def test_a_learner_gives_the_thread_count_back_and_a_resume_under_another_warns(tmp_path,
                                                                                   caplog):
    threads = torch.get_num_threads()
    learner = RuntimeLife(tiny(trips=1, torch_threads=1), tmp_path / "pinned")
    assert torch.get_num_threads() == 1
    learner.run()
    learner.close()
    assert torch.get_num_threads() == threads
    # a life left to torch's choice records the count it ran with; resumed under another,
    # it is not the same life to the last digit, and says so
    try:
        torch.set_num_threads(1)
        first = RuntimeLife(tiny(trips=1), tmp_path / "free")
        first.run()
        first.close()
        torch.set_num_threads(2)
        with caplog.at_level(logging.WARNING, logger="cogrun"):
            again = RuntimeLife(tiny(trips=2), tmp_path / "free", resume=True)
        assert "ran with 1 torch thread(s), this process runs 2" in caplog.text
        again.close()
    finally:
        torch.set_num_threads(threads)


def test_the_runtime_map_is_checkpointed_and_resumed(tmp_path):
    cfg = tiny("forest-nav", trips=1)
    learner = RuntimeLife(cfg, tmp_path / "run")
    learner.run()
    # each trip's row names the dead zones met (none in these 15 steps) and the hazards kept
    assert json.loads(learner.history[0]["dead_zones_met"]) == []
    assert learner.history[0]["hazards"] == len(learner.base.runtime_map.hazards)
    m = learner.base.runtime_map
    m.add_hazard((2.0, 1.0), 0.8)  # (felt after the last checkpoint: lost with a crash)
    learner.checkpoint()
    state = m.state_dict()
    learner.close()
    again = RuntimeLife(tiny("forest-nav", trips=2), tmp_path / "run", resume=True)
    restored = again.base.runtime_map.state_dict()
    assert restored["label"] == state["label"] and restored["extent"] == state["extent"]
    for key in ("occupied", "seen", "hazards", "kinds"):
        assert (restored[key] == state[key]).all()
    again.trip()  # the next trip is in the same forest: the map is kept, not cleared
    assert len(again.base.runtime_map.hazards) >= 1
    again.close()
