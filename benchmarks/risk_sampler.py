"""RiskPrioritizedSampler vs TorchRL's PrioritizedSampler, measured in one process.

Buffer of 1e5 items (``A`` agents each), batch of 4096:

* ``sample``: ``sampler.sample(storage, 4096)`` (index draw + IS weights), same generator for both;
* ``update``: setting the priorities of 4096 items. TorchRL's sampler gets one scalar per item; ours gets the
  per-agent risk ``[4096, A, 1]`` and reduces it over the alive agents, reading the agent mask from the storage
  (the work the risk sampler does on top);
* ``extend``: ``TensorDictReplayBuffer.extend`` of 4096 env-like items (priority from ``priority_key``): TorchRL's
  with a precomputed scalar priority, ours with the per-agent risk.

Run: ``python benchmarks/risk_sampler.py [--capacity 100000] [--batch 4096] [--agents 2] [--repeats 200]``.
Prints medians (ms, the two samplers timed alternately) and the ratio ours / TorchRL (target <= 1.2).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, PrioritizedSampler, TensorDictReplayBuffer

from drs_torchrl.data import RiskPrioritizedSampler


def _paired_median_ms(base_fn, ours_fn, repeats: int, warmup: int = 10) -> tuple[float, float]:
    """Medians (ms) of the two functions, timed alternately so that machine load hits both alike."""
    for _ in range(warmup):
        base_fn()
        ours_fn()
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for fn, acc in ((base_fn, times[0]), (ours_fn, times[1])):
            t0 = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t0)
    return statistics.median(times[0]) * 1e3, statistics.median(times[1]) * 1e3


def _data(n: int, agents: int, g: torch.Generator) -> TensorDict:
    risk = torch.rand(n, agents, 1, generator=g) * 0.9 + 0.1
    mask = torch.rand(n, agents, generator=g) > 0.1
    return TensorDict(
        {
            "agents": {"risk": risk, "mask": mask, "nodes": torch.randn(n, agents, 8, 22, generator=g)},
            "priority": (risk[..., 0] * mask).amax(-1).clamp_min(1e-3),
        },
        [n],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--agents", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    data = _data(args.capacity, args.agents, g)

    base = TensorDictReplayBuffer(
        storage=LazyTensorStorage(args.capacity),
        sampler=PrioritizedSampler(args.capacity, alpha=1.0, beta=1.0, eps=0.0),
        priority_key="priority",
        generator=torch.Generator().manual_seed(1),
    )
    ours = TensorDictReplayBuffer(
        storage=LazyTensorStorage(args.capacity),
        sampler=RiskPrioritizedSampler(args.capacity, kappa=1.0, beta=1.0),
        priority_key=("agents", "risk"),
        generator=torch.Generator().manual_seed(1),
    )
    base.extend(data)
    ours.extend(data)

    idx = torch.randint(0, args.capacity, (args.batch,), generator=g)
    scalar_p = data["priority"][idx].clone()
    agent_p = data["agents", "risk"][idx].clone()
    chunk = data[: args.batch].clone()

    results = {
        "sample": _paired_median_ms(
            lambda: base.sampler.sample(base.storage, args.batch),
            lambda: ours.sampler.sample(ours.storage, args.batch),
            args.repeats,
        ),
        "update": _paired_median_ms(
            lambda: base.sampler.update_priority(idx, scalar_p, storage=base.storage),
            lambda: ours.sampler.update_priority(idx, agent_p, storage=ours.storage),
            args.repeats,
        ),
        "extend": _paired_median_ms(lambda: base.extend(chunk), lambda: ours.extend(chunk), args.repeats),
    }
    print(
        f"capacity={args.capacity} batch={args.batch} agents={args.agents} "
        f"threads={torch.get_num_threads()} torch={torch.__version__}"
    )
    print(f"{'op':<8} {'torchrl_ms':>11} {'risk_ms':>9} {'ratio':>7}")
    for name, (b, o) in results.items():
        print(f"{name:<8} {b:>11.3f} {o:>9.3f} {o / b:>7.2f}")


if __name__ == "__main__":
    main()
