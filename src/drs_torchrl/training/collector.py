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

import numpy as np
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import Compose, EnvBase, TransformedEnv

from drs_torchrl.envs import make_env, validate_env_args

__all__ = ["DeterministicEpisodes", "SeededEnvFactory", "iteration_seed", "make_collector", "seed_iteration"]

#: Training episode seeds stay below the evaluation seeds of ``drs_torchrl.envs.core`` (>= 1_000_000).
_TRAIN_SEED_MOD = 1_000_000


def iteration_seed(seed: int, iteration: int) -> int:
    """A 31-bit seed derived from ``(seed, iteration)`` (independent streams for every iteration).

    Examples:
        >>> from drs_torchrl.training import iteration_seed
        >>> iteration_seed(0, 1) == iteration_seed(0, 1) != iteration_seed(0, 2)
        True
    """
    if int(seed) < 0 or int(iteration) < 0:
        raise ValueError(f"seed and iteration must be non-negative integers, got seed={seed!r}, iteration={iteration!r}; "
                         "e.g. seed=0.")
    return int(np.random.SeedSequence([int(seed), int(iteration)]).generate_state(1)[0] & 0x7FFFFFFF)


class DeterministicEpisodes(TransformedEnv):
    """A :class:`~torchrl.envs.TransformedEnv` whose every reset is seeded from the last ``set_seed`` value.

    The MASCS core draws a fresh OS-entropy seed for a reset without a seed (so auto-resets inside a collector batch
    would differ run to run). Here, after ``set_seed(s)``, the ``k``-th reset gets the episode seed
    ``iteration_seed(s, k) mod 1_000_000`` (a training seed, disjoint from the evaluation seeds); an explicit
    ``reset(seed=...)`` (evaluation) is passed through untouched. Before any ``set_seed`` the env behaves as the
    plain one.

    Examples:
        >>> from drs_torchrl.envs import make_env
        >>> from drs_torchrl.training import DeterministicEpisodes
        >>> env = DeterministicEpisodes(make_env("lveb", n_av=2, horizon=5))
        >>> _ = env.set_seed(3)
        >>> a = env.reset()["agents", "observation", "kinematics"]
        >>> b = env.reset()["agents", "observation", "kinematics"]  # the 2nd episode of stream 3
        >>> _ = env.set_seed(3)
        >>> bool((env.reset()["agents", "observation", "kinematics"] == a).all()), bool((a == b).all())
        (True, False)
        >>> env.close()
    """

    _stream: int | None = None
    _count: int = 0

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        self._stream, self._count = (None if seed is None else int(seed)), 0
        return super().set_seed(seed, static_seed=static_seed)

    def _reset(self, tensordict=None, **kwargs):
        if kwargs.get("seed") is None and self._stream is not None:
            kwargs["seed"] = iteration_seed(self._stream, self._count) % _TRAIN_SEED_MOD
            self._count += 1
        return super()._reset(tensordict, **kwargs)


class SeededEnvFactory:
    """Picklable zero-argument constructor of a :class:`DeterministicEpisodes` MASCS env (one per worker).

    Args:
        scenario, n_av, seed, **env_kwargs: as :func:`drs_torchrl.envs.make_env`.
        transform_factories: zero-argument callables (classes, ``functools.partial``) returning one transform each,
            so every env gets its own transform instances.

    Examples:
        >>> import pickle
        >>> from drs_torchrl.training import SeededEnvFactory
        >>> env = pickle.loads(pickle.dumps(SeededEnvFactory("lveb", 2, horizon=5)))()
        >>> type(env).__name__, env.base_env.n_av
        ('DeterministicEpisodes', 2)
        >>> env.close()
    """

    def __init__(self, scenario: str = "lveb", n_av: int = 2, seed: int | None = None, *,
                 transform_factories: tuple = (), **env_kwargs: Any) -> None:
        validate_env_args(scenario, n_av, env_kwargs.get("obs_mode", "fused"), env_kwargs.get("backend", "libsumo"))
        self.scenario, self.n_av, self.seed = scenario, n_av, seed
        self.transform_factories = tuple(transform_factories)
        self.env_kwargs = dict(env_kwargs)

    def __call__(self) -> EnvBase:
        base = make_env(self.scenario, self.n_av, self.seed, **self.env_kwargs)
        return DeterministicEpisodes(base, Compose(*[factory() for factory in self.transform_factories]))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.scenario!r}, n_av={self.n_av}, env_kwargs={self.env_kwargs})"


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
