"""The run folder's plots, made with matplotlib from ``metrics.csv`` and ``reference.json``.

:func:`plot_run` draws the paper's Fig. 3: per trip, the mean stepwise reward terms
body stability (``sta``), path safety, goal reaching (``goaldistance``) and travel velocity,
plus the time to goal and the share of fast steps the Rational-Agent was in control; each
panel with the Rational-Agent alone on the same trip as a dashed reference line.

Examples:
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> run = Path(tempfile.mkdtemp())
    >>> _ = (run / "metrics.csv").write_text(
    ...     "trip,return,time_to_goal,rational_fraction,mean_sta\\n1,-5,60,0.1,-0.2\\n"
    ...     "2,-3,,0.05,-0.1\\n")
    >>> _ = (run / "reference.json").write_text(json.dumps({"time_to_goal": 58.0,
    ...                                                     "mean_sta": -0.15}))
    >>> plot_run(run).name
    'meanreward.png'
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

__all__ = ["PANELS", "draw_forest", "plot_run", "read_metrics"]

# (column of metrics.csv, panel title): the paper's four reward panels first
PANELS = [("mean_sta", "body stability (sta)"), ("mean_pathsafety", "path safety"),
          ("mean_goaldistance", "goal reaching (goaldistance)"),
          ("mean_velocity", "travel velocity"), ("time_to_goal", "time to goal (s)"),
          ("rational_fraction", "Rational-Agent in control"), ("return", "trip return")]


def read_metrics(path: str | Path) -> list[dict[str, float | str | None]]:
    """``metrics.csv`` as rows of floats (an empty cell, a trip without a goal, is None; a
    name, the trip's world, stays text)."""

    def value(text: str) -> float | str | None:
        if text in ("", "None"):
            return None
        if text in ("True", "False"):
            return float(text == "True")
        try:
            return float(text)
        except ValueError:
            return text

    with Path(path).open(newline="") as f:
        return [{k: value(v) for k, v in row.items()} for row in csv.DictReader(f)]


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Draws ``meanreward.png`` (or ``out``) for the run in ``run_dir``; returns its path.
    Panels whose column the run does not have (a cart-pole run has no path safety) are
    left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    run_dir = Path(run_dir)
    rows = read_metrics(run_dir / "metrics.csv")
    if not rows:
        raise ValueError(f"{run_dir / 'metrics.csv'} has no trips to plot")
    ref_path = run_dir / "reference.json"
    reference = json.loads(ref_path.read_text()) if ref_path.exists() else {}
    panels = [(k, t) for k, t in PANELS if k in rows[0]]
    cols = 2
    fig, axes = plt.subplots(math.ceil(len(panels) / cols), cols, squeeze=False,
                             figsize=(10, 2.6 * math.ceil(len(panels) / cols)))
    trips = [r["trip"] for r in rows]
    for ax, (key, title) in zip(axes.flat, panels, strict=False):
        points = [(t, r[key]) for t, r in zip(trips, rows, strict=True) if r[key] is not None]
        if points:
            ax.plot(*zip(*points, strict=True), marker="o", markersize=3,
                    label="Learning-Agent")
        missing = [t for t, r in zip(trips, rows, strict=True) if r[key] is None]
        if key == "time_to_goal" and missing:  # trips that never reached it, on the top edge
            top = max([v for _, v in points] + [float(reference.get(key) or 0.0)] or [1.0])
            ax.scatter(missing, [top] * len(missing), marker="x", color="tab:red",
                       label="goal not reached", zorder=3)
        if reference.get(key) is not None:
            ax.axhline(float(reference[key]), color="k", linestyle="--", linewidth=1,
                       label="Rational-Agent alone")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("trip")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    legend: dict[str, object] = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    if legend:
        fig.legend(list(legend.values()), list(legend), loc="upper center", ncol=2, fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    path = Path(out) if out is not None else run_dir / "meanreward.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_forest(ax, world) -> None:
    """A ForestNav forest on the matplotlib axes ``ax``: its trees, leaf-covered holes and
    dead zones (discs ``(x, y, r)`` of :class:`~cogrun.envs.forest.world.World`), home and the
    goal, at equal scale. Paths drawn over it are in the same metres."""
    import matplotlib.pyplot as plt

    for discs, colour, alpha, label in ((world.trees, "forestgreen", 1.0, "tree"),
                                        (world.holes, "saddlebrown", 0.4, "leaf-covered hole"),
                                        (world.dead_zones, "orange", 0.4, "dead zone")):
        for i, (x, y, r) in enumerate(discs):
            ax.add_patch(plt.Circle((x, y), r, color=colour, alpha=alpha,
                                    label=label if i == 0 else None))
    ax.plot(*world.home, "ks", label="home")
    ax.plot(*world.goal, "k*", ms=14, label="goal")
    ax.set_aspect("equal")
