"""What the experiments share: their base configs, the run record, reading a life's results,
confidence intervals and markdown tables."""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from cogrun.experiments.runner import Life
from cogrun.runtime.config import RunConfig
from cogrun.runtime.plots import read_metrics
from cogrun.runtime.presets import apply_preset

__all__ = ["base_config", "ci95", "life_config", "lives_of", "machine", "markdown_table",
           "read_life", "sizes", "write_record"]

# the paper's learner (Table specs), deterministic and resumable, one core per life
FULL = {"loop": {"learner": "sync", "torch_threads": 1, "record": False}}
# minutes, not hours: small networks and short trips (smoke tests, the test suite)
QUICK = {"agent": {"hidden": [32, 32]},
         "replay": {"batch_size": 32, "capacity": 20_000},
         "loop": {"learner": "sync", "torch_threads": 1, "record": False, "warmup_steps": 32}}


def base_config(quick: bool, **sections: dict[str, Any]) -> RunConfig:
    """The experiment's base config (``FULL`` or ``QUICK``) with ``sections`` over it."""
    config = RunConfig().merged(QUICK if quick else FULL)
    return config.merged(sections) if sections else config


def life_config(base: RunConfig, method: str, seed: int, trips: int) -> RunConfig:
    """``base`` with the method's preset, the seed and the life's length."""
    return apply_preset(base, method).merged({"seed": seed, "loop": {"episodes": trips}})


def sizes(size: dict[str, int], seeds: int | None, trips: int | None) -> tuple[int, int]:
    """``(seeds, trips)``: the ones asked for, else the experiment's ``size``."""
    return (size["seeds"] if seeds is None else seeds, size["trips"] if trips is None else trips)


def lives_of(methods: list[str], base: RunConfig, seeds: int, episodes: int) -> list[Life]:
    """One life per method and seed, ``method/seed<k>``, seed by seed (a stopped experiment
    has whole seeds first)."""
    return [Life(f"{method}/seed{seed}", life_config(base, method, seed, episodes))
            for seed in range(seeds) for method in methods]


def machine() -> dict[str, Any]:
    """What ran it, for the record next to every figure: the machine, the versions and the
    commit of the code (with ``+dirty`` when the working tree had changes)."""
    import subprocess

    import torch

    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here,
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True).stdout.strip()
        commit += "+dirty" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "torch": torch.__version__,
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
            "commit": commit}


def write_record(out: Path, experiment: str, sizes: dict[str, Any], *, done: bool) -> None:
    """``experiment.json``: the command line, the machine, when it started and last ran, the
    sizes (the first run's start is kept across resumes)."""
    path = out / "experiment.json"
    record = json.loads(path.read_text()) if path.exists() else {}
    now = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    record.update({"experiment": experiment, "sizes": sizes, "machine": machine(),
                   "command": "cogrun " + " ".join(sys.argv[1:]) if Path(
                       sys.argv[0]).name == "cogrun" else " ".join(sys.argv)})
    record.setdefault("started", now)
    record["last_run"] = now
    record["complete"] = done
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1))


def read_life(folder: Path) -> dict[str, Any]:
    """A life's trips so far (``metrics.csv``), its reference trip and whether it is done."""
    metrics = folder / "metrics.csv"
    rows = read_metrics(metrics) if metrics.exists() else []
    reference = folder / "reference.json"
    config = folder / "config.yaml"
    episodes = RunConfig.load(config).loop.episodes if config.exists() else None
    return {"rows": rows, "reference": json.loads(reference.read_text())
            if reference.exists() else None,
            "episodes": episodes, "done": (folder / "summary.json").exists()}


def ci95(values) -> tuple[float, float]:
    """Mean and the half-width of its 95% confidence interval (Student's t; 0 for one
    value)."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    if x.size == 1:
        return float(x[0]), 0.0
    from scipy.stats import t

    return float(x.mean()), float(t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub markdown table."""
    def cell(value: Any) -> str:
        if value is None:
            return "–"
        if isinstance(value, float):
            return f"{value:.2f}"
        return str(value)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
