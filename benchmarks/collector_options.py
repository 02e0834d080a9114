"""What TorchRL's own collector options save in the recipes' collection (issue 17), as ratios on one machine.

Builds the DRS-PPO recipe's env factory and actor (``recipes/config/drs_ppo.yaml`` + overrides) and one in-process
collector per option set (``make_collector(..., **options)``, which passes them to TorchRL's
:class:`~torchrl.collectors.Collector`), each in its own child process (libsumo holds one simulation per process).
The children collect the same seeded 600-frame batch in lockstep, one after the other, round by round (after one
untimed warm-up batch each), so the other load of the machine falls on all of them alike. Reported: the child's CPU
ms per frame (``time.process_time``, median over rounds), its ratio to the default collector, and whether each
option's batches hold the same data as the default's (a digest of every entry both hold; an option may drop
entries, which are listed).

Usage::

    python benchmarks/collector_options.py --rounds 5
    python benchmarks/collector_options.py --rounds 3 env.n_av=4       # any recipe override after the options
"""

from __future__ import annotations

import argparse
import hashlib
import multiprocessing as mp
import statistics
import time
from pathlib import Path

import torch

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"

#: option sets compared with the default collector (the recipes' own ``make_collector`` call)
OPTIONS = {
    "default": {},
    "track_traj_ids=False": {"track_traj_ids": False},
    "use_buffers=False": {"use_buffers": False},
}


def _digests(batch) -> dict[str, str]:
    """``{entry: sha1 of its bytes}`` of every leaf of ``batch``."""
    out = {}
    for key in batch.keys(include_nested=True, leaves_only=True):
        t = batch.get(key).contiguous()
        out[str(key)] = hashlib.sha1(t.view(torch.uint8).numpy().tobytes() if t.dtype != torch.bool
                                     else t.numpy().tobytes()).hexdigest()
    return out


def _child(conn, overrides: list[str], options: dict) -> None:
    """One collector: answers every round number with ``(cpu ms/frame, wall ms/frame, digests)``; ``None`` stops."""
    from drs_torchrl.training import build_policy, make_collector, make_env_factory, seed_everything, seed_iteration

    from drs_torchrl.training.config import compose_recipe

    cfg = compose_recipe("drs_ppo", list(overrides), CONFIG_DIR)
    torch.set_num_threads(int(cfg.torch_threads))
    seed_everything(0)
    actor, _ = build_policy("drs_ppo", cfg)
    fpb = int(cfg.collector.frames_per_batch)
    col = make_collector(make_env_factory(cfg, "drs_ppo", training=True), actor, frames_per_batch=fpb,
                         total_frames=fpb * 10**6, num_workers=1, reset_at_each_iter=True, **options)
    data = iter(col)
    conn.send(fpb)
    try:
        while (r := conn.recv()) is not None:
            seed_iteration(col, 0, r)
            torch.manual_seed(r)  # the policy's sampling: the same draws for every option set
            t0, c0 = time.perf_counter(), time.process_time()
            batch = next(data)
            cpu, wall = (time.process_time() - c0) * 1e3 / fpb, (time.perf_counter() - t0) * 1e3 / fpb
            conn.send((cpu, wall, _digests(batch)))
    finally:
        col.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="timed batches per option set (interleaved)")
    parser.add_argument("overrides", nargs="*", help="drs_ppo recipe config overrides (hydra syntax)")
    args = parser.parse_args()

    ctx = mp.get_context("spawn")
    pipes, procs = {}, []
    for name, opts in OPTIONS.items():
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(child, args.overrides, opts), daemon=True)
        proc.start()
        pipes[name], procs = parent, procs + [proc]
    fpb = [conn.recv() for conn in pipes.values()][0]
    cpu = {name: [] for name in OPTIONS}
    wall = {name: [] for name in OPTIONS}
    same = {name: True for name in OPTIONS}
    dropped: dict[str, list[str]] = {}
    try:
        for r in range(args.rounds + 1):  # round 0: warm-up, not timed
            digests = {}
            for name, conn in pipes.items():  # lockstep: one child collects while the others wait
                conn.send(r)
                c, w, digests[name] = conn.recv()
                if r:
                    cpu[name].append(c)
                    wall[name].append(w)
            base = digests["default"]
            for name, d in digests.items():
                same[name] &= all(base[k] == d[k] for k in base.keys() & d.keys())
                dropped[name] = sorted(base.keys() - d.keys())
            print(f"round {r}/{args.rounds} done", flush=True)
    finally:
        for conn in pipes.values():
            conn.send(None)
        for proc in procs:
            proc.join(60)

    base = statistics.median(cpu["default"])
    print(f"\nDRS-PPO collection, {fpb}-frame batches, one in-process collector per option set, {args.rounds} "
          f"lockstep rounds (overrides: {' '.join(args.overrides) or 'none'})\n")
    print("| option | CPU ms/frame (median) | / default | wall ms/frame (median) | same data as default | entries dropped |")
    print("|---|---|---|---|---|---|")
    for name in OPTIONS:
        med = statistics.median(cpu[name])
        print(f"| `{name}` | {med:.2f} | {med / base:.3f} | {statistics.median(wall[name]):.2f} | "
              f"{'yes' if same[name] else 'NO'} | {', '.join(dropped[name]) or '-'} |")


if __name__ == "__main__":
    main()
