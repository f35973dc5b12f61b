"""RerunLogger: a TorchRL Logger whose records read back from the .rrd with the right rows."""

from __future__ import annotations

import pytest
import torch
from torchrl.record.loggers import Logger

from cogrun.runtime.recording import EpisodeRecorder, RerunLogger


def _rows(path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_rerun_logger_is_a_torchrl_logger_and_reads_back(tmp_path):
    logger = RerunLogger("train", log_dir=tmp_path)
    assert isinstance(logger, Logger)
    for step in range(5):
        logger.log_scalar("loss_value", 1.0 / (step + 1), step=step)
    logger.log_metrics({"return": torch.tensor(3.0), "rational": 0.25}, step=7)
    logger.log_scalar("counted", 1.0)  # no step: a counter per name
    logger.log_scalar("counted", 2.0)
    logger.log_histogram("q", torch.randn(100), bins=10, step=1)
    logger.log_video("chase", torch.zeros(3, 3, 8, 8, dtype=torch.uint8))
    logger.log_hparams({"agent": {"actor_lr": 1e-4}})
    assert logger.state_dict()["local"]["counters"]["counted"] == 1
    logger.close()
    rows = _rows(tmp_path / "train.rrd")
    assert rows["/train/loss_value"] == 5
    assert rows["/train/return"] == rows["/train/rational"] == 1
    assert rows["/train/counted"] == 2
    assert rows["/train/histograms/q"] == 1
    assert rows["/train/videos/chase"] == 3  # one image per frame
    assert rows["/train/hparams"] == 1


def test_rerun_logger_shares_an_episode_recording_and_rejects_a_bad_video(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "recordings")
    logger = RerunLogger("trips", tmp_path, recording=recorder.rec, timeline="trip")
    logger.log_scalar("return", -3.0, step=1)  # before the trip: goes into its file
    recorder.start_trip(1)
    with pytest.raises(ValueError, match=r"\[T, C, H, W\]"):
        logger.log_video("bad", torch.zeros(8, 8))
    logger.close()  # leaves the shared recording open
    recorder.end_trip()
    logger.log_scalar("return", -2.0, step=2)  # (waits for trip 2's file)
    recorder.start_trip(2)
    recorder.close()
    assert not (tmp_path / "trips.rrd").exists()
    assert _rows(tmp_path / "recordings" / "trip001.rrd")["/trips/return"] == 1
    assert _rows(tmp_path / "recordings" / "trip002.rrd")["/trips/return"] == 1


def test_dropping_the_trips_after_a_checkpoint_keeps_the_others(tmp_path):
    from cogrun.runtime.recording import drop_trips_after

    for name in ("trip001.rrd", "trip002.rrd", "trip010.rrd", "notes.txt"):
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in drop_trips_after(tmp_path, 2)] == ["trip010.rrd"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "trip001.rrd",
                                                          "trip002.rrd"]
