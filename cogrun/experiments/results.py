"""``docs/RESULTS.md`` from the stored result files: every table and figure regenerated from the
life folders, with the command, the machine and the dates that produced them, beside the paper.

The page opens with the targets' table (:mod:`cogrun.experiments.targets`). The analysis (why
an ordering or a number does or does not reproduce, why a target is or is not met) is written
by people in ``docs/results-notes/<experiment>.md`` and ``targets.md``, and included as it is;
everything else is generated.

    cogrun results                     # results/<experiment> -> docs/RESULTS.md
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

from cogrun.experiments import EXPERIMENTS
from cogrun.experiments.targets import scorecard

__all__ = ["write_results"]

TITLES = {"ablation": "Ablation (paper Fig. 6)",
          "comparison": "Comparison with Real-DRL, MPS and RLM (paper Table II)",
          "transfer": "Non-stationary transfer (paper Fig. 4)",
          "cartpole": "Cart-pole, Real-DRL style"}
COMMANDS = {"ablation": "cogrun ablate", "comparison": "cogrun compare",
            "transfer": "cogrun transfer", "cartpole": "cogrun cartpole"}
FIGURES = {"ablation": "ablation.png"}


def _section(name: str, folder: Path, docs: Path, notes: Path) -> list[str]:
    module = EXPERIMENTS[name]
    doc = (module.__doc__ or "").strip().split("\n\n")
    lines = [f"## {TITLES[name]}", "", " ".join(doc[1].split()) if len(doc) > 1 else "", ""]
    lines += [f"**The paper.** {module.PAPER_CLAIM}", ""]
    record_path = folder / "experiment.json"
    if not record_path.exists():
        lines += [f"Not run yet: `{COMMANDS[name]} --jobs 2` writes `{folder}`.", ""]
    else:
        record = json.loads(record_path.read_text())
        m, sizes = record["machine"], record["sizes"]
        packages = "".join(f"{k} {v}, " for k, v in (m.get("versions") or {}).items()
                           if k != "torch" and v)  # (records before 2026-12-16 have none)
        text = module.report(folder)  # the experiment's own report.md, refreshed with the page
        (folder / "report.md").write_text(text + "\n")
        full = module.QUICK_SIZE if sizes.get("quick") else module.FULL_SIZE
        if record.get("complete"):
            state = "complete"
        elif sizes["seeds"] < full["seeds"] or sizes["trips"] < full["trips"]:
            state = (f"**part of it**: {sizes['seeds']} of its {full['seeds']} seeds, "
                     f"{sizes['trips']} of {full['trips']} trips; `{COMMANDS[name]} --jobs 2` "
                     f"runs the rest")
        else:
            state = ("**in progress**: the tables show the trips stored so far; the same "
                     "command continues it")
        lines += [f"- command: `{record['command']}` ({state})",
                  f"- size: {sizes['seeds']} seeds x {sizes['trips']} trips x "
                  f"{len(sizes['methods'])} methods" + (" (**--quick**: a smoke-test size, "
                                                        "not the experiment)"
                                                        if sizes.get("quick") else ""),
                  f"- machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, torch "
                  f"{m['torch']}, {packages}GPU {m['cuda'] or 'none'}; code at commit "
                  + ", then ".join(c or "unknown" for c in record.get("commits")
                                   or [m.get("commit")]),
                  f"- started {record['started']}, last ran {record['last_run']}", "",
                  text, ""]
        figure = FIGURES.get(name)
        if figure and (folder / figure).exists():
            target = docs / "figures" / f"{name}.png"
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(folder / figure, target)
            lines += [f"![{name}](figures/{name}.png)", ""]
    note = notes / f"{name}.md"
    if note.exists():
        lines += [_relink(note.read_text().strip(), os.path.relpath(notes, docs)), ""]
    return lines


def _relink(text: str, prefix: str) -> str:
    """A note's relative links, images (``![..](figure.png)``) and text (``[..](other.md)``),
    written beside the note, made relative to ``docs/`` (``results-notes/figure.png``); URLs,
    absolute paths and ``#anchors`` stay."""
    def fix(match: re.Match) -> str:
        target = match.group(2)
        if "://" in target or target.startswith(("/", "#")):
            return match.group(0)
        return f"{match.group(1)}({Path(prefix, target).as_posix()})"

    return re.sub(r"(!?\[[^\]]*\])\(([^)\s]+)\)", fix, text)


def write_results(results: str | Path = "results", out: str | Path = "docs/RESULTS.md",
                  notes: str | Path | None = None) -> Path:
    """Writes ``out`` from the experiments under ``results`` (and the notes beside ``out``
    in ``results-notes/``); returns its path."""
    results, out = Path(results), Path(out)
    notes = out.parent / "results-notes" if notes is None else Path(notes)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# Results", "",
             f"Generated by `cogrun results` on {time.strftime('%Y-%m-%d')} from the result "
             f"files under `{results}/` (one folder per method and seed: `metrics.csv`, "
             f"`summary.json`, `config.yaml`). Each experiment's command continues it where it "
             f"stopped; rerun `cogrun results` to refresh this page.", ""]
    lines += ["## Against the targets", "",
              "What the stored lives measure against each target the experiments are held to "
              "(`cogrun.experiments.targets`); \"so far\" while an experiment it reads is not "
              "complete.", "", scorecard(results), ""]
    note = notes / "targets.md"
    if note.exists():
        lines += [_relink(note.read_text().strip(), os.path.relpath(notes, out.parent)), ""]
    for name in EXPERIMENTS:
        lines += _section(name, results / name, out.parent, notes)
    out.write_text("\n".join(lines).rstrip() + "\n")
    return out
