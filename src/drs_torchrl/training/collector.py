"""Collector factory and per-iteration seeding for reproducible, resumable collection.

``num_workers=1`` builds TorchRL's in-process :class:`~torchrl.collectors.Collector`; ``num_workers > 1`` a
:class:`~torchrl.collectors.MultiSyncCollector` with one process (one SUMO simulation) per worker. TorchRL uses the
``spawn`` start method, so the env factory must be picklable (a module-level class or ``functools.partial``, not a
lambda) and scripts need ``if __name__ == "__main__":``. ``backend="ray"`` runs the same workers as Ray actors
(:class:`~torchrl.collectors.distributed.RayCollector`, synchronous: one batch per actor per iteration, stacked
``[num_workers, T]`` like the multi-process collector), on a running cluster (``ray_address``) or on a local
instance started with ``ray_num_cpus`` CPUs.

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
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import Compose, EnvBase, TransformedEnv

from drs_torchrl.envs import make_env, validate_env_args

__all__ = ["BACKENDS", "DeterministicEpisodes", "SeededEnvFactory", "collector_options", "iteration_seed",
           "make_collector", "seed_iteration"]

#: Collection backends of ``collector.backend``.
BACKENDS = ("local", "ray")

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
    backend: str = "local",
    ray_address: str | None = None,
    ray_num_cpus: int | None = None,
    **kwargs: Any,
) -> Any:
    """Builds the collector of a training recipe.

    Args:
        env_factory: picklable zero-argument callable returning the (transformed) env.
        policy: the exploration policy (a TensorDictModule); shared in process, copied to workers.
        frames_per_batch: env steps per batch over all workers (must be divisible by ``num_workers``).
        total_frames: the frame budget.
        num_workers: 1 = in process; > 1 = one process per worker.
        reset_at_each_iter: reset the envs at every batch (needed for exact resume, see the module docstring).
        device: the collector's device.
        backend: ``"local"`` (this machine's processes) or ``"ray"`` (one Ray actor per worker, each running an
            in-process :class:`~torchrl.collectors.Collector`; needs the ``[ray]`` extra).
        ray_address: address of a running Ray cluster (``"auto"``, ``"ray://head:10001"``); ``None`` starts a local
            instance for this collector (shut down with it).
        ray_num_cpus: CPUs of that local instance (default: ``num_workers``); ignored with ``ray_address``.
        **kwargs: passed to the TorchRL collector (for ``"ray"``: to each actor's collector).

    Raises:
        ValueError: ``num_workers < 1``, ``frames_per_batch`` not divisible by ``num_workers``, unknown backend.
        ImportError: ``backend="ray"`` without ray installed.
    """
    if int(num_workers) < 1:
        raise ValueError(f"collector.num_workers={num_workers!r} must be >= 1 (1 = in process).")
    if backend not in BACKENDS:
        raise ValueError(f"collector.backend={backend!r} is not one of {BACKENDS}.")
    if frames_per_batch % num_workers:
        raise ValueError(
            f"collector.frames_per_batch={frames_per_batch} is not divisible by collector.num_workers={num_workers}; "
            f"use e.g. frames_per_batch={frames_per_batch - frames_per_batch % num_workers or num_workers}."
        )
    if backend == "ray":
        return _ray_collector(env_factory, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                              num_workers=num_workers, reset_at_each_iter=reset_at_each_iter, device=device,
                              address=ray_address, num_cpus=ray_num_cpus, **kwargs)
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


class _WorkerCollector(Collector):
    """The collector of one Ray actor, seeded the way a :class:`~torchrl.collectors.MultiSyncCollector` worker is.

    A multi-process worker that receives a seed seeds its env, then torch's and NumPy's global RNGs (the policy's
    sampling) with it, and the parent resets every worker; this does the same, so a Ray run and a local
    ``num_workers > 1`` run with the same seeds collect the same data.
    """

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        out = super().set_seed(seed, static_seed=static_seed)
        torch.manual_seed(seed)
        np.random.seed(seed)
        self.reset()
        return out


def _ray_collector(env_factory, policy, *, frames_per_batch, total_frames, num_workers, reset_at_each_iter, device,
                   address, num_cpus, **kwargs):
    """A synchronous :class:`~torchrl.collectors.distributed.RayCollector`: ``num_workers`` actors of one CPU each."""
    try:
        import ray  # noqa: F401
        from torchrl.collectors.distributed import RayCollector
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("collector.backend=ray needs ray: pip install -e '.[ray]' (ray[default]==2.60.0).") from err
    init = {"address": address} if address is not None else {"num_cpus": int(num_cpus or num_workers)}
    init.update(include_dashboard=False, log_to_driver=False)
    return RayCollector(
        [env_factory] * num_workers,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        reset_at_each_iter=reset_at_each_iter,
        device=device,
        collector_class=_WorkerCollector,
        collector_kwargs={"auto_register_policy_transforms": False, **kwargs},
        sync=True,
        ray_init_config=init,
        remote_configs={"num_cpus": 1},
    )


def collector_options(collector_cfg: Any) -> dict[str, Any]:
    """The keyword arguments of :func:`make_collector` held in a run's ``collector`` config section.

    ``num_workers``, ``reset_at_each_iter``, ``backend``, ``ray_address`` and ``ray_num_cpus`` (missing keys keep
    :func:`make_collector`'s defaults).

    Examples:
        >>> from drs_torchrl.training.collector import collector_options
        >>> collector_options({"num_workers": 2, "frames_per_batch": 600, "backend": "ray", "ray_address": None})
        {'num_workers': 2, 'backend': 'ray'}
    """
    casts = {"num_workers": int, "reset_at_each_iter": bool, "backend": str, "ray_address": str, "ray_num_cpus": int}
    get = collector_cfg.get
    return {k: cast(get(k)) for k, cast in casts.items() if get(k, None) is not None}


def seed_iteration(collector: Collector | MultiSyncCollector, seed: int, iteration: int) -> int:
    """Seeds the collector's environments for ``iteration`` (call before collecting that batch).

    Worker ``i`` gets ``iteration_seed(seed, iteration) + i`` (TorchRL increments seeds per env).
    """
    s = iteration_seed(seed, iteration)
    collector.set_seed(s)
    return s
