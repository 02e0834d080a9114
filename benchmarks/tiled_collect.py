"""Collection throughput of the DRS-PPO recipe's env with K worlds in one SUMO simulation, against one world.

For each ``K`` in ``--worlds`` (``1`` = today's :class:`~drs_torchrl.envs.torchrl_env.MASCSEnv` on the scenario's own
net; ``K > 1`` = :class:`~drs_torchrl.envs.tiled_env.MASCSTiledEnv`), the recipe's training env (``make_env_factory``
of ``recipes/config/drs_ppo.yaml``: DCZ annotator, alpha scheduler, action mask, ``env.train_horizon``) is collected
from by an in-process TorchRL ``Collector`` with the recipe's DRS actor (one policy forward per step for all worlds'
agents), ``frames_per_batch = K * decisions per training episode`` and ``reset_at_each_iter``, after one untimed
warm-up batch. Reported per row: CPU ms (``time.process_time``: this process, SUMO included, since libsumo runs
in it) per frame and per *valid* frame (a frame of a world still in its episode; finished worlds idle until the
batch ends), wall frames/s, the idle share, and the CPU ratio to ``K = 1`` (the first row), all measured in this one
process, one row after the other.

``--env-only`` measures the simulation alone instead (no TorchRL, no policy: :class:`~drs_torchrl.envs.core.MASCSSimulation`
for ``K = 1``, :class:`~drs_torchrl.envs.worlds.TiledSimulation` for ``K > 1``, seeded random legal actions, the recipe's
``decision_interval`` and training horizon, ``--episodes`` world-episodes per row): CPU ms per world-decision with the
reset of all worlds timed apart.

Usage::

    python benchmarks/tiled_collect.py                       # LVEB, K = 1 4 16, 3 batches each
    python benchmarks/tiled_collect.py --scenario ij --worlds 1 8 --batches 4
    python benchmarks/tiled_collect.py --env-only --worlds 1 4 16 64 --episodes 64
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def measure(scenario: str, k: int, batches: int, overrides: list[str]) -> dict:
    from torchrl.collectors import Collector

    from drs_torchrl.training import build_policy, make_env_factory
    from drs_torchrl.training.config import compose_recipe

    cfg = compose_recipe("drs_ppo", [f"env.scenario={scenario}", *overrides], REPO / "recipes" / "config")
    torch.manual_seed(0)
    actor, _ = build_policy("drs_ppo", cfg)
    factory = make_env_factory(cfg, "drs_ppo", training=True)
    factory.env_kwargs["num_worlds"] = k
    env = factory()
    env.set_seed(0)
    sim = env.base_env.sim
    world = sim.worlds[0] if k > 1 else sim
    per_episode = math.ceil(world.horizon / world.decision_interval)
    col = Collector(env, actor, frames_per_batch=k * per_episode, total_frames=k * per_episode * (batches + 1),
                    reset_at_each_iter=True, auto_register_policy_transforms=False)
    it = iter(col)
    next(it)  # warm-up
    frames = valid = 0
    c0, w0 = time.process_time(), time.perf_counter()
    for batch in it:
        frames += batch.numel()
        valid += int(batch["agents", "mask"].any(-1).sum())
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    col.shutdown()
    env.close()
    return {"K": k, "frames": frames, "cpu_ms_frame": 1e3 * cpu / frames, "cpu_ms_valid": 1e3 * cpu / max(valid, 1),
            "wall_fps": frames / wall, "valid_fps": valid / wall, "idle": 1 - valid / frames}


def measure_env(scenario: str, k: int, episodes: int) -> dict:
    import numpy as np

    from drs_torchrl.envs.core import MASCSSimulation
    from drs_torchrl.envs.worlds import TiledSimulation

    kw = dict(n_av=2, decision_interval=5, horizon=140)  # the recipe's decisions and training horizon
    rng = np.random.default_rng(0)
    legal = lambda mask: np.array([rng.choice(np.flatnonzero(row)) for row in mask])  # noqa: E731
    step_cpu = reset_cpu = 0.0
    decisions = 0
    if k == 1:
        sim = MASCSSimulation(scenario, **kw)
        for ep in range(episodes):
            c0 = time.process_time()
            sim.reset(seed=ep)
            reset_cpu += time.process_time() - c0
            while sim.alive.any() and sim.t < sim.horizon:
                a = legal(sim._mask)
                c0 = time.process_time()
                sim.step(a)
                step_cpu += time.process_time() - c0
                decisions += 1
    else:
        sim = TiledSimulation(scenario, num_worlds=k, **kw)
        for it in range(max(1, episodes // k)):
            c0 = time.process_time()
            sim.reset(seeds=[it * k + j for j in range(k)])
            reset_cpu += time.process_time() - c0
            while sim.active.any():
                a = np.zeros((k, 2), dtype=np.int64)
                for j in np.flatnonzero(sim.active):
                    a[j] = legal(sim.worlds[j]._mask)
                n = int(sim.active.sum())
                c0 = time.process_time()
                sim.step(a)
                step_cpu += time.process_time() - c0
                decisions += n
    sim.close()
    return {"K": k, "decisions": decisions, "step_ms": 1e3 * step_cpu / decisions,
            "reset_ms": 1e3 * reset_cpu / decisions}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="lveb")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--batches", type=int, default=3)
    ap.add_argument("--env-only", action="store_true", help="the simulation alone, CPU ms per world-decision")
    ap.add_argument("--episodes", type=int, default=64, help="--env-only: world-episodes per row")
    ap.add_argument("overrides", nargs="*", help="recipe overrides, e.g. env.n_av=4")
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.env_only:
        rows = [measure_env(a.scenario, k, a.episodes) for k in a.worlds]
        print(f"| scenario | K | world-decisions | CPU ms / world-decision (step) | reset ms / world-decision | "
              f"step ratio to K={rows[0]['K']} |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {a.scenario} | {r['K']} | {r['decisions']} | {r['step_ms']:.2f} | {r['reset_ms']:.3f} | "
                  f"{r['step_ms'] / rows[0]['step_ms']:.2f} |")
        return
    rows = [measure(a.scenario, k, a.batches, a.overrides) for k in a.worlds]
    base = rows[0]["cpu_ms_valid"]
    print(f"| scenario | K | frames | CPU ms / frame | CPU ms / valid frame | idle share | wall frames/s | "
          f"wall valid frames/s | CPU ratio to K={rows[0]['K']} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {a.scenario} | {r['K']} | {r['frames']} | {r['cpu_ms_frame']:.2f} | {r['cpu_ms_valid']:.2f} | "
              f"{100 * r['idle']:.0f} % | {r['wall_fps']:.0f} | {r['valid_fps']:.0f} | {r['cpu_ms_valid'] / base:.2f} |")


if __name__ == "__main__":
    main()
