"""Experiments: the paper's, reproducible: the ablation, the comparison with Real-DRL / RLM /
MPS, the non-stationary transfer and the cart-pole study. Layer 7 of 8 (safety → replay →
modules → navigation → envs → runtime → **experiments** → cli): an experiment is a list of
lives (:class:`Life`, a folder and a :class:`~cogrun.runtime.RunConfig`), each driven by
``RuntimeLife.iter_trips()``.

Each experiment module (:mod:`~cogrun.experiments.ablation`,
:mod:`~cogrun.experiments.comparison`, :mod:`~cogrun.experiments.transfer`,
:mod:`~cogrun.experiments.cartpole`) lists its lives (methods from
:mod:`cogrun.runtime.presets` × seeds) and reports on them from the stored life folders.
:func:`run_experiment` runs one: resumable (one folder per method and seed; what is done is
skipped), ``jobs`` lives at a time here or each life a task on Ray (``backend="ray"``),
``quick`` for a smoke-test size. It writes ``report.md``
(the tables) and the figures in the output folder, and ``experiment.json`` (the command, the
machine, the dates, the sizes). ``cogrun results`` (:mod:`cogrun.experiments.results`)
assembles ``docs/RESULTS.md`` from them.

    cogrun ablate --jobs 2             # results/ablation
    cogrun compare --quick --out /tmp/compare
    cogrun compare --backend ray --address auto   # each life a task on a Ray cluster
"""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType
from typing import Any

from cogrun.experiments import ablation, cartpole, comparison, transfer
from cogrun.experiments.common import machine, version_drift, write_record
from cogrun.experiments.runner import Life, check_backend, run_lives
from cogrun.runtime.errors import ConfigError, check_count

__all__ = ["EXPERIMENTS", "Life", "run_experiment", "run_lives"]

EXPERIMENTS: dict[str, ModuleType] = {m.NAME: m for m in (ablation, comparison, transfer,
                                                           cartpole)}


def run_experiment(name: str, out: str | Path, *, quick: bool = False, jobs: int | None = None,
                   seeds: int | None = None, trips: int | None = None,
                   backend: str = "local", address: str | None = None,
                   results: str = "shared", gpus: float = 0.0, log: Any = print) -> str:
    """Runs (or continues) experiment ``name`` in ``out``; returns its report (markdown),
    also written to ``out/report.md``. ``jobs``, ``backend``, ``address``, ``results`` and
    ``gpus`` say where the lives run (:func:`~cogrun.experiments.runner.run_lives`): checked
    before anything is written, so a Ray address where no cluster answers fails at once."""
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; experiments: {sorted(EXPERIMENTS)}")
    for label, value in (("seeds", seeds), ("trips", trips)):
        check_count(value, label, 1, optional=True)
    check_backend(backend, jobs, address, results, gpus)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} is a file: an experiment's output is a folder (pick another)")
    module = EXPERIMENTS[name]
    lives = module.lives(quick=quick, seeds=seeds, trips=trips)
    size = module.QUICK_SIZE if quick else module.FULL_SIZE
    sizes = {"quick": quick, "seeds": seeds or size["seeds"], "trips": trips or size["trips"],
             "methods": module.METHODS, "lives": len(lives)}
    ran = machine()  # the code this command runs: its commit now, not when it ends
    record = out / "experiment.json"
    drift = version_drift(json.loads(record.read_text()), ran["versions"]) \
        if record.exists() else []
    if drift and log is not None:
        log(f"warning: {out} was last run with other package versions ({', '.join(drift)}); "
            "its new lives will not be the same computation as its stored ones "
            "(`make install` installs the versions of constraints.txt)")
    write_record(out, name, sizes, done=False, ran=ran)
    summaries = run_lives(lives, out, jobs=jobs, backend=backend, address=address,
                          results=results, gpus=gpus, log=log)
    text = module.report(out)
    (out / "report.md").write_text(text + "\n")
    # complete only at the experiment's own size (fewer seeds or trips is a part of it) and
    # with no life left to another process still running it
    write_record(out, name, sizes, done=sizes["seeds"] >= size["seeds"]
                 and sizes["trips"] >= size["trips"]
                 and not any("busy" in s for s in summaries), ran=ran)
    return text
