"""Checkpoints: atomic switch, a crash mid-write leaves the previous one, corruption named."""

from __future__ import annotations

import pytest
import torch

import cogrun
from cogrun.runtime import CheckpointError, latest_checkpoint, read_checkpoint, write_checkpoint


def test_write_read_and_only_the_latest_is_kept(tmp_path):
    first = write_checkpoint(tmp_path, {"step": 1, "w": torch.arange(3)})
    second = write_checkpoint(tmp_path, {"step": 2, "w": torch.arange(4)},
                              lambda folder: (folder / "extra.bin").write_bytes(b"xyz"))
    assert latest_checkpoint(tmp_path) == second and not first.exists()
    got = read_checkpoint(tmp_path)
    assert got["state"]["step"] == 2 and torch.equal(got["state"]["w"], torch.arange(4))
    assert (got["path"] / "extra.bin").read_bytes() == b"xyz"


def test_a_crash_while_writing_leaves_the_previous_checkpoint(tmp_path):
    write_checkpoint(tmp_path, {"step": 1})

    def crash(folder):
        (folder / "half.bin").write_bytes(b"partial")
        raise KeyboardInterrupt("killed mid-write")

    with pytest.raises(KeyboardInterrupt):
        write_checkpoint(tmp_path, {"step": 2}, crash)
    assert read_checkpoint(tmp_path)["state"]["step"] == 1  # still the good one
    # the next write clears what the crash left and goes on
    write_checkpoint(tmp_path, {"step": 3})
    assert read_checkpoint(tmp_path)["state"]["step"] == 3
    assert not list(tmp_path.glob(".staging-*"))


def test_corrupt_missing_foreign_checkpoints_are_named(tmp_path, monkeypatch):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        read_checkpoint(tmp_path)
    path = write_checkpoint(tmp_path, {"step": 1, "config": {"seed": 0, "lr": 1.0,
                                                              "agent": {"tau": 0.1, "k": 4}}})
    with pytest.raises(CheckpointError, match=r"another config \(lr: the checkpoint has 1.0, "
                                              r"this config 2.0\)"):
        read_checkpoint(tmp_path, config={"seed": 0, "lr": 2.0, "agent": {"tau": 0.1, "k": 4}})
    # nested keys are named by their dotted path, a missing one as absent
    with pytest.raises(CheckpointError, match=r"agent.k: the checkpoint has 4, this config "
                                              r"\(absent\); agent.tau: the checkpoint has 0.1, "
                                              r"this config 0.2\)"):
        read_checkpoint(tmp_path, config={"seed": 0, "lr": 1.0, "agent": {"tau": 0.2}})
    monkeypatch.setattr(cogrun, "__version__", "9.9.9")
    with pytest.raises(CheckpointError, match="written by cogrun"):
        read_checkpoint(tmp_path)
    monkeypatch.undo()
    data = bytearray((path / "state.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (path / "state.pt").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt"):
        read_checkpoint(tmp_path)
    (tmp_path / "LATEST").write_text("elsewhere")
    with pytest.raises(CheckpointError, match="not a checkpoint folder"):
        read_checkpoint(tmp_path)
