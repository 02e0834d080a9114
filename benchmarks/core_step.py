"""CPU time per decision of the simulation core alone and of the recipe's transformed env, old tree vs new tree.

Two measures, both LVEB with 2 AVs and ``decision_interval=5`` (5 SUMO steps of 0.1 s per decision), masked random
legal play on fixed seeds (so both trees play the same episodes as long as their masks agree):

* **core**: ``MASCSSimulation.step`` alone, built with the recipe's env settings (``reward="kit"``,
  ``crash_penalty="severity"``, all constraints, ``horizon`` = the recipe's ``env.train_horizon``); episodes are
  reset with seeds 0, 1, 2, ... and only the ``step`` calls are timed (not the resets, not the action draws).
* **env**: what the DRS-PPO recipe collects from, ``make_env_factory(cfg, "drs_ppo", training=True)()`` (native
  env + ``DCZRiskAnnotator`` + ``AlphaScheduler`` + ``ActionMask``) with ``cfg`` composed from
  ``recipes/config/drs_ppo.yaml``, stepped as ``env.rollout`` steps it (``step_and_maybe_reset`` with
  ``MaskedRandomPolicy(seed=0)``), resets and the policy's draws included.

Times are ``time.process_time`` of the measuring process (CPU, far steadier than wall time on a shared machine).
Each tree runs in its own child process (libsumo allows one simulation per process, and two copies of the package
cannot share one interpreter) with ``PYTHONPATH=<tree>/src``; the old tree is ``git archive <--old-ref> src`` of
this repository unpacked under ``/tmp``. The old and the new child of a measure run in lockstep: chunk after chunk
of ``--chunk`` decisions, alternating which goes first, the idle one waiting on its pipe; so load from other jobs,
which changes from one minute to the next on this machine, falls on both alike. The table reports the CPU ms per
decision of each tree over all chunks, their ratio new / old and the median of the per-chunk ratios.

Usage::

    python benchmarks/core_step.py                         # old = main, new = this checkout, 20 chunks of 20
    python benchmarks/core_step.py --old-ref ecbaa8e --chunks 30 --measures core
    python benchmarks/core_step.py --old-src /tmp/other/src --measures core   # any src/ tree as the old one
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
    from drs_torchrl.training.config import compose_recipe

    return compose_recipe("drs_ppo", list(overrides or []), CONFIG_DIR)


def make_core(cfg):
    """The core the recipe's env wraps: LVEB, ``cfg.env`` settings, training horizon."""
    from drs_torchrl.envs.core import MASCSSimulation

    e = cfg.env
    return MASCSSimulation(e.scenario, n_av=int(e.n_av), obs_mode=e.obs_mode, decision_interval=int(e.decision_interval),
                           crash_penalty=e.crash_penalty, reward=e.reward, horizon=int(e.train_horizon))


class CoreRunner:
    """Masked random play of the core on seeds 0, 1, 2, ...; :meth:`run` times only the ``step`` calls."""

    def __init__(self, cfg) -> None:
        import numpy as np

        self.np, self.sim = np, make_core(cfg)
        self.rng, self.ep, self.obs = np.random.default_rng(0), 0, None

    def run(self, decisions: int) -> float:
        """CPU seconds of ``decisions`` more decisions (resets and action draws untimed)."""
        np, sim, cpu = self.np, self.sim, 0.0
        for _ in range(decisions):
            if self.obs is None:
                self.obs = sim.reset(seed=self.ep)
                self.ep += 1
            act = np.array([self.rng.choice(np.flatnonzero(m)) for m in self.obs["action_mask"]], dtype=np.int64)
            c0 = time.process_time()
            res = sim.step(act)
            cpu += time.process_time() - c0
            self.obs = None if (res.terminated | res.truncated).all() else res.obs
        return cpu

    def close(self) -> None:
        self.sim.close()


class EnvRunner:
    """The recipe's transformed env stepped as ``env.rollout`` steps it (``step_and_maybe_reset`` with
    ``MaskedRandomPolicy(seed=0)``); :meth:`run` times everything, resets and the policy's draws included."""

    def __init__(self, cfg) -> None:
        from drs_torchrl.envs import MaskedRandomPolicy
        from drs_torchrl.training import make_env_factory

        self.env = make_env_factory(cfg, "drs_ppo", training=True)()
        self.env.set_seed(int(cfg.seed))
        self.policy = MaskedRandomPolicy(seed=0)
        self.td = self.env.reset()

    def run(self, frames: int) -> float:
        c0 = time.process_time()
        td, env, policy = self.td, self.env, self.policy
        for _ in range(frames):
            _, td = env.step_and_maybe_reset(policy(td))
        self.td = td
        return time.process_time() - c0

    def close(self) -> None:
        self.env.close()


RUNNERS = {"core": CoreRunner, "env": EnvRunner}


def serve(measure: str) -> None:
    """Child: build one runner of the tree on ``PYTHONPATH``, then run the chunks the parent asks for on stdin
    (``"<n>"``; an empty line ends), answering the CPU seconds of each on stdout."""
    import drs_torchrl

    runner = RUNNERS[measure](load_cfg())
    print(json.dumps({"src": str(Path(drs_torchrl.__file__).parents[1])}), flush=True)
    try:
        for line in sys.stdin:
            if not line.strip():
                break
            print(json.dumps({"cpu": runner.run(int(line))}), flush=True)
    finally:
        runner.close()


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


class Child:
    """One serving child process of a tree."""

    def __init__(self, src: Path, measure: str) -> None:
        self.p = subprocess.Popen([sys.executable, __file__, "--serve", measure], env={**os.environ, "PYTHONPATH": str(src)},
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        got = json.loads(self.p.stdout.readline())
        if Path(got["src"]).resolve() != src.resolve():
            raise RuntimeError(f"the child imported {got['src']}, not {src}")

    def run(self, n: int) -> float:
        self.p.stdin.write(f"{n}\n")
        self.p.stdin.flush()
        return json.loads(self.p.stdout.readline())["cpu"]

    def close(self) -> None:
        self.p.stdin.write("\n")
        self.p.stdin.flush()
        self.p.wait(timeout=60)


def compare(measure: str, srcs: dict[str, Path], chunks: int, chunk: int, warmup: int) -> dict:
    """Old and new children of one measure in lockstep: chunk after chunk, alternating which goes first."""
    kids = {side: Child(src, measure) for side, src in srcs.items()}
    try:
        for k in kids.values():
            k.run(warmup)
        cpu = {side: [] for side in kids}
        for c in range(chunks):
            for side in (("old", "new") if c % 2 == 0 else ("new", "old")):
                cpu[side].append(kids[side].run(chunk))
    finally:
        for k in kids.values():
            k.close()
    total = {side: 1e3 * sum(v) / (chunks * chunk) for side, v in cpu.items()}
    ratios = [n / o for o, n in zip(cpu["old"], cpu["new"]) if o > 0]
    return {"old": total["old"], "new": total["new"], "ratio": total["new"] / total["old"],
            "chunk_ratio_median": statistics.median(ratios)}


def profile(decisions: int) -> None:
    """cProfile of the core's steps (this checkout), tottime order."""
    cfg = load_cfg()
    pr = cProfile.Profile()
    runner = CoreRunner(cfg)
    try:
        runner.run(20)
        pr.enable()
        runner.run(decisions)
        pr.disable()
    finally:
        runner.close()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(35)
    print(s.getvalue())


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-ref", default="main", help="git ref of the old tree (default main)")
    ap.add_argument("--old-src", type=Path, help="a src/ folder to use as the old tree instead of --old-ref")
    ap.add_argument("--chunks", type=int, default=20, help="timed chunks per tree and measure")
    ap.add_argument("--chunk", type=int, default=20, help="decisions per chunk")
    ap.add_argument("--warmup", type=int, default=20, help="untimed decisions first")
    ap.add_argument("--measures", nargs="+", default=["core", "env"], choices=sorted(RUNNERS))
    ap.add_argument("--profile", action="store_true", help="cProfile the core of this checkout and exit")
    ap.add_argument("--serve", choices=sorted(RUNNERS), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve:
        serve(a.serve)
        return {}
    if a.profile:
        sys.path.insert(0, str(REPO / "src"))
        profile(a.chunks * a.chunk)
        return {}
    old_src, sha = (a.old_src, str(a.old_src)) if a.old_src else old_tree(a.old_ref)
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "src"], capture_output=True,
                           text=True).stdout.strip()
    out = {m: compare(m, {"old": old_src, "new": REPO / "src"}, a.chunks, a.chunk, a.warmup) for m in a.measures}
    print(f"old = {a.old_ref} ({sha}), new = {head}{' + uncommitted src changes' if dirty else ''}; CPU ms per "
          f"decision, {a.chunks} chunks of {a.chunk} decisions per tree, old and new in lockstep")
    print("| measure | old ms | new ms | new / old | median chunk new / old |")
    print("|---|---|---|---|---|")
    names = {"core": "core step (MASCSSimulation.step)", "env": "native env + DCZ + alpha transforms"}
    for m, r in out.items():
        print(f"| {names[m]} | {r['old']:.3f} | {r['new']:.3f} | {r['ratio']:.3f} | {r['chunk_ratio_median']:.3f} |")
    return out


if __name__ == "__main__":
    main()
