"""Without the ros2 extra: the package imports, and ``--env ros2`` and ``cogrun robot serve``
say what to install in one line (exit 2), leaving no run folder behind."""

from __future__ import annotations

import importlib.util

import pytest

from cogrun.cli import main


@pytest.fixture
def no_extra(monkeypatch):
    real = importlib.util.find_spec

    def find_spec(name, *args):
        return None if name in ("cyclonedds", "rosbags") else real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


def test_without_the_extra_each_command_says_what_to_install(no_extra, tmp_path, capsys):
    import cogrun.envs.ros2  # noqa: F401 - imports all the same

    run = tmp_path / "run"
    assert main(["train", "--env", "ros2", "--trips", "1", "--run-dir", str(run)]) == 2
    assert main(["robot", "serve"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all("pip install 'cogrun[ros2]'" in line for line in lines)
    assert "cyclonedds, rosbags missing" in lines[0] and not run.exists()
