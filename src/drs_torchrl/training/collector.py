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

A hung worker: with ``num_workers > 1`` (``backend="local"``) every wait of the main process on a worker (its batch,
its reply to a seed or reset, its acknowledgement of new policy weights) is bounded by ``worker_timeout_s``; a worker
that does not answer in time (stopped by SIGSTOP or a debugger, deadlocked in SUMO) makes the collector raise
:class:`CollectorWorkerTimeout`, which names it, its process id and what its process was doing, once it is killed.
:meth:`drs_torchrl.training.Run.batches` turns it into :class:`~drs_torchrl.training.CollectorWorkerHung` after a
checkpoint of the completed iterations.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from multiprocessing import resource_tracker
from queue import Empty
from typing import Any

import numpy as np
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import EnvBase
from torchrl.weight_update import SharedMemWeightSyncScheme

# moved to envs/factory.py (one env factory: EnvFactory(..., deterministic_episodes=True)); re-exported here
from drs_torchrl.envs.factory import DeterministicEpisodes, iteration_seed

__all__ = ["BACKENDS", "CollectorWorkerTimeout", "DeterministicEpisodes", "RAY_SETUP_TIMEOUT", "WORKER_TIMEOUT_S",
           "describe_process", "iteration_seed", "make_collector", "seed_iteration", "set_ray_weight_sync_timeout"]

#: Collection backends of ``collector.backend``.
BACKENDS = ("local", "ray")
#: Seconds the Ray driver waits for its actors to join the weight-sync process group (TorchRL documents a 300 s wait
#: for its ``RayWeightSyncScheme``; :func:`set_ray_weight_sync_timeout` makes it so).
RAY_SETUP_TIMEOUT = 300.0
#: Seconds the main process waits for one answer of a collection worker (``collector.worker_timeout_s``): far above
#: one worker's batch here (300 decisions of ``frames_per_batch=600`` over 2 workers: about 7 s on the shared 2 cores).
WORKER_TIMEOUT_S = 300.0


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
    worker_timeout_s: float | None = WORKER_TIMEOUT_S,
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
        worker_timeout_s: ``num_workers > 1`` with ``backend="local"``: the seconds the main process waits for one
            answer of a worker (its batch, a reply, the acknowledgement of new weights) before the collector raises
            :class:`CollectorWorkerTimeout` naming it; it must exceed one worker's slowest batch
            (``frames_per_batch / num_workers`` env steps). ``None`` waits forever (TorchRL's behaviour). Unused in
            process (``num_workers=1``) and by the Ray backend. Defaults to :data:`WORKER_TIMEOUT_S`.
        **kwargs: passed to the TorchRL collector (for ``"ray"``: to each actor's collector). The in-process
            collector gets ``track_traj_ids=False`` unless given (the multi-process workers always track).

    Raises:
        ValueError: ``num_workers < 1``, ``frames_per_batch`` not divisible by ``num_workers``, unknown backend,
            ``worker_timeout_s`` neither ``None`` nor a finite number > 0.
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
    if worker_timeout_s is not None and (isinstance(worker_timeout_s, bool)
                                         or not isinstance(worker_timeout_s, (int, float))
                                         or not math.isfinite(worker_timeout_s) or worker_timeout_s <= 0):
        raise ValueError(f"collector.worker_timeout_s={worker_timeout_s!r} is invalid: it must be a finite number of "
                         "seconds > 0 (longer than one worker's batch), e.g. 300, or null to wait forever.")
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
        return _WatchedMultiSyncCollector([env_factory] * num_workers, policy, worker_timeout_s=worker_timeout_s,
                                          **common)


def describe_process(pid: int) -> str:
    """What a worker process is doing, from its state in ``/proc`` (Linux; empty elsewhere or once it is gone).

    Examples:
        >>> import os
        >>> describe_process(os.getpid())
        'its process is running (busy: a batch slower than the timeout? raise collector.worker_timeout_s)'
    """
    try:
        with open(f"/proc/{int(pid)}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""
    return "its process " + {
        "T": "is stopped (SIGSTOP, a debugger or job control)",
        "t": "is stopped by a debugger (tracing stop)",
        "D": "waits in the kernel (uninterruptible I/O)",
        "S": "is alive but waits (a deadlock, e.g. in SUMO, or a lock)",
        "R": "is running (busy: a batch slower than the timeout? raise collector.worker_timeout_s)",
        "Z": "has ended (a zombie)",
    }.get(state, f"is in state {state!r}")


class CollectorWorkerTimeout(RuntimeError):
    """Collection workers of a multi-process collector did not answer within ``worker_timeout_s``; the collector
    has killed them (a stopped process would not end on its shut-down).

    Attributes:
        workers (list[tuple[int, int | None]]): ``(worker index, process id)`` of each worker that did not answer.
        num_workers (int): the collector's workers.
        timeout_s (float): the timeout.
        waiting_for (str): what the worker did not do (``"deliver its batch"``, ``"reply to a command (seed,
            reset)"``, ``"acknowledge the new policy weights"``).

    Examples:
        >>> err = CollectorWorkerTimeout([(1, None)], 2, 30.0, "deliver its batch")
        >>> print(err)
        collection worker 1 of 2 did not deliver its batch within collector.worker_timeout_s=30 s
    """

    def __init__(self, workers: list[tuple[int, int | None]], num_workers: int, timeout_s: float,
                 waiting_for: str) -> None:
        self.workers = [(int(i), pid) for i, pid in workers]
        self.num_workers, self.timeout_s, self.waiting_for = int(num_workers), float(timeout_s), waiting_for
        parts = []
        for i, pid in self.workers:
            state = describe_process(pid) if pid is not None else ""
            parts.append(f"collection worker {i} of {num_workers}" + (f" (pid {pid})" if pid is not None else "")
                         + f" did not {waiting_for} within collector.worker_timeout_s={timeout_s:g} s"
                         + (f": {state}" if state else ""))
        super().__init__("; ".join(parts))


class _TimedWeightSync(SharedMemWeightSyncScheme):
    """TorchRL's default weight sync of a multi-process collector, whose wait for the workers' acknowledgements ends
    after ``ack_timeout_s`` (TorchRL's waits forever on a stopped worker). A worker that did not acknowledge is
    recorded in :attr:`unacknowledged` (the collector raises at its next call; the weights are in shared memory)."""

    def __init__(self, ack_timeout_s: float | None = None) -> None:
        super().__init__()
        self.ack_timeout_s = ack_timeout_s
        self.unacknowledged: list[int] = []
        self.procs: list[Any] = []  # the collector's worker processes (set in the main process once they run)

    def _wait_for_ack(self, worker_ids: int | list[int] | None = None, timeout: float | None = None) -> None:
        if self.ack_timeout_s is None or timeout is not None or not self._ack_queues:
            return super()._wait_for_ack(worker_ids, timeout)
        targets = list(self._ack_queues) if worker_ids is None else [worker_ids] if isinstance(worker_ids, int) \
            else list(worker_ids)
        deadline = time.monotonic() + self.ack_timeout_s
        for idx in targets:
            while True:
                try:
                    self._ack_queues[idx].get(timeout=min(max(deadline - time.monotonic(), 0.0), 1.0) or 1e-3)
                    break
                except Empty:
                    if idx < len(self.procs) and not self.procs[idx].is_alive():
                        break  # dead: the collector's next call finds it (CollectorWorkerDied), no need to wait
                    if time.monotonic() >= deadline:
                        self.unacknowledged.append(idx)
                        break

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["procs"] = []  # the main process's handles of the workers: not theirs (and not picklable)
        return state


class _TimedQueue:
    """The main process's end of a multi-process collector's output queue, whose ``get`` raises
    :class:`CollectorWorkerTimeout` naming the workers whose batch has not come ``timeout_s`` after the round began.

    TorchRL's sync loop asks every worker for a batch, then calls ``get(timeout=1)`` until each has delivered one
    (message ``(idx or (data, idx), j)``); a round ends after ``num_workers`` deliveries."""

    def __init__(self, queue: Any, collector: _WatchedMultiSyncCollector) -> None:
        # a weak reference: a cycle would keep the collector, and TorchRL's weight sync, to the interpreter's exit,
        # where the weight sync's clean-up (``__del__``) starts a queue thread and hangs
        self._queue, self._collector = queue, weakref.proxy(collector)
        self._since: float | None = None
        self._delivered: list[int] = []

    def get(self, *args: Any, **kwargs: Any) -> Any:
        c = self._collector
        c._raise_if_unacknowledged()
        if self._since is None:
            self._since = time.monotonic()
        try:
            item = self._queue.get(*args, **kwargs)
        except Empty:
            if time.monotonic() - self._since > c.worker_timeout_s:
                missing = [i for i in range(c.num_workers) if i not in self._delivered]
                raise c._timed_out(missing, "deliver its batch") from None
            raise
        new_data = item[0]
        self._delivered.append(int(new_data if isinstance(new_data, int) else new_data[1]))
        if len(self._delivered) >= c.num_workers:
            self._since, self._delivered = None, []
        return item

    def __getattr__(self, name: str) -> Any:
        return getattr(self._queue, name)


class _WatchedMultiSyncCollector(MultiSyncCollector):
    """A :class:`~torchrl.collectors.MultiSyncCollector` whose waits on its workers end after ``worker_timeout_s``
    with :class:`CollectorWorkerTimeout` (see :func:`make_collector`); ``None``: TorchRL's collector unchanged.

    The timeout applies once the workers run (their start-up is TorchRL's ``INSTANTIATE_TIMEOUT``'s). Pinned to
    TorchRL 0.14 internals (``_recv_and_check``, the output queue's messages, the shared-memory weight sync's
    acknowledgement queues) by ``tests/test_reliability.py``'s hung-worker tests.
    """

    def __init__(self, *args: Any, worker_timeout_s: float | None = WORKER_TIMEOUT_S, **kwargs: Any) -> None:
        self.worker_timeout_s: float | None = None  # off while the workers start
        self._weight_sync: _TimedWeightSync | None = None
        if worker_timeout_s is not None and "weight_sync_schemes" not in kwargs and "weight_updater" not in kwargs:
            self._weight_sync = _TimedWeightSync(float(worker_timeout_s))
            kwargs["weight_sync_schemes"] = {"policy": self._weight_sync}
        super().__init__(*args, **kwargs)
        if worker_timeout_s is not None:
            self.worker_timeout_s = float(worker_timeout_s)
            self.queue_out = _TimedQueue(self.queue_out, self)
            if self._weight_sync is not None:
                self._weight_sync.procs = self.procs

    def shutdown(self, *args: Any, **kwargs: Any) -> None:
        try:
            super().shutdown(*args, **kwargs)
        finally:
            # TorchRL leaves the weight sync's clean-up to its __del__; if the collector lives to the interpreter's
            # exit (a traceback holding it), that clean-up starts a queue thread there and hangs: clean up now
            if self._weight_sync is not None:
                self._weight_sync.shutdown()

    def _timed_out(self, workers: list[int], waiting_for: str) -> CollectorWorkerTimeout:
        """The error naming ``workers`` (their state read first), once they are killed: a stopped process would not
        end on the collector's shut-down, which TorchRL runs on an error while iterating."""
        procs = [self.procs[i] if i < len(self.procs) else None for i in workers]
        err = CollectorWorkerTimeout([(i, getattr(p, "pid", None)) for i, p in zip(workers, procs)], self.num_workers,
                                     self.worker_timeout_s, waiting_for)
        for proc in procs:
            try:
                proc.kill()
                proc.join(10)
            except (AttributeError, OSError, ValueError):  # gone already
                pass
        return err

    def _raise_if_unacknowledged(self) -> None:
        if self._weight_sync is not None and self._weight_sync.unacknowledged:
            late = sorted(set(self._weight_sync.unacknowledged))
            raise self._timed_out(late, "acknowledge the new policy weights")

    def _recv_and_check(self, pipe: Any, *, timeout: float | None = None, check_interval: float = 1.0,
                        worker_idx: int | None = None) -> Any:
        if self.worker_timeout_s is None or timeout is not None:
            return super()._recv_and_check(pipe, timeout=timeout, check_interval=check_interval,
                                           worker_idx=worker_idx)
        self._raise_if_unacknowledged()
        try:
            return super()._recv_and_check(pipe, timeout=self.worker_timeout_s,
                                           check_interval=min(check_interval, self.worker_timeout_s),
                                           worker_idx=worker_idx)
        except TimeoutError:
            idx = worker_idx if worker_idx is not None else next(i for i, p in enumerate(self.pipes) if p is pipe)
            raise self._timed_out([idx], "reply to a command (seed, reset)") from None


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
