"""Success rates of the learning ladder (tests/test_learning_ladder.py's toy, trained through the recipes' own
config, Run and update) over seeds, for CPPO and DRS-PPO variants. Resumable: finished (variant, seed) pairs in the
output file are skipped.

    python benchmarks/ladder_rates.py --seeds 0 1 2 3 4 5 6 7 8 9 --variants cppo drs_paper drs_hybrid_none
    python benchmarks/ladder_rates.py --summary-only

A seed succeeds when the greedy policy's success share on the 100 fixed evaluation episodes is >= 0.95.
"""
import argparse, json, sys, time, warnings
from pathlib import Path
warnings.filterwarnings("ignore")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import torch
import test_learning_ladder as L

#: name -> (algorithm, iterations, recipe-config overrides)
VARIANTS = {
    "cppo": ("cppo", 55, []),
    "drs_paper": ("drs_ppo", 25, ["loss.ratio_mode=paper", "loss.head_weights=alpha"]),
    "drs_paper_none": ("drs_ppo", 25, ["loss.ratio_mode=paper", "loss.head_weights=none"]),
    "drs_hybrid_alpha": ("drs_ppo", 25, ["loss.ratio_mode=hybrid", "loss.head_weights=alpha"]),
    "drs_hybrid_none": ("drs_ppo", 25, ["loss.ratio_mode=hybrid", "loss.head_weights=none"]),
    "drs_paper_55": ("drs_ppo", 55, ["loss.ratio_mode=paper", "loss.head_weights=alpha"]),
    "drs_hybrid_none_55": ("drs_ppo", 55, ["loss.ratio_mode=hybrid", "loss.head_weights=none"]),
    "drs_broken_safety": ("drs_ppo", 25, ["loss.ratio_mode=hybrid", "loss.head_weights=none", "BREAK_SAFETY"]),
    "drs_fixed_c12": ("drs_ppo", 25, ["projection.max_norm=12.0"]),
}

def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", nargs="+", default=["cppo", "drs_paper", "drs_hybrid_none"], choices=list(VARIANTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=list(range(5)))
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "ladder_rates.jsonl")
    ap.add_argument("--summary-only", action="store_true")
    ap.add_argument("--no-progress", action="store_true", help="no overall progress bar")
    a = ap.parse_args()
    torch.set_num_threads(1)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if a.out.is_file():
        for line in a.out.read_text().splitlines():
            r = json.loads(line); done[(r["variant"], r["seed"])] = r
    if not a.summary_only:
        from drs_torchrl.evaluation import progress_bar

        todo = [(v, s) for v in a.variants for s in a.seeds if (v, s) not in done]
        bar = progress_bar(len(todo), "ladder rates", unit="seed", enabled=not a.no_progress)  # one bar, with ETA
        for v, s in todo:
            alg, iters, over = VARIANTS[v]
            t = time.time()
            patch = L.break_safety_stream if "BREAK_SAFETY" in over else None
            actor, logs = L.train(alg, iters, seed=s, overrides=[o for o in over if o != "BREAK_SAFETY"],
                                  patch_loss=patch)
            res = L.score(alg, actor)
            r = {"variant": v, "seed": s, "iterations": iters, "overrides": over, **res,
                 "entropy": logs[-1].get("loss/entropy"), "wall_s": round(time.time() - t, 1)}
            done[(v, s)] = r
            with open(a.out, "a") as f:
                f.write(json.dumps(r) + "\n")
            bar.write(json.dumps(r))
            bar.update(1)
        bar.close()
    by = {}
    for (v, s), r in sorted(done.items()):
        by.setdefault(v, []).append(r)
    print("| variant | seeds solved (success >= 0.95) | success per seed |")
    print("|---|---|---|")
    for v, rs in by.items():
        ok = sum(r["success"] >= 0.95 for r in rs)
        per_seed = ", ".join("s%d: %.2f" % (r["seed"], r["success"]) for r in rs)
        print(f"| {v} | {ok} / {len(rs)} | {per_seed} |")

if __name__ == "__main__":
    main()
