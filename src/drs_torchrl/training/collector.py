"""Collector factory and per-iteration seeding for reproducible, resumable collection.

``num_workers=1`` builds TorchRL's in-process :class:`~torchrl.collectors.Collector`; ``num_workers > 1`` a
:class:`~torchrl.collectors.MultiSyncCollector` with one process (one SUMO simulation) per worker. TorchRL uses the
``spawn`` start method, so the env factory must be picklable (a module-level class or ``functools.partial``, not a
lambda) and scripts need ``if __name__ == "__main__":``.

Reproducibility and resume: by default the collector resets its environments at the start of every batch
(``reset_at_each_iter=True``; the last step of a batch is left not-done, so GAE and DQN targets bootstrap from
its next state, and the training statistics count only episodes that really ended) and
:func:`seed_iteration` seeds them from ``(run seed, iteration)`` before each batch. A batch therefore depends only on
the run seed, the iteration and the policy weights, never on the simulation state left by earlier batches, which is
what makes "N iterations" and "N/2, save, resume, N/2" collect identical data. ``frames_per_batch`` should be at
least one episode horizon so episodes are rarely cut.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase

# moved to envs/factory.py (one env factory: EnvFactory(..., deterministic_episodes=True)); re-exported here
from drs_torchrl.envs.factory import DeterministicEpisodes, SeededEnvFactory, iteration_seed

__all__ = ["DeterministicEpisodes", "SeededEnvFactory", "iteration_seed", "make_collector", "seed_iteration"]

def make_collector(
    env_factory: Callable[[], EnvBase],
    policy: Any,
    *,
    frames_per_batch: int,
    total_frames: int,
    num_workers: int = 1,
    reset_at_each_iter: bool = True,
    device: str = "cpu",
    **kwargs: Any,
) -> Collector | MultiSyncCollector:
    """Builds the collector of a training recipe.

    Args:
        env_factory: picklable zero-argument callable returning the (transformed) env.
        policy: the exploration policy (a TensorDictModule); shared in process, copied to workers.
        frames_per_batch: env steps per batch over all workers (must be divisible by ``num_workers``).
        total_frames: the frame budget.
        num_workers: 1 = in process; > 1 = one process per worker.
        reset_at_each_iter: reset the envs at every batch (needed for exact resume, see the module docstring).
        device: the collector's device.
        **kwargs: passed to the TorchRL collector.

    Raises:
        ValueError: ``num_workers < 1`` or ``frames_per_batch`` not divisible by ``num_workers``.
    """
    if int(num_workers) < 1:
        raise ValueError(f"collector.num_workers={num_workers!r} must be >= 1 (1 = in process).")
    if frames_per_batch % num_workers:
        raise ValueError(
            f"collector.frames_per_batch={frames_per_batch} is not divisible by collector.num_workers={num_workers}; "
            f"use e.g. frames_per_batch={frames_per_batch - frames_per_batch % num_workers or num_workers}."
        )
    common = dict(
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        reset_at_each_iter=reset_at_each_iter,
        auto_register_policy_transforms=False,
        device=device,
        **kwargs,
    )
    if num_workers == 1:
        return Collector(env_factory, policy, **common)
    return MultiSyncCollector([env_factory] * num_workers, policy, **common)


def seed_iteration(collector: Collector | MultiSyncCollector, seed: int, iteration: int) -> int:
    """Seeds the collector's environments for ``iteration`` (call before collecting that batch).

    Worker ``i`` gets ``iteration_seed(seed, iteration) + i`` (TorchRL increments seeds per env).
    """
    s = iteration_seed(seed, iteration)
    collector.set_seed(s)
    return s
