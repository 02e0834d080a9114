"""Greedy vs sampled evaluation of the issue-9 final checkpoints (commit 59e3c1c runs) on validation seeds
900000..900099 (never the evaluation seeds). Resumable: one JSON per (run, mode)."""
import json, os, sys, torch
from drs_torchrl.training import evaluate_checkpoint
N = int(os.environ.get("VAL_N", 100))
out_dir = "/work/exp/gvs"
for run in sys.argv[1:]:
    for mode in ("greedy", "sampled"):
        out = os.path.join(out_dir, f"{os.path.basename(run)}_{mode}.json")
        if os.path.exists(out):
            continue
        torch.manual_seed(0)
        res, _ = evaluate_checkpoint(os.path.join(run, "checkpoints", "last.pt"), seeds=list(range(900000, 900000 + N)),
                                     deterministic=(mode == "greedy"), progress=False, overrides={"env.horizon": None})
        json.dump(res.summary, open(out, "w"))
        s = res.summary
        print(f"{os.path.basename(run):16s} {mode:8s} CR={s['cr']:5.1f} CRav={s['cr_av']:5.1f} AS={s['as']:5.2f} arrived={s['arrived']:5.1f}", flush=True)
