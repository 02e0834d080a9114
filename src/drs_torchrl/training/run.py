"""``Run``: the bookkeeping around a recipe's training loop (start, end of every iteration, finish).

A recipe builds its env factory, networks, loss and optimiser, then hands the bookkeeping to :class:`Run`::

    run = Run.start(cfg, recipe="drs_ppo")       # validate, seed, run dir, logger, resume point
    ...                                           # env factory, policy, loss, optimiser (the recipe's own)
    collector = run.make_collector(env_factory, actor, components)   # checkpointed state; resumes cfg.resume
    for it, batch in run.batches():               # seeded per iteration, timed
        ...                                       # the algorithm's update
        run.end_iteration(log)                    # log, checkpoint, progress bar, graceful interrupt
    run.finish(actor)                             # last.pt, final evaluation, close

``Run`` changes process state while it runs (the SIGINT/SIGTERM handlers, ``torch.set_num_threads``) and gives it
back in :meth:`Run.close` (called by :meth:`Run.finish`, by ``with Run.start(...) as run:`` on any exit, and after a
signal before :class:`~drs_torchrl.training.TrainingInterrupted` is raised).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch

from drs_torchrl.training.algorithms import ALGORITHMS, AlgorithmSpec, get_algorithm
from drs_torchrl.training.builders import _plain, cfg_get, collector_kwargs
from drs_torchrl.training.checkpoint import load_checkpoint
from drs_torchrl.training.collector import CollectorWorkerTimeout, make_collector, seed_iteration
from drs_torchrl.training.media import periodic_evaluation, run_summary
from drs_torchrl.training.recipe import Checkpointer, final_evaluation, hydra_run_dir, seed_everything
from drs_torchrl.training.reliability import (
    INTERRUPT,
    CollectorWorkerDied,
    CollectorWorkerHung,
    TrainingInterrupted,
    check_resume,
    check_writable,
    continue_history,
    dead_workers,
    validate_run_config,
)
from drs_torchrl.training.stats import parameter_norms

__all__ = ["Run"]


def _n_iters(cfg: Any) -> int:
    return int(cfg_get(cfg, "collector.total_frames")) // int(cfg_get(cfg, "collector.frames_per_batch"))


class Run:
    """One training run of a recipe: what happens before, between and after its iterations.

    * :meth:`start` validates the config (:func:`~drs_torchrl.training.validate_run_config`), seeds, opens the run
      folder and the logger, and with ``cfg.resume`` checks the checkpoint
      (:func:`~drs_torchrl.training.check_resume`) and continues its iteration / frame count and history; it
      installs the SIGINT/SIGTERM handlers (:data:`~drs_torchrl.training.INTERRUPT`) and sets
      ``torch.set_num_threads(cfg.torch_threads)``; :meth:`close` restores both.
    * :meth:`make_collector` builds the collector (``cfg.collector`` goes to
      :func:`~drs_torchrl.training.make_collector`) and the :class:`~drs_torchrl.training.Checkpointer` of the
      components, then loads ``cfg.resume`` into them (after the collector: building it draws random numbers, and
      the restored RNG states must win).
    * :meth:`batches` yields ``(iteration, batch)``, seeding every batch from ``(cfg.seed, iteration)``.
    * :meth:`end_iteration` logs (adding parameter norms, frames and frame rates), checkpoints at the interval,
      evaluates every ``cfg.eval.interval`` iterations (:func:`~drs_torchrl.training.media.periodic_evaluation`),
      advances the progress bar, and after a signal checkpoints and raises
      :class:`~drs_torchrl.training.TrainingInterrupted` (the recipe decides how to exit).
    * :meth:`finish` writes ``last.pt``, runs the final evaluation (``cfg.eval``, with its media: GIF, tables,
      collision types), closes the run (:meth:`close`) and prints where the checkpoint, the W&B run and the GIF are
      and the command that evaluates the checkpoint (:func:`~drs_torchrl.training.media.run_summary`).
    * :meth:`close` (idempotent; also ``with Run.start(...) as run:``) shuts the collector down, closes the logger,
      restores the previous signal handlers and torch's thread count.

    Attributes:
        cfg: the run config.
        algorithm (AlgorithmSpec): the spec of ``cfg.algorithm``.
        dir (Path): the run folder.
        logger (RunLogger): the run's logger.
        iteration (int): completed iterations (the start iteration until the first batch).
        frames (int): frames collected (including a resumed run's).
        n_iters (int): ``collector.total_frames // collector.frames_per_batch``.

    Examples:
        >>> import tempfile
        >>> from drs_torchrl.training import Run, make_env_factory
        >>> cfg = {"algorithm": "cppo", "seed": 0, "env": {"n_av": 2, "horizon": 10}, "progress": False,
        ...        "collector": {"frames_per_batch": 10, "total_frames": 20, "num_workers": 1,
        ...                      "reset_at_each_iter": True},
        ...        "logger": {"backend": "none"}, "checkpoint": {"interval": 1}, "eval": {"episodes": 0}}
        >>> run = Run.start(cfg, recipe="ppo", run_dir=tempfile.mkdtemp())
        >>> actor, modules = run.algorithm.build_policy(cfg)
        >>> collector = run.make_collector(make_env_factory(cfg, "cppo"), actor, {"model.critic": modules["critic"]})
        >>> for it, batch in run.batches():
        ...     run.end_iteration({"train/task_return": 0.0, "train/collision_rate": 0.0})
        >>> run.iteration, run.frames, sorted(p.name for p in (run.dir / "checkpoints").iterdir())
        (2, 20, ['ckpt_000001.pt', 'ckpt_000002.pt'])
        >>> last = run.finish(actor)  # doctest: +ELLIPSIS
        checkpoint: .../checkpoints/last.pt
        run finished (cppo): ...
          checkpoint: .../checkpoints/last.pt
          W&B run:    none (logger.backend is not wandb)
          GIF:        none (no final evaluation, or eval.gif=false)
          evaluate:   python recipes/evaluate.py 'checkpoints=[.../checkpoints/last.pt]' episodes=200
    """

    def __init__(self, cfg: Any, algorithm: AlgorithmSpec, run_dir: Path, logger: Any, start_iter: int,
                 frames: int) -> None:
        self.cfg, self.algorithm, self.dir, self.logger = cfg, algorithm, Path(run_dir), logger
        self.iteration, self.frames = int(start_iter), int(frames)
        self.n_iters = _n_iters(cfg)
        self.collector: Any = None
        self._policy: Any = None
        self.checkpointer: Checkpointer | None = None
        self._pbar: Any = None
        self._t0 = self._t_collect = 0.0
        self._batch_frames = 0
        self._threads_before: int | None = None
        self._closed = False
        self._collector_down = False

    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @classmethod
    def start(cls, cfg: Any, recipe: str | None = None, run_dir: str | Path | None = None) -> Run:
        """Validates ``cfg``, seeds, opens the run folder (``run_dir``, else Hydra's) and the logger.

        Args:
            cfg: the run config (``cfg.algorithm`` names a registered algorithm).
            recipe: the calling recipe's config name; an algorithm trained by another recipe is refused.
            run_dir: the run folder; default: the Hydra job's output folder (else ``.``).

        Raises:
            ValueError: an invalid config, an unknown algorithm or one of another recipe.
        """
        algorithm = get_algorithm(cfg_get(cfg, "algorithm"))
        if recipe is not None and algorithm.config_name != recipe:
            ours = [name for name, spec in ALGORITHMS.items() if spec.config_name == recipe]
            raise ValueError(f"recipes/{recipe}.py trains algorithm={' or algorithm='.join(ours)}, got "
                             f"algorithm={algorithm.name!r} (trained by recipes/{algorithm.config_name}.py).")
        validate_run_config(cfg)
        threads_before = torch.get_num_threads()
        torch.set_num_threads(int(cfg_get(cfg, "torch_threads", 1)))
        try:
            run = cls._open(cfg, algorithm, run_dir)
        except BaseException:  # a bad resume= or logger: give the thread count back, nothing else was taken yet
            torch.set_num_threads(threads_before)
            raise
        run._threads_before = threads_before
        return run

    @classmethod
    def _open(cls, cfg: Any, algorithm: AlgorithmSpec, run_dir: str | Path | None) -> Run:
        from drs_torchrl.training.logger import RunLogger, make_logger

        seed_everything(int(cfg_get(cfg, "seed")))
        run_dir = hydra_run_dir() if run_dir is None else Path(run_dir)
        check_writable(run_dir)
        start, frames = 0, 0
        if resume := cfg_get(cfg, "resume"):
            head = load_checkpoint(resume, algorithm=algorithm.name)
            check_resume(cfg, head, resume, _n_iters(cfg))
            start, frames = int(head["iteration"]), int(head["frames"])
        logger = make_logger(
            str(cfg_get(cfg, "logger.backend", "wandb")), algorithm=algorithm.name,
            scenario=str(cfg_get(cfg, "env.scenario", "lveb")), seed=int(cfg_get(cfg, "seed")), log_dir=run_dir,
            project=str(cfg_get(cfg, "logger.project", "drs_torchrl")), config=_plain(cfg),
        )
        run_logger = RunLogger(run_dir, logger, append=bool(start))
        if start:
            continue_history(run_logger.history_path, resume, frames)
        INTERRUPT.install()
        return cls(cfg, algorithm, run_dir, run_logger, start, frames)

    def make_collector(self, env_factory: Any, policy: Any, components: Mapping[str, Any]) -> Any:
        """The run's collector, for the iterations left; ``components`` are checkpointed and resumed.

        Args:
            env_factory: picklable zero-argument env constructor (:func:`~drs_torchrl.training.make_env_factory`).
            policy: the collection policy (the exploration policy for DQN).
            components: ``{name: obj with state_dict}`` saved in every checkpoint (models as ``"model.<name>"``).
        """
        cfg, fpb = self.cfg, int(cfg_get(self.cfg, "collector.frames_per_batch"))
        self.checkpointer = Checkpointer(self.dir, self.algorithm.name, components, _plain(cfg),
                                         int(cfg_get(cfg, "checkpoint.interval", 0)))
        # the rest of cfg.collector (num_workers, reset_at_each_iter, ...) is make_collector's keyword arguments
        self.collector = make_collector(env_factory, policy, frames_per_batch=fpb,
                                        total_frames=max(self.n_iters - self.iteration, 1) * fpb,
                                        **collector_kwargs(cfg))
        if resume := cfg_get(cfg, "resume"):
            self.checkpointer.resume(resume)
            self.collector.update_policy_weights_()
        INTERRUPT.collector = self.collector  # shut down on SIGINT/SIGTERM (end_iteration)
        self._policy = policy  # evaluated every cfg.eval.interval iterations (end_iteration)
        return self.collector

    def batches(self) -> Iterator[tuple[int, Any]]:
        """Yields ``(iteration, batch)`` for the iterations left, each batch seeded from ``(cfg.seed, iteration)``.

        ``iteration`` counts from 0; :attr:`frames` already includes the batch.

        Raises:
            CollectorWorkerDied: a collection worker process died; the completed iterations are checkpointed.
            CollectorWorkerHung: a collection worker did not answer within ``collector.worker_timeout_s``; the
                completed iterations are checkpointed and the worker is killed.
        """
        from tqdm.auto import tqdm

        fpb = int(cfg_get(self.cfg, "collector.frames_per_batch"))
        self._pbar = tqdm(total=self.n_iters * fpb, initial=self.frames, unit="frames",
                          disable=not cfg_get(self.cfg, "progress", True), desc=self.algorithm.name)
        data = iter(self.collector)
        for it in range(self.iteration, self.n_iters):
            self._t0 = time.perf_counter()
            try:
                seed_iteration(self.collector, int(cfg_get(self.cfg, "seed")), it)
                batch = next(data)
            except CollectorWorkerTimeout as err:  # a worker that stopped answering (collector.worker_timeout_s)
                self._stop_on_hung_workers(err)
                raise
            except (RuntimeError, OSError, EOFError) as err:  # TorchRL's "process failed", a broken pipe
                self._stop_on_dead_workers(err)
                raise
            self._t_collect = time.perf_counter() - self._t0
            self._batch_frames = batch.numel()
            self.frames += self._batch_frames
            yield it, batch
        self._pbar.close()

    def _stop_on_dead_workers(self, err: BaseException) -> None:
        """After a collection error: if worker processes died, checkpoints the completed iterations, closes the run
        and raises :class:`~drs_torchrl.training.CollectorWorkerDied` (or :class:`TrainingInterrupted` when a signal
        to the process group ended them); returns when every worker is alive (another error: the caller re-raises)."""
        dead = dead_workers(self.collector, wait=5.0)
        if not dead:
            return
        self._pbar.close()
        try:  # the state is that of the last completed iteration (frames are counted after a batch arrives)
            ckpt = self.checkpointer.save(self.iteration, self.frames)
            if INTERRUPT.requested:
                stop: Exception = TrainingInterrupted(ckpt, INTERRUPT.signum)
            else:
                stop = CollectorWorkerDied(dead, len(self.collector.procs), self.iteration, ckpt)
        finally:
            try:
                self.close()
            except Exception:  # noqa: BLE001 - TorchRL already closed the other workers; the cause is raised below
                pass
        raise stop from err

    def _stop_on_hung_workers(self, err: CollectorWorkerTimeout) -> None:
        """After :class:`~drs_torchrl.training.collector.CollectorWorkerTimeout` (the collector killed the workers that
        did not answer): checkpoints the completed iterations, closes the run and raises
        :class:`~drs_torchrl.training.CollectorWorkerHung`."""
        self._pbar.close()
        try:
            ckpt = self.checkpointer.save(self.iteration, self.frames)
            stop = CollectorWorkerHung(err, self.iteration, ckpt)
        finally:
            try:
                self.close()
            except Exception:  # noqa: BLE001 - the cause is raised below
                pass
        raise stop from err

    def end_iteration(self, log: dict[str, float], show: Mapping[str, str] | None = None) -> None:
        """Closes the current iteration: logs ``log`` at step :attr:`frames`, checkpoints, advances the bar.

        Adds the parameter norms of the checkpointed models, ``frames``, ``iteration`` and the frame rates
        (``time/fps`` of the whole iteration, ``time/collect_fps`` of its collection) to ``log``. The bar's postfix
        shows the task return, the collision rate and ``show`` (postfix name -> log key), those that ``log`` holds.
        After a SIGINT/SIGTERM it writes a checkpoint of this iteration (if the interval did not just write one),
        closes the run (:meth:`close`) and raises :class:`~drs_torchrl.training.TrainingInterrupted`.

        Raises:
            TrainingInterrupted: after a SIGINT/SIGTERM; it carries the checkpoint, the signal and the resume command.
        """
        self.iteration += 1
        dt_iter = time.perf_counter() - self._t0
        models = {k[len("model."):]: m for k, m in self.checkpointer.components.items() if k.startswith("model.")}
        log.update(parameter_norms(models))
        log.update({"frames": self.frames, "iteration": self.iteration, "time/fps": self._batch_frames / dt_iter,
                    "time/collect_fps": self._batch_frames / max(self._t_collect, 1e-9)})
        self.logger.log(log, step=self.frames)
        saved = self.checkpointer.maybe_save(self.iteration, self.frames)
        periodic_evaluation(self, self._policy)  # every cfg.eval.interval iterations, with its media
        self._pbar.update(self._batch_frames)
        postfix = {"ret": ("train/task_return", "{:.2f}"), "cr": ("train/collision_rate", "{:.0f}%"),
                   **{name: (key, "{:.2f}") for name, key in (show or {}).items()}}
        self._pbar.set_postfix({name: fmt.format(log[key]) for name, (key, fmt) in postfix.items() if key in log})
        if INTERRUPT.requested:
            self._pbar.close()
            self._collector_down = True  # INTERRUPT.stop shuts it down
            try:
                INTERRUPT.stop(saved or self.checkpointer.save(self.iteration, self.frames), self.logger)
            finally:
                self.close()

    def finish(self, actor: Any) -> Path:
        """Shuts the collector down, writes ``last.pt``, evaluates ``actor`` (``cfg.eval``), closes the logger.

        Returns:
            The path of ``last.pt``.
        """
        self._shutdown_collector()
        try:
            last = self.checkpointer.save(self.n_iters, self.frames, name="last.pt")
            print(f"checkpoint: {last}", flush=True)
            final_evaluation(self.cfg, self.algorithm.name, actor, self.dir, self.logger, step=self.frames)
            summary = run_summary(self.dir, last, self.logger, algorithm=self.algorithm.name)  # before W&B closes
        finally:
            self.close()
        print(summary, flush=True)
        return last

    def _shutdown_collector(self) -> None:
        if self.collector is not None and not self._collector_down:
            self._collector_down = True
            self.collector.shutdown()

    def close(self) -> None:
        """Gives back what :meth:`start` took: shuts the collector down, closes the progress bar and the logger,
        restores the SIGINT/SIGTERM handlers and torch's thread count as they were before :meth:`start`.

        Idempotent; :meth:`finish` calls it, and so does leaving ``with Run.start(...) as run:`` (an exception
        included).
        """
        if self._closed:
            return
        self._closed = True
        try:
            if self._pbar is not None:
                self._pbar.close()
            self._shutdown_collector()
            self.logger.close()
        finally:
            INTERRUPT.uninstall()
            if self._threads_before is not None:
                torch.set_num_threads(self._threads_before)
