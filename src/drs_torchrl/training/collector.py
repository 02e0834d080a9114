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

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from multiprocessing import resource_tracker
from typing import Any

import numpy as np
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase

# moved to envs/factory.py (one env factory: EnvFactory(..., deterministic_episodes=True)); re-exported here
from drs_torchrl.envs.factory import DeterministicEpisodes, iteration_seed

__all__ = ["BACKENDS", "DeterministicEpisodes", "RAY_SETUP_TIMEOUT", "iteration_seed", "make_collector",
           "seed_iteration", "set_ray_weight_sync_timeout"]

#: Collection backends of ``collector.backend``.
BACKENDS = ("local", "ray")
#: Seconds the Ray driver waits for its actors to join the weight-sync process group (TorchRL documents a 300 s wait
#: for its ``RayWeightSyncScheme``; :func:`set_ray_weight_sync_timeout` makes it so).
RAY_SETUP_TIMEOUT = 300.0


def set_ray_weight_sync_timeout(seconds: float) -> float:
    """Sets the timeout of TorchRL's Ray weight sync (its gloo process group and TCP store); returns the old one (s).

    TorchRL-internal, pinned by ``tests/test_collector_backends.py::test_ray_weight_sync_timeout_is_settable``:
    :class:`~torchrl.weight_update.RayWeightSyncScheme` builds its process group with the module constant
    ``torchrl.weight_update._ray._DIST_TIMEOUT`` (60 s), read at each set-up; its ``timeout=300.0`` argument is
    documented as the wait for the workers but unused, and no public argument reaches the constant. The driver
    (rank 0, which waits for every actor to join) reads it when the collector's weights are first synchronised; an
    actor joins a group whose driver is already there, so its own (default) timeout does not bind.

    The setting is process-wide (it is TorchRL's module constant) and only lengthens a wait; ``make_collector``
    sets it for ``backend="ray"``.

    Raises:
        ValueError: ``seconds`` is not a finite number > 0.
    """
    import math
    from datetime import timedelta

    from torchrl.weight_update import _ray

    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) \
            or seconds <= 0:
        raise ValueError(f"collector.ray_setup_timeout must be a finite number of seconds > 0, got {seconds!r}.")
    old = _ray._DIST_TIMEOUT
    _ray._DIST_TIMEOUT = timedelta(seconds=float(seconds))
    return old.total_seconds()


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
    ray_setup_timeout: float = RAY_SETUP_TIMEOUT,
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
        ray_setup_timeout: seconds the driver waits for the Ray actors to join the weight-sync process group
            (TorchRL's fixed default is 60 s, which a loaded machine once exceeded; see
            :func:`set_ray_weight_sync_timeout`). Defaults to :data:`RAY_SETUP_TIMEOUT`.
        **kwargs: passed to the TorchRL collector (for ``"ray"``: to each actor's collector). The in-process
            collector gets ``track_traj_ids=False`` unless given (the multi-process workers always track).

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
        set_ray_weight_sync_timeout(ray_setup_timeout)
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
        # TorchRL's per-step trajectory ids cost ~16 % of the in-process collection's CPU time
        # (benchmarks/collector_options.py) and nothing here reads them (TrainingStats numbers episodes by the
        # env's own done); pass track_traj_ids=True to have ("collector", "traj_ids") back
        return Collector(env_factory, policy, **{"track_traj_ids": False, **common})
    with _sigint_blocked_in_workers():
        return MultiSyncCollector([env_factory] * num_workers, policy, **common)


@contextlib.contextmanager
def _sigint_blocked_in_workers() -> Iterator[None]:
    """Blocks SIGINT while the worker processes start, so that they inherit it blocked.

    Ctrl-C in a terminal reaches the whole process group. Without this the workers end on it at once (TorchRL's
    worker loop treats a ``KeyboardInterrupt`` as a normal shutdown) and the main process, which is finishing the
    iteration to checkpoint it (:data:`~drs_torchrl.training.INTERRUPT`), finds them gone. With it the main process
    alone handles SIGINT and shuts the workers down through the collector. A SIGINT that arrives while they start is
    delivered to the main process when the block is lifted, not lost. SIGTERM is left alone: TorchRL terminates stuck
    workers with it.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # multiprocessing's resource tracker, started at the collector's first queue, *unblocks* SIGINT and SIGTERM after
    # it spawns (CPython's resource_tracker.ensure_running): start it before blocking
    resource_tracker.ensure_running()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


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


def seed_iteration(collector: Collector | MultiSyncCollector, seed: int, iteration: int) -> int:
    """Seeds the collector's environments for ``iteration`` (call before collecting that batch).

    Worker ``i`` gets ``iteration_seed(seed, iteration) + i`` (TorchRL increments seeds per env).
    """
    s = iteration_seed(seed, iteration)
    collector.set_seed(s)
    return s
