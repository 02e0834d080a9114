"""Seed sweep of the safety-head ladder (tests/test_safety_head_ladder.py; docs/learner.md, "Safety-head ladder").

For every (case, seed): trains DRS-PPO on the safety-only toy through the test's ``train()`` and prints the share of
the fixed high-risk states on which the safety head's arg-max is the hardest legal brake, at init and after every
iteration, the chance levels, and per iteration where the task advantage points (:func:`task_advantage_stats`).
Resumable: finished (case, seed, iterations) rows of ``--out`` are not rerun.

    python benchmarks/safety_head_ladder.py --seeds 0 1 2 3 4 --iterations 8
    python benchmarks/safety_head_ladder.py --summary-only

Cases: ``alpha1`` (alpha forced to 1), ``recipe`` (the yaml's AlphaScheduler) and the negative controls
``<alpha>-task_advantage``, ``<alpha>-detached``, ``<alpha>-shuffled``.
"""
import argparse
import json
import sys
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import torch  # noqa: E402

import test_safety_head_ladder as S  # noqa: E402
from drs_torchrl.contract import Keys  # noqa: E402

ALPHAS = {"alpha1": "one", "recipe": "recipe"}
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "issue24" / "safety_head_ladder.jsonl"
CASES = [f"{a}{'' if c == 'none' else '-' + c}" for a in ALPHAS for c in S.CONTROLS]


def task_advantage_stats(batch, loss) -> dict:
    """Where the (zero-reward) task stream points: the task advantage standardised over the batch's live rows, its
    mean at the obstacle for the hardest brake and for the other legal actions, and at the crash steps; the task
    critic's mean value on live rows."""
    keys, live = loss.tensor_keys, batch[Keys.mask]
    adv, value = batch[keys.advantage].squeeze(-1), batch[keys.value].squeeze(-1)
    z = (adv - adv[live].mean()) / adv[live].std().clamp_min(1e-8)
    at_obstacle = batch["agents", "observation", "node_mask"][..., S.N_AGENTS] & live
    hardest = batch[Keys.action] == S.HARDEST_BRAKE
    other = at_obstacle & ~hardest & batch[Keys.action_mask][..., S.HARDEST_BRAKE]
    crash = batch["next", "agents", "info", "collided"] & live
    mean = lambda x: round(float(z[x].mean()), 3) if x.any() else None  # noqa: E731
    return {"hardest": mean(at_obstacle & hardest), "other": mean(other), "crash": mean(crash),
            "v_mean": round(float(value[live].mean()), 4)}


def run(case: str, seed: int, iterations: int) -> dict:
    alpha, _, control = case.partition("-")
    cfg = S.recipe_config(seed)
    states = S.high_risk_states(cfg)
    curve, task_adv = [], []

    def hook(out, batch, loss, actor):
        curve.append(round(S.safety_head_shares(actor, states)["hardest"], 3))
        task_adv.append(task_advantage_stats(batch, loss))

    r = S.train(ALPHAS[alpha], control or "none", seed=seed, iterations=iterations, hook=hook)
    last = r["logs"][-1]
    return {"case": case, "seed": seed, "iterations": iterations, "n_states": r["n_states"],
            "init": {k: round(v, 4) for k, v in r["init"].items()},
            "final": {k: round(v, 4) for k, v in r["final"].items()}, "curve": curve,
            "learned": list(S.learned(r)), "task_advantage": task_adv,
            "proj_scale_safe": round(float(last["loss/proj_scale_safe"]), 4),
            "entropy_safe": round(float(last["loss/entropy_safe"]), 3), "seconds": round(r["seconds"], 1)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="+", default=CASES, choices=CASES)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=S.ITERATIONS)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--summary-only", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if a.out.is_file():
        for line in a.out.read_text().splitlines():
            r = json.loads(line)
            done[(r["case"], r["seed"], r["iterations"])] = r
    if not a.summary_only:
        for case in a.cases:
            for seed in a.seeds:
                if (case, seed, a.iterations) in done:
                    continue
                r = run(case, seed, a.iterations)
                done[(case, seed, a.iterations)] = r
                with open(a.out, "a") as f:
                    f.write(json.dumps(r) + "\n")
                print(json.dumps(r), flush=True)
    print("| case | iterations | seed | hardest-brake arg-max, init -> after | p_safe(hardest), init -> after "
          "| any brake, init -> after | passes (arg-max, p) | max arg-max share during training | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (case, seed, its), r in sorted(done.items(), key=lambda kv: (CASES.index(kv[0][0]), kv[0][2], kv[0][1])):
        i, f = r["init"], r["final"]
        ok = "/".join("yes" if x else "no" for x in r["learned"])
        print(f"| {case} | {its} | {seed} | {100 * i['hardest']:.1f} -> **{100 * f['hardest']:.1f} %** "
              f"| {i['p_hardest']:.3f} -> {f['p_hardest']:.3f} | {100 * i['brake']:.1f} -> {100 * f['brake']:.1f} % "
              f"| {ok} | {100 * max(r['curve']):.1f} % | {r['seconds']} |")
    if done:
        r = next(iter(done.values()))
        print(f"\n{r['n_states']} high-risk states; chance: hardest brake {100 * r['init']['chance_hardest']:.1f} %, "
              f"any brake {100 * r['init']['chance_brake']:.1f} % (mean share of the legal actions)")


if __name__ == "__main__":
    main()
