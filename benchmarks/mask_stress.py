"""The action mask's guarantees under random legal play in the real env (issue 25): per cell (scenario x AV count),
masked random actions with steering weighted up (``--steer-weight``, default 6: more lateral motion than uniform),
decision interval 1 (every mask evaluation is a decision), fresh seeds; every step counts

* ``stuck``: AV rows whose constraints (a)-(d), (f) allow nothing (the fallback of ``action_mask`` was needed);
* ``backup_illegal``: AV rows where the backup manoeuvre's first action (``masks.backup_action``) is not legal;
* ``off_road``: AVs that left the road after a legal action;
* ``av_av_beside``: AV-AV contacts with neither AV's partner ahead (``collided_ahead`` False for both: a side
  contact; rear-ends, one AV's partner ahead, are counted apart as ``av_av_rear``, the mask does not promise to
  prevent them);

and the CPU ms per step. Usage::

    PYTHONPATH=$PWD/src python benchmarks/mask_stress.py --episodes 30 --first-seed 100
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import drs_torchrl.envs.core as core
from drs_torchrl.contract import NodeKind
from drs_torchrl.envs import masks as M
from drs_torchrl.envs.core import MASCSSimulation


def run_cell(scenario: str, n_av: int, seeds, steer_weight: float) -> dict:
    stats = dict(scenario=scenario, n_av=n_av, episodes=0, steps=0, stuck=0, backup_illegal=0, off_road=0,
                 av_av_beside=0, av_av_rear=0)
    plain = M.action_mask

    def counting(ms, live, n, constraints):  # the env's own mask, counted
        mask = plain(ms, live, n, constraints)
        if len(live):
            ok = np.ones((len(live), 23), dtype=bool)
            for c in constraints:
                ok &= M.CONSTRAINT_FNS[c](ms)
            stats["stuck"] += int((~ok.any(1)).sum())
            stats["backup_illegal"] += int((~ok[np.arange(len(live)), M.backup_action(ms)]).sum())
        return mask

    core.action_mask = counting
    sim = MASCSSimulation(scenario, n_av=n_av)
    t0 = time.process_time()
    try:
        for seed in seeds:
            rng = np.random.default_rng(seed + 12345)
            sim.reset(seed=seed)
            stats["episodes"] += 1
            while sim.alive.any() and sim.t < sim.horizon:
                w = np.where(sim._mask, 1.0, 0.0)
                w[:, 11:] *= steer_weight
                act = np.array([rng.choice(23, p=w[i] / w[i].sum()) for i in range(n_av)])
                alive = sim.alive.copy()
                r = sim.step(act)
                stats["steps"] += 1
                stats["off_road"] += int((r.info["off_road"] & alive).sum())
                avav = r.info["collided"] & alive & (r.info["collided_with"] == NodeKind.AV)
                if avav.any():
                    rear = r.info["collided_ahead"][avav].any()
                    stats["av_av_rear" if rear else "av_av_beside"] += 1
    finally:
        sim.close()
        core.action_mask = plain
    stats["cpu_ms_per_step"] = round(1000 * (time.process_time() - t0) / max(stats["steps"], 1), 2)
    return stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["lveb", "opi", "rpc", "ij"])
    ap.add_argument("--n-avs", nargs="+", type=int, default=[2, 4])
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--steer-weight", type=float, default=6.0)
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    rows = [run_cell(s, n, seeds, args.steer_weight) for s in args.scenarios for n in args.n_avs]
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in keys) + " |")
    total = {k: sum(r[k] for r in rows) for k in ("episodes", "steps", "stuck", "backup_illegal", "off_road",
                                                   "av_av_beside", "av_av_rear")}
    print("total", total)


if __name__ == "__main__":
    main()
