"""A resumable sweep of recipe runs, each trained from one frozen tree and scored on greedy validation episodes.

Each run of the plan is ``<arm>_s<seed>``: ``python recipes/<recipe>.py seed=<seed> <overrides...>`` in a frozen copy
of the tree at ``--commit`` (``git archive``, made once under ``<root>/tree_<commit>``), writing to
``<root>/runs/<run>``; then its last checkpoint is evaluated greedily on ``--episodes`` episodes of the validation
seeds (900000 upwards: the training range, never the evaluation seeds; ``--split evaluation``: the scenario's fixed
evaluation seeds, for reporting results that nothing was tuned on) and a row is appended to
``<root>/results.jsonl`` with the run's commit, command, wall time and metrics. A run whose row exists is never redone;
a run with a last checkpoint but no row is only evaluated; a run stopped half-way is started again from scratch (its
directory cleared). So a sweep survives being stopped and started again with the same command. The plan is printed up
front with its estimated hours from the wall times measured so far (per recipe and frame budget), and progress as runs
finish. ``--jobs`` runs that many at a time (2 on the 2-core machine).

Plan files are JSON: ``[{"arm": "tkl05", "recipe": "drs_ppo", "overrides": ["optim.target_kl=0.05"],
"seeds": [0, 1, 2]}, ...]`` (optional ``"label"``: the arm's column in ``--table1``, e.g. ``"DRS-PPO"``); or give one arm on the command line (``--arm``, ``--recipe``, ``--seeds``, overrides
after ``--``).

Examples:
    python benchmarks/sweep.py --root /tmp/sweep --commit HEAD --arm tkl05 --seeds 0 1 2 -- optim.target_kl=0.05
    python benchmarks/sweep.py --root /tmp/sweep --plan plan.json --jobs 2
    python benchmarks/sweep.py --root /tmp/sweep --plan plan.json --dry-run   # the plan and its estimate only
    python benchmarks/sweep.py --root /tmp/sweep --table                      # the results, one line per arm
    python benchmarks/sweep.py --root /tmp/sweep --table1                     # Table I's shape, 95 % CIs over seeds
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VALIDATION_SEED0 = 900000
EVALUATE = """
import json, sys, time
import torch
from drs_torchrl.training.recipe import evaluate_checkpoint
torch.set_num_threads(1)  # as the recipes' torch_threads: 1 (with 2 runs on 2 cores, more threads only contend)
t = time.time()
n, split = int(sys.argv[2]), sys.argv[4]
seeds = range({seed0}, {seed0} + n) if split == "validation" else None  # None: the scenario's evaluation seeds
res, _ = evaluate_checkpoint(sys.argv[1], episodes=n, scenario=sys.argv[3] or None, seeds=seeds, progress=False)
row = {{k: float(v) for k, v in dict(res.summary).items()}}
row["eval_s"] = time.time() - t
print("ROW " + json.dumps(row))
"""


def frozen_tree(root: Path, commit: str) -> tuple[Path, str]:
    """``<root>/tree_<sha>``: the tree of ``commit`` (made once), and the full sha."""
    sha = subprocess.check_output(["git", "rev-parse", commit], cwd=REPO, text=True).strip()
    tree = root / f"tree_{sha[:10]}"
    if not (tree / ".complete").exists():
        shutil.rmtree(tree, ignore_errors=True)
        tree.mkdir(parents=True)
        archive = subprocess.run(["git", "archive", sha], cwd=REPO, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        (tree / ".complete").write_text(sha + "\n")
    return tree, sha


def load_plan(args) -> list[dict]:
    arms = json.loads(Path(args.plan).read_text()) if args.plan else [
        {"arm": args.arm, "recipe": args.recipe, "overrides": args.overrides, "seeds": args.seeds}]
    runs = []
    for arm in arms:
        for seed in arm.get("seeds", [0]):
            runs.append({"run": f"{arm['arm']}_s{seed}", "arm": arm["arm"], "label": arm.get("label", arm["arm"]),
                         "recipe": arm.get("recipe", "drs_ppo"),
                         "seed": int(seed), "overrides": list(arm.get("overrides", [])),
                         "scenario": next((o.split("=", 1)[1] for o in arm.get("overrides", [])
                                           if o.startswith("env.scenario=")), "")})
    names = [r["run"] for r in runs]
    if len(set(names)) != len(names):
        raise SystemExit(f"the plan names a run twice: {sorted(n for n in names if names.count(n) > 1)}")
    return runs


def budget(run: dict) -> str:
    """The key of the per-run time estimate: recipe and frame budget."""
    frames = next((o.split("=", 1)[1] for o in run["overrides"] if o.startswith("collector.total_frames=")), "default")
    return f"{run['recipe']}:{frames}"


def read_results(path: Path) -> dict[str, dict]:
    if not path.exists():
        return {}
    return {row["run"]: row for row in map(json.loads, path.read_text().splitlines()) if row.get("run")}


def estimate(todo: list[dict], done: dict[str, dict], jobs: int, default_s: float) -> float:
    times: dict[str, list[float]] = {}
    for row in done.values():
        if row.get("train_s"):
            times.setdefault(row["budget"], []).append(row["train_s"] + row.get("eval_s", 0.0))
    total = 0.0
    for run in todo:
        seen = times.get(budget(run))
        total += sum(seen) / len(seen) if seen else default_s
    return total / max(jobs, 1)


def execute(run: dict, tree: Path, sha: str, root: Path, python: str, episodes: int, split: str) -> dict:
    out = root / "runs" / run["run"]
    ckpt = out / "checkpoints" / "last.pt"
    cmd = [python, f"recipes/{run['recipe']}.py", f"seed={run['seed']}", *run["overrides"], "eval.episodes=0",
           "logger.backend=csv", "progress=false", f"hydra.run.dir={out}"]
    env = {**os.environ, "PYTHONPATH": str(tree / "src"), "WANDB_MODE": "offline", "MPLBACKEND": "Agg"}
    train_s = None
    if not ckpt.exists():
        shutil.rmtree(out, ignore_errors=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        t = time.time()
        with open(f"{out}.log", "w") as log:
            proc = subprocess.run(["nice", *cmd], cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)
        train_s = time.time() - t
        if proc.returncode != 0 or not ckpt.exists():
            return {**run, "error": f"training exited {proc.returncode}; see {out}.log", "commit": sha}
    ev = subprocess.run([python, "-c", EVALUATE.format(seed0=VALIDATION_SEED0), str(ckpt), str(episodes),
                         run["scenario"], split], cwd=tree, env=env, capture_output=True, text=True)
    rows = [line[4:] for line in ev.stdout.splitlines() if line.startswith("ROW ")]
    if ev.returncode != 0 or not rows:
        return {**run, "error": f"evaluation exited {ev.returncode}: {ev.stderr[-400:]}", "commit": sha}
    history = out / "history.jsonl"
    return {**run, "commit": sha, "command": " ".join(cmd[1:]), "budget": budget(run), "train_s": train_s,
            "episodes": episodes, "split": split,
            "episode_seeds": (f"{VALIDATION_SEED0}-{VALIDATION_SEED0 + episodes - 1}" if split == "validation"
                              else "the scenario's evaluation seeds"),
            "iterations": len(history.read_text().splitlines()) if history.exists() else None, **json.loads(rows[0])}


def trust_stats(history: Path) -> dict[str, float]:
    """The trust-region health of a run from its ``history.jsonl``, over the second half of its iterations: the
    largest approximate KL per iteration of either head (``kl_approx_*``, as the issue measures it), the task
    head's entropy at the end, the largest gradient norm, and the share of optimiser steps in which the safety ball
    acted (mean of ``proj_active_safe``)."""
    if not history.exists():
        return {}
    rows = [json.loads(line) for line in history.read_text().splitlines()]
    half = rows[len(rows) // 2:]
    dual = "loss/kl_approx_task" in rows[-1]  # DRS-PPO's per-head diagnostics, else one policy's (CPPO)
    get = lambda r, k: r.get(f"loss/{k}", float("nan"))  # noqa: E731
    kl = (lambda r: max(get(r, "kl_approx_task"), get(r, "kl_approx_safe"))) if dual else (
        lambda r: get(r, "kl_approx"))
    return {"iterations": len(rows), "kl_max": max(kl(r) for r in half),
            "entropy_task_end": get(rows[-1], "entropy_task" if dual else "entropy"),
            "grad_norm_max": max(get(r, "grad_norm_max") for r in half),
            "safety_ball": sum(get(r, "proj_active_safe") for r in half) / len(half) if dual else float("nan")}


def table(rows: list[dict], root: Path | None = None) -> str:
    """A markdown table of the sweep's results, one line per arm: per-seed CR, then mean CR, CR per AV, AS and
    arrival rate over its seeds (runs that failed are listed as such); with ``root``, a second table of each run's
    trust-region health (:func:`trust_stats`)."""
    arms: dict[str, list[dict]] = {}
    for row in rows:
        arms.setdefault(row["arm"], []).append(row)
    lines = ["| arm | overrides | seeds | CR per seed (%) | CR (%) | CR per AV (%) | AS (m/s) | arrived (%) |",
             "|---|---|---|---|---|---|---|---|"]
    for arm, runs in arms.items():
        runs = sorted(runs, key=lambda r: r["seed"])
        ok = [r for r in runs if "error" not in r]
        mean = lambda k: sum(r[k] for r in ok) / len(ok) if ok else float("nan")  # noqa: E731
        per_seed = " / ".join(f"{r['cr']:.0f}" if "error" not in r else "failed" for r in runs)
        seeds = ", ".join(str(r["seed"]) for r in runs)
        lines.append(f"| {arm} | `{' '.join(runs[0]['overrides']) or '(defaults)'}` | {seeds} | {per_seed} | "
                     f"{mean('cr'):.1f} | {mean('cr_av'):.1f} | {mean('as'):.2f} | {mean('arrived'):.1f} |")
    if root is not None:
        lines += ["", "| run | iterations | max KL per iteration, 2nd half | task (CPPO: policy) entropy at the end | max grad norm, "
                  "2nd half | safety ball active, 2nd half |", "|---|---|---|---|---|---|"]
        for row in sorted(rows, key=lambda r: (r["arm"], r["seed"])):
            t = trust_stats(root / "runs" / row["run"] / "history.jsonl")
            if t:
                lines.append(f"| {row['run']} | {t['iterations']} | {t['kl_max']:.3g} | {t['entropy_task_end']:.3f} | "
                             f"{t['grad_norm_max']:.3g} | "
                             + ("-" if t["safety_ball"] != t["safety_ball"] else f"{100 * t['safety_ball']:.0f} %") + " |")
    return "\n".join(lines)


def table1(rows: list[dict]) -> str:
    """Table I's shape (``recipes/evaluate.py``'s markdown table): one row per (scenario, metric), one column per
    arm label (an arm's ``label``, else its name), each cell the mean and 95 % CI over the arm's seeds."""
    from drs_torchrl.evaluation import aggregate_seeds, markdown_table

    grouped: dict[str, dict[str, list[dict]]] = {}
    for row in rows:
        if "error" not in row:
            grouped.setdefault(row.get("scenario") or "lveb", {}).setdefault(row.get("label") or row["arm"], []).append(row)
    metrics = ("cr", "cr_av", "as", "arrived")
    results = {sc: {label: aggregate_seeds(runs, metrics=metrics) for label, runs in algos.items()}
               for sc, algos in grouped.items()}
    return markdown_table(results, metrics=metrics, decimals=1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--commit", default="HEAD")
    p.add_argument("--plan", help="JSON plan file (a list of arms)")
    p.add_argument("--arm", default="default")
    p.add_argument("--recipe", default="drs_ppo")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes per run")
    p.add_argument("--split", choices=("validation", "evaluation"), default="validation",
                   help="validation: seeds 900000 upwards (for tuning); evaluation: the scenario's fixed evaluation "
                        "seeds (for reporting only, never for choosing)")
    p.add_argument("--python", default=sys.executable)
    p.add_argument("--default-run-s", type=float, default=240.0, help="estimate for a budget never timed yet")
    p.add_argument("--dry-run", action="store_true")
    p.add_argument("--table", action="store_true", help="print the results as a markdown table and exit")
    p.add_argument("--table1", action="store_true", help="print Table I's shape (mean and 95 %% CI over seeds per "
                                                        "scenario and arm label) and exit")
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()

    root = args.root.resolve()
    results = root / "results.jsonl"
    if args.table or args.table1:
        rows = list(read_results(results).values())
        print(table1(rows) if args.table1 else table(rows, root))
        return
    root.mkdir(parents=True, exist_ok=True)
    tree, sha = frozen_tree(root, args.commit)
    done = read_results(results)
    runs = load_plan(args)
    todo = [r for r in runs if r["run"] not in done or "error" in done[r["run"]]]
    hours = estimate(todo, done, args.jobs, args.default_run_s) / 3600
    print(f"sweep at {sha[:10]} ({tree}): {len(runs)} runs, {len(runs) - len(todo)} done, {len(todo)} to go, "
          f"~{hours:.2f} h at {args.jobs} at a time", flush=True)
    for r in todo:
        print(f"  {r['run']:<28} {r['recipe']:<8} {' '.join(r['overrides'])}", flush=True)
    if args.dry_run or not todo:
        return
    with (root / "COMMANDS.txt").open("a") as f:
        f.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(sys.argv)}  (commit {sha})\n")
    t0, finished = time.time(), 0
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(execute, r, tree, sha, root, args.python, args.episodes, args.split) for r in todo]
        for fut in as_completed(futures):
            row = fut.result()
            finished += 1
            with results.open("a") as f:
                f.write(json.dumps(row) + "\n")
            what = row.get("error") or (f"CR {row['cr']:.0f} % (per AV {row['cr_av']:.1f}), AS {row['as']:.2f}, "
                                        f"arrived {row['arrived']:.1f} %, train {row['train_s'] or 0:.0f} s")
            print(f"[{finished}/{len(todo)} {time.time() - t0:.0f} s] {row['run']}: {what}", flush=True)


if __name__ == "__main__":
    main()
