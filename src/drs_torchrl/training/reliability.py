"""Checks and fault handling of the training recipes: validated run configs, checked resumes, graceful signals.

* :func:`validate_run_config` refuses, before anything is built, values that would otherwise be coerced or crash
  late (``seed=-1``, ``collector.frames_per_batch=0``, ``collector.total_frames`` below one batch,
  ``env.horizon=1.5``, ``optim.max_bad_steps=0``).
* :func:`check_resume` compares the run config with the config stored in the checkpoint: keys that define the data
  or the networks (:data:`RESUME_MUST_MATCH`) must be equal, other changed hyper-parameters are reported, and a
  checkpoint at or past the end of the run's budget is refused with what to do instead.
* :func:`continue_history` makes a resumed run's ``history.jsonl`` hold the whole run (the rows of the checkpoint's
  run up to its frame count, then the new ones), whichever run folder the resume writes to.
* :data:`INTERRUPT` (a :class:`GracefulInterrupt`) turns SIGINT/SIGTERM into a checkpoint at the end of the current
  iteration and a :class:`TrainingInterrupted` carrying it and the resume command (see
  :meth:`~drs_torchrl.training.Run.end_iteration`); a second signal stops at once.
* A collection worker that dies (killed, out of memory, crashed) stops the run with :class:`CollectorWorkerDied`,
  naming the worker and how it ended, after a checkpoint of the last completed iteration
  (:meth:`~drs_torchrl.training.Run.batches`); one that stops answering (SIGSTOP, a deadlock in SUMO) for
  ``collector.worker_timeout_s`` stops it with :class:`CollectorWorkerHung` the same way. All are
  :class:`TrainingStopped`, which the recipes catch.
"""

from __future__ import annotations

import json
import shlex
import signal
import sys
import tempfile
import threading
import warnings
from collections.abc import Mapping
from multiprocessing import connection as mp_connection
from pathlib import Path
from typing import Any

from drs_torchrl.training.builders import _plain, cfg_get
from drs_torchrl.training.checkpoint import CheckpointError

__all__ = [
    "RESUME_MUST_MATCH", "RESUME_IGNORED", "ResumeError", "validate_run_config", "check_resume", "check_writable",
    "continue_history",
    "GracefulInterrupt", "INTERRUPT", "TrainingStopped", "TrainingInterrupted", "CollectorWorkerDied",
    "CollectorWorkerHung", "dead_workers",
    "describe_exit", "resume_command",
]

#: Config prefixes that must be equal between a checkpoint and the run resuming it (they define the env, the data
#: stream and the network shapes).
RESUME_MUST_MATCH = ("algorithm", "seed", "env", "model", "risk", "alpha", "collector.frames_per_batch")
#: Config prefixes that may change on resume without a word (budget, output and bookkeeping).
RESUME_IGNORED = ("resume", "collector.total_frames", "eval", "logger", "progress", "checkpoint", "torch_threads",
                  "device", "hydra",
                  # where the same worker processes run (the Ray actors seed and collect as the local workers do)
                  "collector.backend", "collector.ray_address", "collector.ray_num_cpus",
                  # how long a hung worker is waited for: not the data
                  "collector.worker_timeout_s")


class ResumeError(CheckpointError):
    """A checkpoint cannot be resumed with this config (incompatible, or the run is already finished)."""


def _int(cfg: Any, key: str, *, minimum: int, fix: str) -> int:
    value = cfg_get(cfg, key)
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and float(value) == int(value)
    if not ok or int(value) < minimum:
        raise ValueError(f"{key}={value!r} is invalid: it must be a whole number >= {minimum}; {fix}")
    return int(value)


def validate_run_config(cfg: Any) -> None:
    """Refuses run-config values that would be coerced silently or fail deep inside the run.

    Raises:
        ValueError: naming the key, the value and the fix.
    """
    _int(cfg, "seed", minimum=0, fix="seeds are non-negative integers, e.g. seed=0.")
    fpb = _int(cfg, "collector.frames_per_batch", minimum=1,
               fix="it is the number of env steps per iteration over all workers, e.g. collector.frames_per_batch=600.")
    total = cfg_get(cfg, "collector.total_frames")
    if isinstance(total, bool) or not isinstance(total, (int, float)) or float(total) != int(total) or int(total) < fpb:
        raise ValueError(
            f"collector.total_frames={total!r} is invalid: the run collects whole batches of "
            f"collector.frames_per_batch={fpb} frames, so it must be a whole number >= {fpb} (else 0 iterations run "
            f"and an untrained checkpoint is written); e.g. collector.total_frames={fpb * 40}."
        )
    if int(total) % fpb:
        warnings.warn(f"collector.total_frames={total} is not a multiple of collector.frames_per_batch={fpb}: the run "
                      f"stops after {int(total) // fpb} iterations ({int(total) // fpb * fpb} frames).", stacklevel=2)
    workers = _int(cfg, "collector.num_workers", minimum=1, fix="e.g. collector.num_workers=1 (in process).")
    if fpb % workers:
        raise ValueError(f"collector.frames_per_batch={fpb} is not divisible by collector.num_workers={workers}; "
                         f"pass a multiple, e.g. collector.frames_per_batch={fpb - fpb % workers or workers}.")
    horizon = cfg_get(cfg, "env.horizon")
    if horizon is not None:
        from drs_torchrl.envs.validation import check_horizon

        try:
            check_horizon(horizon)
        except ValueError as exc:
            raise ValueError(f"env.{exc}") from None
    if cfg_get(cfg, "optim.max_bad_steps") is not None:
        _int(cfg, "optim.max_bad_steps", minimum=1, fix="it is the number of non-finite steps in a row tolerated, e.g. 3.")
    from drs_torchrl.training.media import _gif_options

    _gif_options(cfg_get(cfg, "eval"))  # eval.gif* (the evaluation GIF): refused now, not after training
    if cfg_get(cfg, "eval.interval") is not None:
        _int(cfg, "eval.interval", minimum=0, fix="it is the number of iterations between evaluations during "
             "training (0: only the final one), e.g. eval.interval=10.")
    _validate_values(cfg, fpb)


#: ``key: (minimum, maximum or None, fix)`` of the whole-number run-config values checked when present
_WHOLE = {
    "env.n_av": (1, 4, "the scenarios hold 1 to 4 AVs, e.g. env.n_av=2."),
    "env.decision_interval": (1, None, "it is the SUMO steps (0.1 s) per action, e.g. env.decision_interval=5."),
    "env.train_horizon": (1, None, "it is the training episodes' length in 0.1 s steps, e.g. 140, or null."),
    "optim.epochs": (1, None, "it is the passes over each batch, e.g. optim.epochs=10."),
    "optim.minibatch_size": (1, None, "e.g. optim.minibatch_size=64."),
    "optim.updates_per_batch": (1, None, "it is the DQN gradient steps per collected batch, e.g. 150."),
    "checkpoint.interval": (0, None, "it is the iterations between checkpoints (0: only the final one), e.g. 10."),
    "eval.episodes": (0, None, "it is the final evaluation's episodes (0: skip), e.g. eval.episodes=20."),
    "buffer.size": (1, None, "it is the replay capacity in transitions, e.g. buffer.size=50000."),
    "buffer.batch_size": (1, None, "e.g. buffer.batch_size=64."),
    "torch_threads": (1, None, "e.g. torch_threads=1."),
}
#: ``key: (lower bound (exclusive), upper bound (inclusive) or None, fix)`` of the real run-config values
_REAL = {
    "optim.lr": (0.0, None, "a learning rate is a finite number > 0, e.g. optim.lr=7.5e-4."),
    "optim.max_grad_norm": (0.0, None, "it clips the gradient norm: a finite number > 0, e.g. optim.max_grad_norm=1.0."),
    "loss.gamma": (0.0, 1.0, "a discount is in (0, 1], e.g. loss.gamma=0.9."),
    "loss.gamma_per_second": (0.0, 1.0, "a discount per second is in (0, 1], e.g. 0.9, or null."),
    "collector.worker_timeout_s": (0.0, None, "it is the seconds a collection worker may take to answer (longer than "
                                   "its slowest batch), e.g. 300, or null to wait forever."),
}


def _validate_values(cfg: Any, fpb: int) -> None:
    """The type and range checks of the keys in :data:`_WHOLE` and :data:`_REAL` (where present), the env's
    scenario and the logger backend."""
    import math

    for key, (lo, hi, fix) in _WHOLE.items():
        if cfg_get(cfg, key) is None:
            continue
        value = _int(cfg, key, minimum=lo, fix=fix)
        if hi is not None and value > hi:
            raise ValueError(f"{key}={value!r} is invalid: it must be a whole number in {lo}..{hi}; {fix}")
    for key, (lo, hi, fix) in _REAL.items():
        value = cfg_get(cfg, key)
        if value is None:
            continue
        ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) and value > lo
        if not ok or (hi is not None and value > hi):
            bounds = f"in ({lo:g}, {hi:g}]" if hi is not None else f"> {lo:g}"
            raise ValueError(f"{key}={value!r} is invalid: it must be a finite number {bounds}; {fix}")
    mb = cfg_get(cfg, "optim.minibatch_size")
    if mb is not None and int(mb) > fpb:
        raise ValueError(f"optim.minibatch_size={mb} is larger than collector.frames_per_batch={fpb}: a minibatch is "
                         f"drawn from one batch; pass optim.minibatch_size <= {fpb}, e.g. {max(fpb // 8, 1)}.")
    size, bs = cfg_get(cfg, "buffer.size"), cfg_get(cfg, "buffer.batch_size")
    if size is not None and bs is not None and int(bs) > int(size):
        raise ValueError(f"buffer.batch_size={bs} is larger than buffer.size={size}: the replay could never fill one "
                         f"sample; pass buffer.batch_size <= buffer.size.")
    scenario = cfg_get(cfg, "env.scenario")
    if scenario is not None:
        from drs_torchrl.envs.scenarios import get_scenario

        try:
            get_scenario(scenario)
        except ValueError as exc:
            raise ValueError(f"env.scenario={scenario!r} is invalid: {exc}") from None
    backend = cfg_get(cfg, "logger.backend")
    if backend is not None:
        from drs_torchrl.training.logger import BACKENDS

        if backend not in BACKENDS:
            raise ValueError(f"logger.backend={backend!r} is invalid: it must be one of {BACKENDS}; "
                             "e.g. logger.backend=csv (or none).")

def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, Mapping):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: list(node) if isinstance(node, tuple) else node}


def _matches(key: str, prefixes: tuple[str, ...]) -> bool:
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def check_resume(cfg: Any, ckpt: Mapping[str, Any], path: str | Path, n_iters: int) -> list[str]:
    """Checks that checkpoint ``ckpt`` (from ``path``) can continue a run of config ``cfg`` with ``n_iters`` iterations.

    Returns:
        The changed hyper-parameters outside :data:`RESUME_MUST_MATCH` and :data:`RESUME_IGNORED` (also warned).

    Raises:
        ResumeError: a key of :data:`RESUME_MUST_MATCH` differs (all such keys are named, with both values), or the
            checkpoint already holds ``n_iters`` iterations or more.
    """
    stored = ckpt.get("config")
    now = _plain(cfg)
    if isinstance(stored, Mapping):
        old, new = _flatten(stored), _flatten(now)
        keys = sorted(set(old) | set(new))
        diff = [k for k in keys if old.get(k, "<absent>") != new.get(k, "<absent>") and not _matches(k, RESUME_IGNORED)]
        strict = [k for k in diff if _matches(k, RESUME_MUST_MATCH)]
        if strict:
            lines = "; ".join(f"{k}: checkpoint {old.get(k, '<absent>')!r}, now {new.get(k, '<absent>')!r}" for k in strict)
            fix = " ".join(f"{k}={json.dumps(old[k])}" for k in strict if k in old)
            raise ResumeError(
                f"Cannot resume {str(path)!r}: the run config differs from the checkpoint's in {len(strict)} key(s) that "
                f"define the env, the data or the networks ({lines}). Resume with the checkpoint's values ({fix}), or "
                "start a new run without resume=."
            )
        soft = [k for k in diff if not _matches(k, RESUME_MUST_MATCH)]
        if soft:
            warnings.warn("resuming with changed hyper-parameters (the continuation is not the original run): "
                          + "; ".join(f"{k} {old.get(k, '<absent>')!r} -> {new.get(k, '<absent>')!r}" for k in soft),
                          stacklevel=2)
    else:
        soft = []
    done = int(ckpt["iteration"])
    if done >= n_iters:
        fpb = int(cfg_get(cfg, "collector.frames_per_batch"))
        raise ResumeError(
            f"Nothing to resume: {str(path)!r} is at iteration {done} ({ckpt['frames']} frames) and this run's budget is "
            f"{n_iters} iterations (collector.total_frames={cfg_get(cfg, 'collector.total_frames')}): the run is "
            f"already finished. To train on, raise the budget (e.g. collector.total_frames={(done + n_iters) * fpb}); "
            f"to evaluate it, run python recipes/evaluate.py checkpoints=[{path}]."
        )
    return soft


def check_writable(run_dir: str | Path) -> Path:
    """Creates ``run_dir`` (with its parents) and checks that files can be written in it, before a run starts.

    Returns:
        ``run_dir`` as a ``Path``.

    Raises:
        OSError: the folder cannot be created or written (read-only file system, no permission, a file of that name,
            a full disk), with the folder, the system's reason and the fix; raised before anything is built, so no
            iteration is trained and then lost for want of a place to write its checkpoint.

    Examples:
        >>> import tempfile
        >>> check_writable(Path(tempfile.mkdtemp()) / "run").is_dir()
        True
    """
    run_dir = Path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=run_dir, prefix=".write_check_"):
            pass
    except OSError as err:
        raise OSError(
            err.errno,
            f"the run folder {str(run_dir)!r} cannot be written ({type(err).__name__}: {err.strerror or err}): the "
            "checkpoints, history.jsonl and the W&B run go there. Pass a writable folder: hydra.run.dir=<folder> for "
            "a recipe (or run it from a folder you can write), run_dir=<folder> for Run.start.",
        ) from err
    return run_dir


def continue_history(history_path: Path, checkpoint: str | Path, frames: int, step_key: str = "frames") -> int:
    """Writes the checkpoint run's history rows up to ``frames`` into ``history_path``; returns the rows kept.

    The checkpoint's run folder is the parent of its ``checkpoints/`` folder. When it is the same folder, the rows
    after the checkpoint are dropped (they are about to be rewritten). Without a history there, a warning says the
    earlier curve is missing.
    """
    src = Path(checkpoint).resolve().parent.parent / "history.jsonl"
    history_path = Path(history_path)
    if not src.is_file():
        warnings.warn(f"resume: no history.jsonl next to the checkpoint ({src}); {history_path} starts at the "
                      "checkpoint, the earlier rows are missing.", stacklevel=2)
        return 0
    rows = [r for r in src.read_text().splitlines() if r.strip()]
    keep = [r for r in rows if json.loads(r).get(step_key, -1) <= frames]
    history_path.parent.mkdir(parents=True, exist_ok=True)
    history_path.write_text("".join(r + "\n" for r in keep))
    return len(keep)


def resume_command(checkpoint: str | Path, argv: list[str] | None = None) -> str:
    """The command line that resumes this process's recipe from ``checkpoint`` (its ``resume=`` replaced)."""
    argv = list(sys.argv if argv is None else argv)
    args = [a for a in argv[1:] if not a.startswith("resume=")]
    return shlex.join(["python", argv[0] if argv else "recipes/<recipe>.py", *args, f"resume={checkpoint}"])


class TrainingStopped(Exception):
    """A training run stopped before its budget, with a checkpoint it can resume from (the base of
    :class:`TrainingInterrupted` and :class:`CollectorWorkerDied`). The recipes catch it, print it (the reason, the
    checkpoint and the resume command) and exit with :attr:`exit_code`.

    Attributes:
        checkpoint (Path): the checkpoint of the last completed iteration.
        exit_code (int): the status the recipes exit with.
        resume (str): the command line that resumes the run from :attr:`checkpoint`.

    Examples:
        >>> stop = TrainingStopped("collection failed", "run/checkpoints/ckpt_000002.pt", argv=["recipes/ppo.py"])
        >>> stop.exit_code, stop.resume
        (1, 'python recipes/ppo.py resume=run/checkpoints/ckpt_000002.pt')
    """

    exit_code = 1

    def __init__(self, reason: str, checkpoint: str | Path, argv: list[str] | None = None) -> None:
        self.checkpoint = Path(checkpoint)
        self.resume = resume_command(checkpoint, argv)
        super().__init__(f"{reason}; checkpoint: {checkpoint}\nresume with:\n  {self.resume}")


class TrainingInterrupted(TrainingStopped):
    """Raised by :meth:`~drs_torchrl.training.Run.end_iteration` after a SIGINT/SIGTERM, once the checkpoint of the
    iteration is written, the collector shut down and the logger closed. The recipe decides how to exit (the
    recipes print the message and exit with :attr:`exit_code`); a notebook or a test simply catches it.

    Attributes:
        checkpoint (Path): the checkpoint written for the interrupted iteration.
        signum (int): the signal received.
        exit_code (int): ``128 + signum``, the shell's convention for a process ended by a signal.
        resume (str): the command line that resumes the run from :attr:`checkpoint`.

    Examples:
        >>> import signal
        >>> stop = TrainingInterrupted("run/checkpoints/ckpt_000003.pt", signal.SIGTERM, argv=["recipes/ppo.py"])
        >>> stop.exit_code, stop.checkpoint.name
        (143, 'ckpt_000003.pt')
        >>> print(stop)
        stopped by SIGTERM; checkpoint: run/checkpoints/ckpt_000003.pt
        resume with:
          python recipes/ppo.py resume=run/checkpoints/ckpt_000003.pt
    """

    def __init__(self, checkpoint: str | Path, signum: int, argv: list[str] | None = None) -> None:
        self.signum = int(signum)
        self.exit_code = 128 + self.signum
        super().__init__(f"stopped by {signal.Signals(self.signum).name}", checkpoint, argv)


def describe_exit(exitcode: int | None) -> str:
    """Says how a worker process ended, from its ``multiprocessing`` exit code (negative: the signal that ended it).

    Examples:
        >>> describe_exit(-9)
        "was killed by SIGKILL (exit code -9: from outside the run, often the kernel's out-of-memory killer; see dmesg)"
        >>> describe_exit(1)
        'exited with status 1 (an error in the worker: its traceback is printed above)'
    """
    if exitcode is None:
        return "is still running"
    if exitcode < 0:
        name = signal.Signals(-exitcode).name if -exitcode in signal.valid_signals() else f"signal {-exitcode}"
        why = {"SIGKILL": ": from outside the run, often the kernel's out-of-memory killer; see dmesg",
               "SIGTERM": ": from outside the run (kill, a job scheduler's time limit)"}.get(name, "")
        return f"was killed by {name} (exit code {exitcode}{why})"
    if exitcode == 0:
        return "exited (status 0) while the run still needed it (a signal to the whole process group?)"
    return f"exited with status {exitcode} (an error in the worker: its traceback is printed above)"


class CollectorWorkerDied(TrainingStopped):
    """Raised by :meth:`~drs_torchrl.training.Run.batches` when a collection worker process died (killed, out of
    memory, crashed), once the checkpoint of the last completed iteration is written and the collector shut down.

    Attributes:
        workers (list[tuple[int, int | None]]): ``(worker index, exit code)`` of each dead worker.
        checkpoint (Path): the checkpoint of the last completed iteration (written if the interval had not).
        resume (str): the command line that resumes the run from :attr:`checkpoint`.

    Examples:
        >>> died = CollectorWorkerDied([(1, -9)], 2, 3, "run/checkpoints/ckpt_000003.pt", argv=["recipes/ppo.py"])
        >>> print(died)  # doctest: +NORMALIZE_WHITESPACE
        collection worker 1 of 2 was killed by SIGKILL (exit code -9: from outside the run, often the kernel's
        out-of-memory killer; see dmesg) during iteration 4; the 3 completed iterations are kept; checkpoint:
        run/checkpoints/ckpt_000003.pt
        resume with:
          python recipes/ppo.py resume=run/checkpoints/ckpt_000003.pt
    """

    def __init__(self, workers: list[tuple[int, int | None]], num_workers: int, iteration: int,
                 checkpoint: str | Path, argv: list[str] | None = None) -> None:
        self.workers = [(int(i), code) for i, code in workers]
        dead = "; ".join(f"collection worker {i} of {num_workers} {describe_exit(code)}" for i, code in self.workers)
        super().__init__(f"{dead} during iteration {iteration + 1}; the {iteration} completed iterations are kept",
                         checkpoint, argv)


class CollectorWorkerHung(TrainingStopped):
    """Raised by :meth:`~drs_torchrl.training.Run.batches` when a collection worker did not answer within
    ``collector.worker_timeout_s`` (stopped by SIGSTOP or a debugger, deadlocked in SUMO), once the checkpoint of the
    last completed iteration is written, the worker killed and the collector shut down.

    Attributes:
        workers (list[tuple[int, int | None]]): ``(worker index, process id)`` of each worker that did not answer.
        timeout_s (float): the timeout (``collector.worker_timeout_s``).
        checkpoint (Path): the checkpoint of the last completed iteration (written if the interval had not).
        resume (str): the command line that resumes the run from :attr:`checkpoint`.

    Examples:
        >>> from drs_torchrl.training.collector import CollectorWorkerTimeout
        >>> err = CollectorWorkerTimeout([(1, None)], 2, 30.0, "deliver its batch")
        >>> hung = CollectorWorkerHung(err, 3, "run/checkpoints/ckpt_000003.pt", argv=["recipes/ppo.py"])
        >>> print(hung)  # doctest: +NORMALIZE_WHITESPACE
        collection worker 1 of 2 did not deliver its batch within collector.worker_timeout_s=30 s during iteration
        4; it was killed and the 3 completed iterations are kept; checkpoint: run/checkpoints/ckpt_000003.pt
        resume with:
          python recipes/ppo.py resume=run/checkpoints/ckpt_000003.pt
    """

    def __init__(self, timeout: Any, iteration: int, checkpoint: str | Path, argv: list[str] | None = None) -> None:
        self.workers, self.timeout_s = list(timeout.workers), float(timeout.timeout_s)
        killed = "it was" if len(self.workers) == 1 else "they were"
        super().__init__(f"{timeout} during iteration {iteration + 1}; {killed} killed and the {iteration} completed "
                         "iterations are kept", checkpoint, argv)


def dead_workers(collector: Any, wait: float = 0.0) -> list[tuple[int, int | None]]:
    """``(index, exit code)`` of the collector's worker processes that have ended (none for an in-process or a Ray
    collector). TorchRL closes the other workers once it sees one dead; the first dead one is the cause.

    Args:
        collector: a TorchRL collector.
        wait: seconds to wait for a worker to end when all still run (a worker's pipe closes, and the parent's
            read fails, a moment before its process has ended).
    """
    procs = list(getattr(collector, "procs", None) or ())
    if wait > 0:
        try:
            sentinels = [p.sentinel for p in procs if p.is_alive()]
        except ValueError:  # a closed process: TorchRL found one dead already
            sentinels = []
        if len(sentinels) == len(procs) and sentinels:
            mp_connection.wait(sentinels, timeout=wait)
    dead = []
    for i, proc in enumerate(procs):
        try:
            if proc.is_alive():
                continue
            dead.append((i, proc.exitcode))
        except ValueError:  # closed by TorchRL after it found another worker dead: not the cause
            continue
    return dead


class GracefulInterrupt:
    """SIGINT/SIGTERM handler of the training loop: the first signal asks for a checkpoint at the end of the current
    iteration (:meth:`requested`), the second raises ``KeyboardInterrupt`` at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.collector: Any = None
        self._previous: dict[int, Any] = {}

    def install(self) -> bool:
        """Installs the handlers (main thread only; False elsewhere)."""
        if threading.current_thread() is not threading.main_thread():
            return False
        self.signum = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            prev = signal.signal(sig, self._handle)
            if prev is not self._handle:
                self._previous[sig] = prev
        return True

    def uninstall(self) -> None:
        """Restores the previous handlers."""
        if threading.current_thread() is not threading.main_thread():
            return
        for sig, prev in self._previous.items():
            # None: a handler not installed from Python (signal.signal cannot reinstall it); the default is the closest
            signal.signal(sig, signal.SIG_DFL if prev is None else prev)
        self._previous.clear()
        self.collector = None

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            self.uninstall()
            raise KeyboardInterrupt(f"second signal {signal.Signals(signum).name}: stopping without a checkpoint")
        self.signum = signum
        print(f"\n{signal.Signals(signum).name} received: the run stops after this iteration and writes a checkpoint "
              "(send it again to stop now, without one).", file=sys.stderr, flush=True)

    @property
    def requested(self) -> bool:
        """A signal arrived since :meth:`install`."""
        return self.signum is not None

    def stop(self, checkpoint: Path, run_logger: Any = None) -> None:
        """Shuts the collector down, closes the logger, restores the previous handlers and raises
        :class:`TrainingInterrupted` (which carries ``checkpoint``, the signal and the resume command).

        Raises:
            TrainingInterrupted: always.
        """
        signum = int(self.signum or signal.SIGINT)
        if self.collector is not None:
            try:
                self.collector.shutdown()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        if run_logger is not None:
            run_logger.close()
        self.uninstall()
        raise TrainingInterrupted(checkpoint, signum)


#: The process-wide handler the recipes use (installed by :meth:`~drs_torchrl.training.Run.start`).
INTERRUPT = GracefulInterrupt()
