"""Forward+backward time of DualPPOLoss against TorchRL's ClipPPOLoss on the same task network and batch.

Both losses see the same synthetic rollout (key contract shapes) with advantages precomputed, as inside the PPO
epoch loop. ClipPPOLoss runs the task actor (``make_task_actor``) and a one-head GCN critic; DualPPOLoss runs the
same task network plus the 27 % safety actor and V_task/V_safe (shared-trunk critic by default, or two separate
critics). The ratio ``dual / clip`` is printed; the target is <= 1.3x. Times are this process's CPU time (one
thread), best of interleaved rounds, so other load on the machine disturbs them little.

Usage::

    python benchmarks/dual_ppo_loss.py [--batch 256] [--agents 2] [--nodes 10] [--reps 30] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss

from drs_torchrl.contract import N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules import (
    TaskActorNet,
    build_safety_actor_net,
    make_critics,
    make_drs_actor,
    make_task_actor,
    make_value_module,
)
from drs_torchrl.objectives import DualPPOLoss


def make_batch(actor, T, A, N, seed=0):
    g = torch.Generator().manual_seed(seed)
    node_mask = torch.ones(T, A, N, dtype=torch.bool)
    node_mask[..., N * 3 // 4 :] = False
    amask = torch.rand(T, A, N_ACTIONS, generator=g) < 0.7
    amask[..., 0] = True
    td = TensorDict(
        {
            "agents": {
                "observation": {
                    "nodes": torch.randn(T, A, N, NODE_FEATURES, generator=g) * node_mask[..., None],
                    "adjacency": (torch.rand(T, A, N, N, generator=g) < 0.5).float(),
                    "node_mask": node_mask,
                },
                "action_mask": amask,
                "alpha": torch.rand(T, A, 1, generator=g),
                "mask": torch.rand(T, A, generator=g) > 0.1,
            }
        },
        [T],
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = actor(td)
    for key in ("advantage", "safety_advantage", "value_target", "safety_value_target"):
        td["agents", key] = torch.randn(T, A, 1, generator=g)
    return td


def time_fb(loss, td, keys, reps, warmup=5):
    params = [p for p in loss.parameters() if p.requires_grad]
    times = []
    for i in range(warmup + reps):
        for p in params:
            p.grad = None
        t0 = time.process_time()
        out = loss(td)
        sum(out[k] for k in keys).backward()
        if i >= warmup:
            times.append(time.process_time() - t0)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--agents", type=int, default=2)
    parser.add_argument("--nodes", type=int, default=10)
    parser.add_argument("--reps", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    task = TaskActorNet()
    safe = build_safety_actor_net(task)
    drs_actor, cppo_actor = make_drs_actor(task, safe), make_task_actor(task)
    td = make_batch(drs_actor, args.batch, args.agents, args.nodes)

    clip = ClipPPOLoss(cppo_actor, make_value_module(), clip_epsilon=0.2, entropy_coeff=0.01)
    clip.set_keys(advantage=("agents", "advantage"), value_target=("agents", "value_target"),
                  value=Keys.state_value, action=Keys.action, sample_log_prob=Keys.action_log_prob)
    clip.loss_mask_key = Keys.mask
    clip_keys = ["loss_objective", "loss_entropy", "loss_critic"]

    shared_critic, _ = make_critics(shared_trunk=True)
    dual_shared = DualPPOLoss(drs_actor, shared_critic)
    dual_sep = DualPPOLoss(drs_actor, *make_critics(shared_trunk=False))

    # interleave the measurements so that machine load affects all of them alike
    res = {"clip": [], "dual_shared": [], "dual_separate": [], "dual_hybrid": []}
    dual_hybrid = DualPPOLoss(drs_actor, shared_critic, ratio_mode="hybrid")
    for _ in range(args.rounds):
        res["clip"].append(time_fb(clip, td, clip_keys, args.reps))
        res["dual_shared"].append(time_fb(dual_shared, td, dual_shared.out_keys, args.reps))
        res["dual_separate"].append(time_fb(dual_sep, td, dual_sep.out_keys, args.reps))
        res["dual_hybrid"].append(time_fb(dual_hybrid, td, dual_hybrid.out_keys, args.reps))
    med = {k: min(v) for k, v in res.items()}  # best round: least disturbed by other load
    print(f"batch {args.batch} x {args.agents} agents x {args.nodes} nodes, {args.threads} thread(s), "
          f"best of {args.rounds} interleaved rounds of the median of {args.reps} forward+backward (process CPU time)")
    for k, v in med.items():
        print(f"  {k:14s} {v * 1e3:8.2f} ms   ratio vs ClipPPOLoss {v / med['clip']:.2f}x")


if __name__ == "__main__":
    main()
