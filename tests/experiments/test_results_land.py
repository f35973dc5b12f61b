"""What of a life's folder lands in git: every file docs/RESULTS.md is built from is tracked, the
checkpoints (and the folder's lock) are not (the repository's .gitignore, asked through
``git check-ignore``)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from cogrun.experiments import Life, run_lives
from cogrun.runtime import RunConfig

ROOT = Path(__file__).resolve().parents[2]
# what a report, RESULTS.md or a resumed experiment reads from a finished life
RESULT_FILES = {"config.yaml", "metrics.csv", "steps.csv", "summary.json", "reference.json",
                "meanreward.png"}


def ignored(paths: list[str]) -> set[str]:
    """The ones of ``paths`` (relative to the repository root) that git would not track."""
    out = subprocess.run(["git", "check-ignore", "--no-index", "--stdin"], cwd=ROOT,
                         input="\n".join(paths), capture_output=True, text=True)
    assert out.returncode in (0, 1), out.stderr  # 1: none of them is ignored
    return set(out.stdout.split())


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                    reason="needs the git checkout")
def test_a_finished_life_lands_and_its_checkpoints_stay_local(tmp_path):
    cfg = RunConfig.from_dict({"env": {"name": "cartpole", "max_steps": 10},
                               "agent": {"hidden": [8]},
                               "replay": {"batch_size": 8, "capacity": 100},
                               "loop": {"trips": 2, "warmup_steps": 4, "learner": "sync",
                                        "record": False}})
    run_lives([Life("m/seed0", cfg)], tmp_path, log=None)
    life = tmp_path / "m" / "seed0"
    files = sorted(str(p.relative_to(life)) for p in life.rglob("*") if p.is_file())
    as_results = {f: f"results/exp/m/seed0/{f}" for f in files}
    skipped = ignored(list(as_results.values()))
    landed = {f for f, p in as_results.items() if p not in skipped}
    local = {f for f, p in as_results.items() if p in skipped}

    assert landed >= RESULT_FILES, f"result files git would not track: {RESULT_FILES - landed}"
    assert local, "the life wrote no checkpoint"
    # the checkpoints, the pointer to the current one and the folder's lock (cogrun.runtime.lock)
    assert all(f in ("LATEST", ".lock") or f.startswith("ckpt-") for f in local), local
    assert all(not f.startswith("ckpt-") for f in landed), landed
    # the experiment's record lands; a command's console log does not
    assert ignored(["results/exp/experiment.json", "results/compare.log"]) == \
        {"results/compare.log"}
