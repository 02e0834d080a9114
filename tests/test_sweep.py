"""benchmarks/sweep.py (issues 31 and 32): runs from a frozen tree, scored, recorded with their commit; a run that
is done is never redone; a stopped sweep resumes; a trained but unscored run is only scored."""

import json
import os
import subprocess
import sys
from pathlib import Path

from test_recipes import PPO_TINY, TINY

ROOT = Path(__file__).resolve().parents[1]


def sweep(root, *args):
    env = {**os.environ, "WANDB_MODE": "offline", "PYTHONWARNINGS": "ignore"}
    root.mkdir(parents=True, exist_ok=True)
    plan = root / "plan.json"
    overrides = [o for o in [*TINY, *PPO_TINY] if not o.startswith(("eval.episodes", "progress", "logger"))]
    plan.write_text(json.dumps([{"arm": "tiny", "recipe": "ppo", "overrides": overrides, "seeds": [0]}]))
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sweep.py"), "--root", str(root), "--plan",
                           str(plan), "--episodes", "2", "--jobs", "1", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc.stdout


def test_a_sweep_records_its_runs_and_never_redoes_one(tmp_path):
    root = tmp_path / "sweep"
    out = sweep(root)
    assert "1 runs, 0 done, 1 to go" in out
    rows = [json.loads(line) for line in (root / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and "error" not in rows[0], rows
    row = rows[0]
    sha = subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=ROOT, text=True).strip()
    assert row["commit"] == sha and row["run"] == "tiny_s0" and row["episodes"] == 2 and row["iterations"] == 2
    assert 0.0 <= row["cr"] <= 100.0 and row["train_s"] > 0 and "recipes/ppo.py seed=0" in row["command"]
    assert (root / f"tree_{sha[:10]}" / ".complete").read_text().strip() == sha  # trained from the frozen copy
    log = root / "runs" / "tiny_s0.log"
    stamp = log.stat().st_mtime_ns

    out = sweep(root)  # done: nothing is run again
    assert "1 runs, 1 done, 0 to go" in out
    assert log.stat().st_mtime_ns == stamp and len((root / "results.jsonl").read_text().splitlines()) == 1

    # trained but not scored (a sweep stopped during the evaluation): only the evaluation runs again
    (root / "results.jsonl").write_text("")
    sweep(root)
    assert log.stat().st_mtime_ns == stamp
    rescored = [json.loads(line) for line in (root / "results.jsonl").read_text().splitlines()]
    assert len(rescored) == 1 and rescored[0]["cr"] == row["cr"] and rescored[0]["train_s"] is None

    table = sweep(root, "--table")
    assert "| tiny |" in table and "| tiny_s0 | 2 |" in table
    assert "| Scenario | Metric | tiny |" in sweep(root, "--table1") and f"| LVEB | CR | {row['cr']:.1f} |" in sweep(
        root, "--table1")
