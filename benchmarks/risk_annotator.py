"""Cost of the DCZ risk annotation per environment step, as a fraction of the native env's own step, in one run.

For each configuration (number of AVs x ``max_nodes``) a native :class:`~drs_torchrl.envs.MASCSEnv` (libsumo) is
stepped with a masked random policy. Each step, in the same process and on the same data, we time

* ``env``: ``env.step(td)`` of the bare env (SUMO step, bicycle model, masks, observation building);
* ``dcz``: ``DCZRiskAnnotator(ttc_mask_threshold=1.2)`` + ``AlphaScheduler`` on that step's ``"next"`` data (what
  ``TransformedEnv`` runs after every step: TTC to every vehicle, PET to every pedestrian, events, risk, alpha and
  constraint (e));
* ``dcz_b8``: the same transforms once on a stack of 8 such steps (what ``TransformedEnv(ParallelEnv(8, ...), ...)``
  runs per batched step), divided by 8: the per-env-step cost when the transform sits on a batched env.

Run: ``python benchmarks/risk_annotator.py [--scenario lveb] [--steps 400]``.
Prints median microseconds per step and the ratios dcz / env and dcz_b8 / env (target <= 0.25).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.envs.utils import step_mdp

from drs_torchrl.envs import MaskedRandomPolicy, make_env
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator


def measure(scenario: str, n_av: int, max_nodes: int, steps: int, seed: int = 0) -> tuple[float, float, float]:
    """Median (env step, annotation, batched annotation per step) times in microseconds over ``steps`` steps."""
    env = make_env(scenario, n_av=n_av, seed=seed, max_nodes=max_nodes)
    ann = DCZRiskAnnotator(ttc_mask_threshold=1.2)
    sched = AlphaScheduler()
    policy = MaskedRandomPolicy(seed=seed)
    t_env, t_dcz, t_b8, window = [], [], [], []
    td = env.reset()
    for i in range(steps + 20):
        td = policy(td)
        t0 = time.perf_counter()
        td = env.step(td)
        t1 = time.perf_counter()
        nxt = td["next"]
        t2 = time.perf_counter()
        sched._call(ann._call(nxt))
        t3 = time.perf_counter()
        if i >= 20:  # warm-up
            t_env.append(t1 - t0)
            t_dcz.append(t3 - t2)
            window.append(nxt.clone())
            if len(window) == 8:
                batch = torch.stack(window)
                t4 = time.perf_counter()
                sched._call(ann._call(batch))
                t_b8.append((time.perf_counter() - t4) / 8)
                window = []
        td = step_mdp(td)
        if td["done"].any():
            td = env.reset()
    env.close()
    return statistics.median(t_env) * 1e6, statistics.median(t_dcz) * 1e6, statistics.median(t_b8) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="lveb")
    parser.add_argument("--steps", type=int, default=400)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"scenario={args.scenario} steps={args.steps} (median us per step, one process, 1 torch thread)")
    print(f"{'n_av':>4} {'nodes':>5} {'env_us':>9} {'dcz_us':>9} {'dcz/env':>8} {'dcz_b8_us':>10} {'b8/env':>7}")
    for n_av in (2, 4):
        for max_nodes in (16, 32):
            env_us, dcz_us, b8_us = measure(args.scenario, n_av, max_nodes, args.steps)
            print(f"{n_av:>4} {max_nodes:>5} {env_us:>9.1f} {dcz_us:>9.1f} {dcz_us / env_us:>8.3f} {b8_us:>10.1f} "
                  f"{b8_us / env_us:>7.3f}")


if __name__ == "__main__":
    main()
