"""How often the DRS-PPO norm projection acts, read from finished runs' history.jsonl (issue 24, item 1).

    python benchmarks/projection_activity.py outputs/drs_ppo_lveb_s0_* outputs/drs_ppo_ij_s0_*
    python benchmarks/projection_activity.py --per-iteration outputs/drs_ppo_lveb_s0_* > lveb.jsonl

Prints one Markdown row per run directory: the scenario (eval.json, else the directory name), the share of the
optimiser steps of the second half of training in which each ball acted (the mean of the per-iteration shares
``loss/proj_active_task`` / ``loss/proj_active_safe``: every iteration takes the same number of steps, less any
skipped ones), the first iteration in which each acted, the final norms against the bounds (``norm/*`` after the
last iteration's projection, ``loss/proj_bound_*``), the norms' growth over the initial bound ratio, and the final
evaluation's CR / AS / arrival rate (eval.json). Runs from before ``loss/proj_active_*`` existed show the share as
"n/a" unless no ball ever acted (every ``loss/proj_scale_*`` exactly 1: share 0).
"""
import argparse
import json
from pathlib import Path


def history(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines() if line.strip()]
    return [r for r in rows if "iteration" in r and "loss/proj_bound_task" in r]


def share(rows: list[dict], head: str) -> float | None:
    key = f"loss/proj_active_{head}"
    if all(key in r for r in rows):
        return sum(r[key] for r in rows) / len(rows)
    if all(r[f"loss/proj_scale_{head}"] == 1.0 for r in rows):  # mean scale 1.0 exactly: it never acted
        return 0.0
    return None


def first_active(rows: list[dict], head: str) -> int | None:
    for r in rows:
        if r.get(f"loss/proj_active_{head}", 1.0 if r[f"loss/proj_scale_{head}"] < 1.0 else 0.0) > 0:
            return int(r["iteration"])
    return None


def summary(run_dir: Path) -> dict:
    rows = history(run_dir)
    if not rows:
        raise SystemExit(f"{run_dir}: no iteration rows with loss/proj_* in history.jsonl (not a DRS-PPO run?)")
    second = [r for r in rows if r["iteration"] > len(rows) / 2]
    last = rows[-1]
    ev = json.loads((run_dir / "eval.json").read_text()) if (run_dir / "eval.json").exists() else {}
    return {
        "run": run_dir.name, "scenario": ev.get("scenario", run_dir.name.split("_")[2]), "iterations": len(rows),
        **{f"share_{h}": share(second, h) for h in ("task", "safe")},
        **{f"first_{h}": first_active(rows, h) for h in ("task", "safe")},
        "norm_task": last["norm/task_actor"], "bound_task": last["loss/proj_bound_task"],
        "norm_safe": last["norm/safety_actor"], "bound_safe": last["loss/proj_bound_safe"],
        "max_norm_task": max(r["loss/proj_norm_task"] for r in rows),
        "max_norm_safe": max(r["loss/proj_norm_safe"] for r in rows),
        "eval": ev.get("summary", {}),
    }


def _pct(x):
    return "n/a" if x is None else f"{100 * x:.1f} %"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (with history.jsonl)")
    ap.add_argument("--json", action="store_true", help="one JSON object per run instead of the table")
    ap.add_argument("--per-iteration", action="store_true",
                    help="one JSON object per run and iteration: norms before the projection, shares, bounds")
    a = ap.parse_args()
    if a.per_iteration:
        keys = [f"loss/proj_{k}_{h}" for k in ("norm", "active", "bound") for h in ("task", "safe")]
        for r in a.runs:
            for row in history(r):
                print(json.dumps({"run": r.name, "iteration": int(row["iteration"]),
                                  **{k[len("loss/proj_"):]: row[k] for k in keys if k in row}}))
        return
    out = [summary(r) for r in a.runs]
    if a.json:
        for s in out:
            print(json.dumps(s))
        return
    print("| scenario | safety acts, 2nd half | task acts, 2nd half | first acted (task / safety) | final norm / bound "
          "task | final norm / bound safety | eval CR / AS / arrived |")
    print("|---|---|---|---|---|---|---|")
    for s in out:
        ev = s["eval"]
        evs = (f"{ev['cr']:.1f} % (per AV {ev.get('cr_av', float('nan')):.1f} %) / {ev['as']:.2f} / "
               f"{ev.get('arrived', float('nan')):.1f} %" if "cr" in ev and "as" in ev else "n/a")
        first = " / ".join("never" if s[f"first_{h}"] is None else f"it. {s[f'first_{h}']}" for h in ("task", "safe"))
        print(f"| {s['scenario']} | {_pct(s['share_safe'])} | {_pct(s['share_task'])} | {first} | "
              f"{s['norm_task']:.2f} / {s['bound_task']:.2f} | {s['norm_safe']:.2f} / {s['bound_safe']:.2f} | {evs} |")


if __name__ == "__main__":
    main()
