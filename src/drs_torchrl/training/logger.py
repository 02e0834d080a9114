"""Run logging over TorchRL's loggers: W&B offline by default, CSV, or none, plus a local ``history.jsonl``.

:func:`make_logger` builds the TorchRL logger from ``backend`` (``"wandb"`` is always offline here: no network is
ever needed; upload later with ``wandb sync <run_dir>/wandb/offline-run-*``). :class:`RunLogger` wraps it: every
:meth:`RunLogger.log` call goes to the TorchRL logger *and* appends one JSON line to ``<run_dir>/history.jsonl``,
which the figures of :mod:`drs_torchrl.evaluation.figures` read whatever the backend.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torchrl.record.loggers import CSVLogger, Logger, WandbLogger

__all__ = ["BACKENDS", "make_logger", "run_name", "RunLogger"]

BACKENDS = ("wandb", "csv", "none")


def run_name(algorithm: str, scenario: str, seed: int, suffix: str | None = None) -> str:
    """``"<algorithm>_<scenario>_s<seed>"`` (plus ``_<suffix>``), the experiment name of a run.

    Examples:
        >>> from drs_torchrl.training import run_name
        >>> run_name("drs_ppo", "lveb", 3)
        'drs_ppo_lveb_s3'
    """
    name = f"{algorithm}_{scenario}_s{seed}"
    return f"{name}_{suffix}" if suffix else name


def make_logger(
    backend: str,
    *,
    algorithm: str,
    scenario: str,
    seed: int,
    log_dir: str | os.PathLike,
    project: str = "drs_torchrl",
    name: str | None = None,
    group: str | None = None,
    config: Mapping[str, Any] | None = None,
) -> Logger | None:
    """Builds a TorchRL logger.

    Args:
        backend: ``"wandb"`` (offline run under ``<log_dir>/wandb``), ``"csv"`` (``<log_dir>/<name>/scalars``) or
            ``"none"``.
        algorithm, scenario, seed: name the run (:func:`run_name`) and tag it.
        log_dir: where the logger writes.
        project: the W&B project.
        name: overrides the run name.
        group: W&B group (default ``"<algorithm>_<scenario>"``, so seeds of one setting group together).
        config: hyper-parameters logged with the run.

    Returns:
        The logger, or None for ``"none"``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"logger.backend={backend!r} is not one of {BACKENDS}; e.g. logger.backend=csv.")
    name = name or run_name(algorithm, scenario, seed)
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    if backend == "none":
        return None
    if backend == "csv":
        logger: Logger = CSVLogger(exp_name=name, log_dir=str(log_dir))
    else:
        os.environ.setdefault("WANDB_SILENT", "true")
        logger = WandbLogger(
            exp_name=name,
            offline=True,
            save_dir=str(log_dir),
            project=project,
            group=group or f"{algorithm}_{scenario}",
            tags=[algorithm, scenario, f"seed{seed}"],
            log_env_packages=False,
        )
    if config is not None:
        logger.log_hparams(dict(config))
    return logger


class RunLogger:
    """Logs scalars to a TorchRL logger (or none) and to ``<run_dir>/history.jsonl``.

    Args:
        run_dir: the run's folder (created).
        logger: a TorchRL logger or None.
        append: keep an existing history (resume) instead of starting a new one.

    Examples:
        >>> import tempfile, json, pathlib
        >>> from drs_torchrl.training import RunLogger
        >>> d = tempfile.mkdtemp()
        >>> log = RunLogger(d, logger=None)
        >>> log.log({"train/return": 1.5, "frames": 100}, step=100)
        >>> json.loads((pathlib.Path(d) / "history.jsonl").read_text())["train/return"]
        1.5
    """

    def __init__(self, run_dir: str | os.PathLike, logger: Logger | None = None, *, append: bool = False) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.logger = logger
        self.history_path = self.run_dir / "history.jsonl"
        if not append and self.history_path.exists():
            self.history_path.unlink()

    def truncate(self, max_step: int, step_key: str = "frames") -> None:
        """Drops history rows after ``max_step`` (a resumed run rewrites the iterations after its checkpoint)."""
        if not self.history_path.exists():
            return
        rows = [r for r in self.history_path.read_text().splitlines() if r.strip()]
        keep = [r for r in rows if json.loads(r).get(step_key, -1) <= max_step]
        self.history_path.write_text("".join(r + "\n" for r in keep))

    def log(self, scalars: Mapping[str, float], step: int) -> None:
        """Logs scalars: all to the history, finite ones to the TorchRL logger.

        NaN and inf stay visible in ``history.jsonl`` as the JSON extensions ``NaN``, ``Infinity`` and ``-Infinity``
        (what Python's ``json`` writes and reads back as floats; ``pandas.read_json`` reads them too), never as
        ``null``. W&B and CSV only get the finite values.
        """
        clean = {k: float(v) for k, v in scalars.items()}
        if self.logger is not None:
            for k, v in clean.items():
                if math.isfinite(v):
                    self.logger.log_scalar(k, v, step=step)
        row = dict(clean)
        row.setdefault("step", step)
        with self.history_path.open("a") as f:
            f.write(json.dumps(row) + "\n")

    def log_text(self, name: str, text: str) -> None:
        """Writes ``<run_dir>/<name>`` (e.g. the evaluation table)."""
        (self.run_dir / name).write_text(text)

    def close(self) -> None:
        """Finishes the W&B run, if any."""
        exp = getattr(self.logger, "experiment", None)
        if isinstance(self.logger, WandbLogger) and exp is not None:
            exp.finish()
