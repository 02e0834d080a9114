"""The reward-ranking check on many variants per scenario (drs_torchrl.evaluation.ranking): does every crash-free
policy earn more discounted task return from the hazard onset than every crashing one?

    python benchmarks/reward_ranking.py --variants 50 --rewards kit paper --scenarios lveb opi rpc ij
    python benchmarks/reward_ranking.py --variants 50 --rewards paper --crash-penalties flat --scenarios lveb

Validation seeds 900000+ (never the evaluation seeds), 2 AVs, decisions every 0.5 s, gamma 0.9 per second, full
episodes. ``--crash-penalties``: the env's ``crash_penalty`` (``severity``, the env's default: the penalty scaled by
the impact speed; ``flat``: the paper's whole -C0 = -100, what ``+preset=paper`` runs). Prints a table (variants
ranked per AV, worst margin, each policy's crash share and mean return of av_0) and writes
benchmarks/results/reward_ranking.json. Resumable per (reward, crash penalty, scenario).
"""
import argparse, json, time
from pathlib import Path

import numpy as np

from drs_torchrl.evaluation.ranking import RANKING_POLICIES, reward_ranking


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", type=int, default=50)
    ap.add_argument("--scenarios", nargs="+", default=["lveb", "opi", "rpc", "ij"])
    ap.add_argument("--rewards", nargs="+", default=["kit", "paper"])
    ap.add_argument("--crash-penalties", nargs="+", default=["severity"], choices=["severity", "flat"])
    ap.add_argument("--horizon", type=int, default=None, help="0.1 s steps; default the scenario's")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "reward_ranking.json")
    a = ap.parse_args()
    results = json.loads(a.out.read_text()) if a.out.is_file() else {}
    for reward in a.rewards:
        for cp in a.crash_penalties:
            for sc in a.scenarios:
                key = f"{reward}/{cp}/{sc}/{a.variants}"
                if key not in results:
                    t = time.time()
                    kw = {} if a.horizon is None else {"horizon": a.horizon}
                    rows = reward_ranking(sc, range(900000, 900000 + a.variants), reward=reward, crash_penalty=cp, **kw)
                    margins = [m for r in rows for m in r.margins()]
                    results[key] = {
                        "ranked": int(sum(m > 0 for m in margins)), "comparable": len(margins),
                        "worst_margin": float(min(margins)) if margins else None, "wall_s": round(time.time() - t),
                        "policies": {p: {"crash_av0": float(np.mean([r.crashed[p][0] for r in rows])),
                                         "return_av0": float(np.mean([r.returns[p][0] for r in rows]))}
                                     for p in RANKING_POLICIES}}
                    a.out.parent.mkdir(parents=True, exist_ok=True)
                    a.out.write_text(json.dumps(results, indent=1))
                r = results[key]
                pol = ", ".join(f"{p} {100 * v['crash_av0']:.0f}%/{v['return_av0']:.0f}"
                                for p, v in r["policies"].items())
                worst = "-" if r["worst_margin"] is None else f"{r['worst_margin']:.1f}"
                print(f"| {reward} | {cp} | {sc} | {r['ranked']} / {r['comparable']} | {worst} | {pol} |", flush=True)

if __name__ == "__main__":
    main()
