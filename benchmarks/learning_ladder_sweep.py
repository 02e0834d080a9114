"""Seed sweep of the learning ladder (docs/learner.md, "Learning ladder"): one training + greedy evaluation per call.

Usage: python benchmarks/learning_ladder_sweep.py '{"alg": "cppo", "iters": 55, "seed": 1, "old": true, "env": {...}}'
(alg: cppo | drs_ppo; gamma: per-step discount; env: BrakeOrCrashEnv kwargs; every: log stride; overrides: Hydra
overrides of the recipe config, e.g. ["loss.ratio_mode=hybrid", "loss.head_weights=none"]; progress: false hides
the progress bar over the iterations). It trains through the
recipes' own config, Run and update (tests/test_learning_ladder.py's train()).
Prints per-iteration batch statistics (dead share, live/dead advantages and values, collisions) and the result.
"""
import sys, time, json, warnings
from pathlib import Path
warnings.filterwarnings("ignore")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import torch
import test_learning_ladder as L
torch.set_num_threads(1)

def hook_stats(rec):
    def hook(out, batch, loss, actor):
        m = batch["agents", "mask"]
        adv = batch.get(("agents", "advantage"), batch.get("advantage", None))
        v = batch.get(("agents", "state_value"), None)
        d = {"dead": round(out["dead_share"], 3), "succ_train": None}
        if adv is not None:
            a = adv.squeeze(-1)
            live, dead = a[m], a[~m]
            d.update(adv_live_mean=float(live.mean()), adv_live_std=float(live.std()),
                     adv_dead_mean=float(dead.mean()) if dead.numel() else 0.0,
                     adv_all_mean=float(a.mean()), adv_all_std=float(a.std()))
        if v is not None:
            vv = v.squeeze(-1)
            d.update(v_live=float(vv[m].mean()), v_dead=float(vv[~m].mean()) if (~m).any() else 0.0)
        info = batch["next", "agents", "info"]
        d["coll"] = int(info["collided"].sum()); d["arr"] = int(info["arrived"].sum())
        for k in ("loss/entropy", "loss/explained_variance"):
            if k in out: d[k.split("/")[1]] = float(out[k])
        rec.append(d)
    return hook

def run(alg, iters, seed, env_kwargs, progress=True, **kw):
    from drs_torchrl.evaluation import progress_bar

    rec = []
    bar = progress_bar(iters, f"{alg} s{seed}", unit="it", enabled=progress)  # one bar over the iterations, with ETA
    stats = hook_stats(rec)

    def hook(*args):
        stats(*args)
        bar.update(1)

    t = time.time()
    actor, logs = L.train(alg, iters, seed=seed, env_kwargs=env_kwargs, hook=hook, **kw)
    bar.close()
    tt = time.time() - t
    res = L.score(alg, actor, env_kwargs)
    return res, tt, rec

if __name__ == "__main__":
    cfg = json.loads(sys.argv[1])
    alg = cfg["alg"]; kw = {}
    if "gamma" in cfg: kw["gamma"] = cfg["gamma"]
    kw["overrides"] = cfg.get("overrides", [])  # recipe-config overrides, e.g. ["loss.ratio_mode=hybrid"]
    res, tt, rec = run(alg, cfg["iters"], cfg["seed"], cfg.get("env"), progress=cfg.get("progress", True), **kw)
    every = cfg.get("every", 5)
    for i, d in enumerate(rec):
        if i % every == every - 1 or i == 0:
            print(i + 1, {k: (round(v, 2) if isinstance(v, float) else v) for k, v in d.items()})
    print("RESULT", json.dumps(cfg), res, f"{tt:.1f}s")
