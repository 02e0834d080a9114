"""CPU time per decision of the simulation core alone and of the recipe's transformed env, old tree vs new tree.

Two measures, both LVEB with 2 AVs and ``decision_interval=5`` (5 SUMO steps of 0.1 s per decision), masked random
legal play on fixed seeds (so both trees play the same episodes as long as their masks agree):

* **core**: ``MASCSSimulation.step`` alone, built with the recipe's env settings (``reward="kit"``,
  ``crash_penalty="severity"``, all constraints, ``horizon`` = the recipe's ``env.train_horizon``); episodes are
  reset with seeds 0, 1, 2, ... and only the ``step`` calls are timed (not the resets, not the action draws).
* **env**: what the DRS-PPO recipe collects from, ``make_env_factory(cfg, "drs_ppo", training=True)()`` (native
  env + ``DCZRiskAnnotator`` + ``AlphaScheduler`` + ``ActionMask``) with ``cfg`` composed from
  ``recipes/config/drs_ppo.yaml``, stepped by ``env.rollout`` with ``MaskedRandomPolicy(seed=0)`` (resets included,
  as in collection), after a 20-step warm-up.

Times are ``time.process_time`` of the measuring process (CPU, far steadier than wall time on a shared machine).
Each tree runs in its own subprocess (libsumo allows one simulation per process, and two copies of the package
cannot share one interpreter) with ``PYTHONPATH=<tree>/src``; the old tree is ``git archive <--old-ref> src`` of
this repository unpacked under ``/tmp``. The rounds alternate old/new (and which goes first), and the table reports
the median and the minimum over rounds, the median of the per-round ratios new/old and the ratio of the minima
(load from other jobs only adds CPU time, so the minima are the least disturbed figures).

Usage::

    python benchmarks/core_step.py                         # old = main, new = this checkout, 3 rounds
    python benchmarks/core_step.py --old-ref ecbaa8e --rounds 5 --decisions 400
    python benchmarks/core_step.py --profile               # cProfile of the core, this checkout only
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import tarfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO / "recipes" / "config"


def load_cfg(overrides: list[str] | None = None):
    """The DRS-PPO recipe's config (hydra compose of ``recipes/config/drs_ppo.yaml``)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="drs_ppo", overrides=list(overrides or []))


def make_core(cfg):
    """The core the recipe's env wraps: LVEB, ``cfg.env`` settings, training horizon."""
    from drs_torchrl.envs.core import MASCSSimulation

    e = cfg.env
    return MASCSSimulation(e.scenario, n_av=int(e.n_av), obs_mode=e.obs_mode, decision_interval=int(e.decision_interval),
                           crash_penalty=e.crash_penalty, reward=e.reward, horizon=int(e.train_horizon))


def core_cpu_ms(cfg, decisions: int, warmup: int = 20) -> float:
    """CPU ms per ``MASCSSimulation.step`` over ``decisions`` timed decisions (seeded masked random play)."""
    import numpy as np

    sim = make_core(cfg)
    rng = np.random.default_rng(0)
    cpu, n, ep = 0.0, 0, 0
    try:
        while n < decisions + warmup:
            obs = sim.reset(seed=ep)
            ep += 1
            while n < decisions + warmup:
                act = np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]], dtype=np.int64)
                c0 = time.process_time()
                res = sim.step(act)
                c1 = time.process_time()
                if n >= warmup:
                    cpu += c1 - c0
                n += 1
                obs = res.obs
                if (res.terminated | res.truncated).all():
                    break
    finally:
        sim.close()
    return 1e3 * cpu / decisions


def env_cpu_ms(cfg, frames: int) -> float:
    """CPU ms per frame of the recipe's transformed env stepped alone (``env.rollout``, masked random policy)."""
    from drs_torchrl.envs import MaskedRandomPolicy
    from drs_torchrl.training import make_env_factory

    env = make_env_factory(cfg, "drs_ppo", training=True)()
    try:
        env.set_seed(int(cfg.seed))
        policy = MaskedRandomPolicy(seed=0)
        env.rollout(20, policy, break_when_any_done=False)  # warm-up
        c0 = time.process_time()
        env.rollout(frames, policy, break_when_any_done=False)
        return 1e3 * (time.process_time() - c0) / frames
    finally:
        env.close()


def child(decisions: int) -> None:
    """Measure both in this process (the tree on ``PYTHONPATH``) and print one JSON line."""
    import drs_torchrl

    cfg = load_cfg()
    out = {"src": str(Path(drs_torchrl.__file__).parents[1]), "core": core_cpu_ms(cfg, decisions),
           "env": env_cpu_ms(cfg, decisions)}
    print(json.dumps(out))


def old_tree(ref: str) -> tuple[Path, str]:
    """``git archive <ref> src`` of this repository unpacked under /tmp (reused when already there)."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", ref], check=True, capture_output=True,
                         text=True).stdout.strip()
    dest = Path(f"/tmp/drs_core_step_{sha}")
    if not (dest / "src" / "drs_torchrl").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        data = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", sha, "src"], check=True,
                              capture_output=True).stdout
        with tarfile.open(fileobj=io.BytesIO(data)) as tf:
            tf.extractall(dest, filter="data")
    return dest / "src", sha


def run_child(src: Path, decisions: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    p = subprocess.run([sys.executable, __file__, "--child", "--decisions", str(decisions)], env=env, check=True,
                       capture_output=True, text=True)
    res = json.loads(p.stdout.strip().splitlines()[-1])
    if Path(res["src"]).resolve() != src.resolve():
        raise RuntimeError(f"the child imported {res['src']}, not {src}")
    return res


def profile(decisions: int) -> None:
    """cProfile of the core's steps (this checkout), tottime order."""
    cfg = load_cfg()
    pr = cProfile.Profile()
    pr.enable()
    core_cpu_ms(cfg, decisions)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(35)
    print(s.getvalue())


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-ref", default="main", help="git ref of the old tree (default main)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--decisions", type=int, default=300, help="timed decisions per measure and round")
    ap.add_argument("--profile", action="store_true", help="cProfile the core of this checkout and exit")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a.decisions)
        return {}
    if a.profile:
        sys.path.insert(0, str(REPO / "src"))
        profile(a.decisions)
        return {}
    old_src, sha = old_tree(a.old_ref)
    new_src = REPO / "src"
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "src"], capture_output=True,
                           text=True).stdout.strip()
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    for r in range(a.rounds):
        order = ("old", "new") if r % 2 == 0 else ("new", "old")
        for side in order:
            res = run_child(old_src if side == "old" else new_src, a.decisions)
            runs[side].append(res)
            print(f"round {r + 1} {side}: core {res['core']:.3f} ms, env {res['env']:.3f} ms", flush=True)
    med = {s: {k: statistics.median(x[k] for x in runs[s]) for k in ("core", "env")} for s in runs}
    best = {s: {k: min(x[k] for x in runs[s]) for k in ("core", "env")} for s in runs}
    # rounds pair an old and a new run back to back: the median of the per-round ratios is the least disturbed by
    # load that changes between rounds
    paired = {k: statistics.median(n[k] / o[k] for o, n in zip(runs["old"], runs["new"])) for k in ("core", "env")}
    print(f"\nold = {a.old_ref} ({sha}), new = {head}{' + uncommitted src changes' if dirty else ''}; "
          f"CPU ms per decision over {a.rounds} rounds of {a.decisions} decisions")
    print("| measure | old ms (median / min) | new ms (median / min) | new / old (paired median) | new / old (min) |")
    print("|---|---|---|---|---|")
    for k, name in (("core", "core step (MASCSSimulation.step)"), ("env", "native env + DCZ + alpha transforms")):
        print(f"| {name} | {med['old'][k]:.3f} / {best['old'][k]:.3f} | {med['new'][k]:.3f} / {best['new'][k]:.3f} | "
              f"{paired[k]:.3f} | {best['new'][k] / best['old'][k]:.3f} |")
    return med


if __name__ == "__main__":
    main()
