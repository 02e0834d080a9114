"""CPU cost of the PPO-family update per frame, built exactly as the recipes build it, against another commit.

The recipes' update of one iteration (``drs_torchrl.training.updates``: ``DualPPOUpdate`` for DRS-PPO, ``PPOUpdate``
for CPPO, from ``recipes/config/<recipe>.yaml``) on one real collected batch (``collector.frames_per_batch`` frames
of LVEB with 2 AVs, the recipe's env and transforms, the initial policy), timed as this process's CPU time per frame
(``time.process_time``: far steadier than wall time on a shared machine). With ``--compare REV`` the same
measurement runs on the source tree of git revision ``REV`` (``git archive`` into a temporary folder) in
subprocesses interleaved with the current tree's, round by round, on the same saved batch, and the table gives both
and their ratio, and (``--compare`` only) whether both trees learned the same: the largest absolute difference of
every logged loss value and of every parameter after the same updates from the same seed.

Usage::

    python benchmarks/update_throughput.py                          # this tree, DRS-PPO and CPPO
    python benchmarks/update_throughput.py --compare ecbaa8e --rounds 3
    python benchmarks/update_throughput.py --algos drs_ppo optim.minibatch_size=128   # recipe overrides at the end
    python benchmarks/update_throughput.py --algos drs_ppo --batch /tmp/b.pt --compare main   # reuse a saved batch
    python benchmarks/update_throughput.py --algos drs_ppo --batch /tmp/b.pt --profile optim.minibatch_size=256
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "recipes" / "config"
RECIPE_CONFIG = {"drs_ppo": "drs_ppo", "cppo": "ppo"}


def load_cfg(algorithm: str, overrides: list[str]):
    from drs_torchrl.training.config import compose_recipe

    return compose_recipe(RECIPE_CONFIG[algorithm], list(overrides), CONFIG_DIR)


def collect(algorithm: str, overrides: list[str], path: Path) -> None:
    """One batch of the recipe's env under the initial policy, saved to ``path``."""
    from torchrl.collectors import Collector

    from drs_torchrl.training import get_algorithm, make_env_factory

    torch.manual_seed(0)
    cfg = load_cfg(algorithm, overrides)
    spec = get_algorithm(cfg.algorithm)
    actor, _ = spec.build_policy(cfg)
    collector = Collector(make_env_factory(cfg, cfg.algorithm, training=True), actor,
                          frames_per_batch=int(cfg.collector.frames_per_batch), total_frames=-1)
    batch = next(iter(collector))
    collector.shutdown()
    torch.save(batch, path)


def build_update(algorithm: str, overrides: list[str]):
    """The recipe's update (and its loss), seeded as :func:`measure` seeds it."""
    from drs_torchrl.training import get_algorithm
    from drs_torchrl.training.updates import DualPPOUpdate, PPOUpdate

    torch.set_num_threads(1)  # as the recipes' single-process runs
    torch.manual_seed(0)
    cfg = load_cfg(algorithm, overrides)
    spec = get_algorithm(cfg.algorithm)
    actor, modules = spec.build_policy(cfg)
    loss = spec.build_loss(cfg, actor, modules)
    try:
        from drs_torchrl.training.updates import make_optimizer
    except ImportError:  # a tree from before make_optimizer: the recipes' plain Adam then
        optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    else:
        optim = make_optimizer(cfg, loss)
    update = DualPPOUpdate(cfg, loss, optim, modules) if algorithm == "drs_ppo" else PPOUpdate(cfg, loss, optim)
    return update, loss


def measure(algorithm: str, overrides: list[str], path: Path, iters: int, dump: Path | None = None) -> dict:
    """CPU ms per frame of ``iters`` updates (after one untimed) of the recipe's update on the saved batch.

    With ``dump``, every update's logs and the parameters after the last one are saved there (for the equivalence
    check of ``--compare``)."""
    update, loss = build_update(algorithm, overrides)
    batch = torch.load(path, weights_only=False)
    logs = [update(batch.clone())]
    cpu, wall = [], []
    for _ in range(iters):
        b = batch.clone()
        t, c = time.perf_counter(), time.process_time()
        logs.append(update(b))
        wall.append((time.perf_counter() - t) * 1e3 / batch.numel())
        cpu.append((time.process_time() - c) * 1e3 / batch.numel())
    if dump is not None:
        params = {name: p.detach().clone() for name, p in loss.named_parameters()}
        torch.save({"logs": logs, "params": params}, dump)
    return {"cpu_ms_per_frame": min(cpu), "wall_ms_per_frame": min(wall), "frames": batch.numel()}


def profile(algorithm: str, overrides: list[str], path: Path, rows: int = 45) -> None:
    """cProfile of one update (after one untimed) on the saved batch, by cumulative and by own time."""
    import cProfile
    import pstats

    update, _ = build_update(algorithm, overrides)
    batch = torch.load(path, weights_only=False)
    update(batch.clone())
    b = batch.clone()
    prof = cProfile.Profile()
    prof.enable()
    update(b)
    prof.disable()
    for key in ("cumulative", "tottime"):
        pstats.Stats(prof).sort_stats(key).print_stats(rows)


def compare_dumps(a: Path, b: Path) -> dict:
    """Largest absolute differences between two :func:`measure` dumps: logged values and parameters."""
    da, db = torch.load(a, weights_only=False), torch.load(b, weights_only=False)
    log_diff = max((abs(la[k] - lb[k]) for la, lb in zip(da["logs"], db["logs"]) for k in la if k in lb
                    and la[k] == la[k]), default=0.0)  # NaN (no data) entries are skipped
    missing = sorted({k for la, lb in zip(da["logs"], db["logs"]) for k in set(la) ^ set(lb)})
    pa, pb = da["params"], db["params"]
    if set(pa) != set(pb):
        raise SystemExit(f"the trees' parameters differ in names: {sorted(set(pa) ^ set(pb))}")
    param_diff = max(float((pa[k] - pb[k]).abs().max()) for k in pa)
    equal = all(torch.equal(pa[k], pb[k]) for k in pa)
    return {"max_log_diff": log_diff, "max_param_diff": param_diff, "params_bit_equal": equal,
            "log_keys_in_one_tree_only": missing}


def run_tree(src: Path, algorithm: str, overrides: list[str], path: Path, iters: int, dump: Path | None = None) -> dict:
    """:func:`measure` in a subprocess importing ``drs_torchrl`` from ``src``."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, __file__, "--measure", str(path), "--algos", algorithm, "--iters", str(iters), *overrides]
    if dump is not None:
        cmd[2:2] = ["--dump", str(dump)]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", nargs="+", default=["drs_ppo", "cppo"], choices=sorted(RECIPE_CONFIG))
    p.add_argument("--compare", default=None, help="a git revision to compare against (its src/, git archive)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds per tree (the best is reported)")
    p.add_argument("--iters", type=int, default=2, help="timed updates per round")
    p.add_argument("--batch", default=None, help="a saved batch to use (collected and saved there when missing)")
    p.add_argument("--profile", action="store_true", help="cProfile one update of this tree (needs --batch)")
    p.add_argument("--measure", default=None, help=argparse.SUPPRESS)  # internal: measure on this saved batch
    p.add_argument("--dump", default=None, help=argparse.SUPPRESS)  # internal: save logs and parameters there
    args, overrides = p.parse_known_args()
    if args.measure:
        dump = Path(args.dump) if args.dump else None
        print(json.dumps(measure(args.algos[0], overrides, Path(args.measure), args.iters, dump)))
        return
    if args.profile:
        if not args.batch:
            raise SystemExit("--profile needs --batch PATH (a saved batch; collected there when missing)")
        if not Path(args.batch).exists():
            collect(args.algos[0], overrides, Path(args.batch))
        torch.set_num_threads(1)
        profile(args.algos[0], overrides, Path(args.batch))
        return
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"this tree": ROOT / "src"}
        if args.compare:
            base = Path(tmp) / "base"
            base.mkdir()
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.compare, "src"], check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
            trees = {args.compare: base / "src", **trees}
        print("| algo | tree | CPU ms/frame (best of rounds) | wall ms/frame | ratio to the first tree |")
        print("|---|---|---|---|---|")
        checks = []
        for algo in args.algos:
            if args.batch and len(args.algos) == 1:
                batch = Path(args.batch)
                if not batch.exists():
                    collect(algo, overrides, batch)
            else:
                batch = Path(tmp) / f"batch_{algo}.pt"
                collect(algo, overrides, batch)
            res: dict[str, list[float]] = {name: [] for name in trees}
            walls: dict[str, list[float]] = {name: [] for name in trees}
            dumps = {name: Path(tmp) / f"dump_{algo}_{i}.pt" for i, name in enumerate(trees)}
            for _ in range(args.rounds):
                for name, src in trees.items():
                    r = run_tree(src, algo, overrides, batch, args.iters, dumps[name] if args.compare else None)
                    res[name].append(r["cpu_ms_per_frame"])
                    walls[name].append(r["wall_ms_per_frame"])
            if args.compare:
                checks.append((algo, compare_dumps(*dumps.values())))
            first = min(next(iter(res.values())))
            for name in trees:
                best = min(res[name])
                print(f"| {algo} | {name} | {best:.2f} (median {statistics.median(res[name]):.2f}) | "
                      f"{min(walls[name]):.2f} | {best / first:.2f} |", flush=True)
        for algo, check in checks:  # the same seed, batch and number of updates in both trees
            print(f"{algo}: {1 + args.iters} updates, {json.dumps(check)}")


if __name__ == "__main__":
    main()
