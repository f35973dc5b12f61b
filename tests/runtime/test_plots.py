"""The run folder's Fig. 3."""

from __future__ import annotations

import json

import matplotlib.image
import pytest

from cogrun.runtime.plots import plot_run, read_metrics


def test_plot_run_draws_the_panels_the_run_has(tmp_path):
    (tmp_path / "metrics.csv").write_text(
        "trip,return,goal_reached,time_to_goal,rational_fraction,mean_sta,mean_velocity\n"
        "1,-50,False,,0.2,-0.3,-1.5\n2,-20,True,61.5,0.1,-0.2,-0.9\n")
    (tmp_path / "reference.json").write_text(json.dumps({"time_to_goal": 58.8}))
    rows = read_metrics(tmp_path / "metrics.csv")
    assert rows[0]["time_to_goal"] is None and rows[1]["time_to_goal"] == 61.5
    assert rows[1]["goal_reached"] == 1.0
    image = matplotlib.image.imread(plot_run(tmp_path))
    assert image.shape[0] > 100 and image.shape[1] > 100


def test_plot_run_refuses_a_run_without_trips(tmp_path):
    (tmp_path / "metrics.csv").write_text("trip,return\n")
    with pytest.raises(ValueError, match="no trips"):
        plot_run(tmp_path)
