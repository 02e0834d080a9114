"""The learnability ladder on the real env: where between "one AV brakes for one lead" and the default task does
learning break?

Rungs (LVEB):

* ``R0``: one AV, only the lead (``background_traffic=False``), the 11 longitudinal actions (``action_set=longitudinal``);
* ``R1``: + steering (all 23 actions);
* ``R2``: + the background traffic;
* ``R3``: two AVs: the default task.

Each (rung, algorithm, seed) trains through the recipe itself (``recipes/ppo.py`` / ``recipes/drs_ppo.py``, a
subprocess, its own defaults plus the rung's overrides), then plays the greedy policy on training-range validation
seeds (900000+, never the evaluation seeds). Resumable: a cell whose ``eval.json`` exists is skipped; ``--jobs 2``
runs two cells at once (one SUMO process each). Writes ``<out>/<cell>/{run/,eval.json,cmd.txt}``, a summary
``<out>/learnability.{md,json}`` and the curves ``<out>/learnability.png``.

    python benchmarks/learnability.py --rungs R0 R1 R2 R3 --algorithms cppo drs_ppo --seeds 0 1 2 --frames 24000
    python benchmarks/learnability.py --summary-only       # re-read the cells, rewrite the table and figure

"Frames to CR <= 5 %" is the first iteration at which the training collision rate (episodes of the sampled policy,
mean over the last 3 iterations) is at or below 5 %; ``-`` if it never is.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNGS = {
    "R0": ["env.n_av=1", "+env.kwargs.background_traffic=false", "+env.kwargs.action_set=longitudinal"],
    "R1": ["env.n_av=1", "+env.kwargs.background_traffic=false"],
    "R2": ["env.n_av=1"],
    "R3": [],
}
RECIPES = {"cppo": "ppo", "drs_ppo": "drs_ppo"}
VALIDATION_BASE = 900000


def cell_name(rung: str, algorithm: str, seed: int) -> str:
    return f"{rung}_{algorithm}_s{seed}"


def run_cell(out: Path, rung: str, algorithm: str, seed: int, frames: int, episodes: int, extra: list[str]) -> dict:
    cell = out / cell_name(rung, algorithm, seed)
    if (cell / "eval.json").is_file():
        return json.loads((cell / "eval.json").read_text())
    cell.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(ROOT / "recipes" / f"{RECIPES[algorithm]}.py"), f"hydra.run.dir={cell / 'run'}",
           f"seed={seed}", f"collector.total_frames={frames}", "logger.backend=csv", "progress=false",
           "eval.episodes=0", *RUNGS[rung], *extra]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    (cell / "cmd.txt").write_text(f"commit {commit.strip()}\n{' '.join(cmd)}\n")
    t0 = time.time()
    with open(cell / "train.log", "w") as log:
        subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, check=True,
                       env={**os.environ, "WANDB_MODE": "offline"})
    wall = time.time() - t0
    ckpt = next((cell / "run").rglob("last.pt"))
    ev = subprocess.run([sys.executable, __file__, "--eval", str(ckpt), str(episodes)], cwd=ROOT,
                        capture_output=True, text=True, check=True)
    summary = json.loads(ev.stdout.strip().splitlines()[-1])
    hist = [json.loads(line) for line in next((cell / "run").rglob("history.jsonl")).read_text().splitlines()]
    curve, elapsed, prev = [], 0.0, 0.0
    for h in hist:  # (frames, training CR, wall seconds so far from the logged frames/s)
        elapsed += (h["frames"] - prev) / max(h.get("time/fps", float("inf")), 1e-9)
        prev = h["frames"]
        curve.append((h["frames"], h.get("train/collision_rate"), round(elapsed, 1)))
    result = {"rung": rung, "algorithm": algorithm, "seed": seed, "frames": frames, "wall_s": round(wall, 1),
              "validation": summary, "curve": curve}
    (cell / "eval.json").write_text(json.dumps(result))
    return result


def evaluate(ckpt: str, episodes: int) -> None:
    import torch

    from drs_torchrl.training import evaluate_checkpoint

    torch.set_num_threads(1)
    seeds = list(range(VALIDATION_BASE, VALIDATION_BASE + episodes))
    res, _ = evaluate_checkpoint(ckpt, seeds=seeds, episodes=episodes, progress=False)
    print(json.dumps({k: v for k, v in res.summary.items() if isinstance(v, (int, float))}))


def first_safe(curve, window: int = 3, threshold: float = 5.0):
    """(frames, elapsed) of the first iteration whose last-``window`` mean training CR is <= ``threshold``."""
    crs = [c for _, c, _ in curve]
    for i in range(window - 1, len(curve)):
        w = [c for c in crs[i - window + 1:i + 1] if c is not None]
        if w and sum(w) / len(w) <= threshold:
            return curve[i][0], curve[i][2]
    return None, None


def summarize(out: Path) -> None:
    import numpy as np

    cells = [json.loads(p.read_text()) for p in sorted(out.glob("*/eval.json"))]
    if not cells:
        print("no finished cells under", out)
        return
    rows, groups = [], {}
    for c in cells:
        groups.setdefault((c["rung"], c["algorithm"]), []).append(c)
    lines = ["| rung | algorithm | seeds | greedy CR % (per seed) | CR per AV % | AS m/s | frames to train CR <= 5 % | wall s |",
             "|---|---|---|---|---|---|---|---|"]
    for (rung, alg), cs in sorted(groups.items()):
        cr = [c["validation"]["cr"] for c in cs]
        cr_av = [c["validation"].get("cr_av", float("nan")) for c in cs]
        speed = [c["validation"]["as"] for c in cs]
        safe = [first_safe(c["curve"])[0] for c in cs]
        lines.append(f"| {rung} | {alg} | {len(cs)} | {np.mean(cr):.1f} ({', '.join(f'{x:.0f}' for x in cr)}) | "
                     f"{np.nanmean(cr_av):.1f} | {np.mean(speed):.1f} | "
                     f"{', '.join('-' if s is None else str(int(s)) for s in safe)} | "
                     f"{np.mean([c['wall_s'] for c in cs]):.0f} |")
        rows.append({"rung": rung, "algorithm": alg, "seeds": [c["seed"] for c in cs], "cr": cr, "cr_per_av": cr_av,
                     "as": speed, "frames_to_safe": safe})
    table = "\n".join(lines)
    (out / "learnability.md").write_text(table + "\n")
    (out / "learnability.json").write_text(json.dumps(rows, indent=1))
    print(table)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rungs = sorted({c["rung"] for c in cells})
    fig, axes = plt.subplots(1, len(rungs), figsize=(4 * len(rungs), 3.2), sharey=True, squeeze=False)
    for ax, rung in zip(axes[0], rungs):
        for c in (c for c in cells if c["rung"] == rung):
            f = [x for x, y, _ in c["curve"] if y is not None]
            y = [y for _, y, _ in c["curve"] if y is not None]
            ax.plot(f, y, color="C0" if c["algorithm"] == "cppo" else "C3", alpha=0.7,
                    label=f"{c['algorithm']} s{c['seed']}")
        ax.set_title(rung)
        ax.set_xlabel("frames (decisions)")
        ax.axhline(5.0, color="k", lw=0.5, ls=":")
        ax.legend(fontsize=6)
    axes[0][0].set_ylabel("training collision rate %")
    fig.tight_layout()
    fig.savefig(out / "learnability.png", dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rungs", nargs="+", default=list(RUNGS), choices=list(RUNGS))
    ap.add_argument("--algorithms", nargs="+", default=list(RECIPES), choices=list(RECIPES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=24000)
    ap.add_argument("--episodes", type=int, default=100, help="greedy validation episodes per cell")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "learnability")
    ap.add_argument("--summary-only", action="store_true")
    ap.add_argument("--no-progress", action="store_true", help="no overall progress bar")
    ap.add_argument("--eval", nargs=2, metavar=("CKPT", "EPISODES"), help=argparse.SUPPRESS)
    ap.add_argument("extra", nargs="*", help="further recipe overrides for every cell, e.g. loss.ratio_mode=hybrid")
    a = ap.parse_args()
    if a.eval:
        return evaluate(a.eval[0], int(a.eval[1]))
    if not a.summary_only:
        from drs_torchrl.evaluation import progress_bar

        cells = [(r, al, s) for r in a.rungs for al in a.algorithms for s in a.seeds]
        bar = progress_bar(len(cells), "learnability", unit="cell", enabled=not a.no_progress)  # one bar, with ETA
        with ThreadPoolExecutor(max(1, a.jobs)) as pool:
            for res in pool.map(lambda c: run_cell(a.out, *c, a.frames, a.episodes, a.extra), cells):
                v = res["validation"]
                bar.write(f"{res['rung']} {res['algorithm']} s{res['seed']}: greedy CR {v['cr']:.1f} % AS "
                          f"{v['as']:.1f} ({res['wall_s']:.0f} s)")
                bar.update(1)
        bar.close()
    summarize(a.out)


if __name__ == "__main__":
    main()
