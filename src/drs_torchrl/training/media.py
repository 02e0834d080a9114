"""Media and feedback of a run's evaluations: the summary as a table, the collision-type shares, one episode as a GIF,
and the end-of-run summary (where the checkpoint, the W&B run and the GIF are; the command that evaluates it).

:func:`~drs_torchrl.training.final_evaluation` (what :meth:`Run.finish <drs_torchrl.training.Run.finish>` runs for
every recipe), and every ``cfg.eval.interval`` iterations :func:`periodic_evaluation` (what
:meth:`Run.end_iteration <drs_torchrl.training.Run.end_iteration>` runs), call :func:`log_evaluation` after scoring
the policy: the summary (``eval/<metric>``) and the
collision-type counts and shares (``eval/collisions/<type>``, ``eval/collision_share/<type>``) go to the run's
history and every logger as scalars, in one history row;
the first evaluation episode is replayed and drawn by the top-down renderer
(:func:`~drs_torchrl.evaluation.episode_frames`: per AV its risk, and alpha for DRS-PPO, on every frame) into
``<run_dir>/media/eval_<frames>.gif`` (short and downsampled, ``cfg.eval.gif*``; ``eval.gif=false`` turns it off);
with the W&B backend the summary and the collision types are logged as ``wandb.Table`` (``eval/summary``,
``eval/collision_types``) and the GIF as a ``wandb.Video`` (``eval/episode``), all in the offline run.
:func:`run_summary` is the text :meth:`Run.finish <drs_torchrl.training.Run.finish>` prints last.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from drs_torchrl.evaluation import METRIC_LABELS, EvaluationResult, episode_frames, save_gif
from drs_torchrl.evaluation.metrics import COLLISION_TYPES, collision_shares

__all__ = ["GIF_DEFAULTS", "evaluation_gif", "log_evaluation", "periodic_evaluation", "run_summary"]

#: ``cfg.eval`` keys of the evaluation GIF and their defaults: on, 480 x 160 px, 4 frames/s, at most 60 frames.
GIF_DEFAULTS: dict[str, Any] = {"gif": True, "gif_size": (480, 160), "gif_fps": 4.0, "gif_max_frames": 60}


def _gif_options(eval_cfg: Mapping[str, Any] | None) -> dict[str, Any]:
    opts = {**GIF_DEFAULTS, **{k: v for k, v in dict(eval_cfg or {}).items() if k in GIF_DEFAULTS}}
    size = tuple(int(v) for v in opts["gif_size"]) if not isinstance(opts["gif_size"], str) else ()
    if len(size) != 2 or min(size) < 16:
        raise ValueError(f"eval.gif_size={opts['gif_size']!r} must be [width, height] in pixels (>= 16 each), e.g. "
                         "eval.gif_size=[480,160].")
    if isinstance(opts["gif_max_frames"], bool) or int(opts["gif_max_frames"]) < 2:
        raise ValueError(f"eval.gif_max_frames={opts['gif_max_frames']!r} must be an integer >= 2, e.g. 60.")
    if not float(opts["gif_fps"]) > 0:
        raise ValueError(f"eval.gif_fps={opts['gif_fps']!r} must be > 0 frames per second, e.g. 4.")
    return {"gif": bool(opts["gif"]), "size": size, "fps": float(opts["gif_fps"]),
            "max_frames": int(opts["gif_max_frames"])}


def evaluation_gif(env: Any, policy: Callable, seed: int, path: str | Path, *, title: str | None = None,
                   size: tuple[int, int] = (480, 160), fps: float = 4.0, max_frames: int = 60) -> Path:
    """Replays one evaluation episode (deterministic actions) and writes it as a short, downsampled GIF.

    The episode is rendered with :func:`~drs_torchrl.evaluation.episode_frames` (a camera following the AVs; per AV
    its risk, and alpha when the env schedules it, in the caption); an episode longer than ``max_frames`` frames
    keeps ``max_frames`` evenly spaced ones (always the first and the last).

    Args:
        env: the evaluation env (transformed as in training).
        policy: the actor.
        seed: the episode seed (the first evaluation seed: the evaluation's first episode).
        path: the ``.gif`` to write.
        title: caption prefix (e.g. ``"DRS-PPO lveb"``).
        size: ``(width, height)`` in pixels.
        fps: frames per second of the GIF.
        max_frames: most frames kept.

    Returns:
        The path written.

    Examples:
        >>> import tempfile, pathlib
        >>> from PIL import Image
        >>> from drs_torchrl.envs import MaskedRandomPolicy, make_env
        >>> from drs_torchrl.training.media import evaluation_gif
        >>> env = make_env("lveb", n_av=1, horizon=30)
        >>> gif = evaluation_gif(env, MaskedRandomPolicy(seed=0), 1, pathlib.Path(tempfile.mkdtemp()) / "ep.gif",
        ...                      size=(120, 40), max_frames=5)
        >>> Image.open(gif).n_frames, Image.open(gif).size
        (5, (120, 40))
        >>> env.close()
    """
    frames = episode_frames(env, policy, int(seed), size=tuple(size), title=title, trajectories=True)
    if len(frames) > max_frames:
        keep = np.unique(np.linspace(0, len(frames) - 1, int(max_frames)).round().astype(int))
        frames = [frames[i] for i in keep]
    return save_gif(frames, path, fps=fps)


def _wandb_run(run_logger: Any) -> Any:
    """The W&B run behind a :class:`~drs_torchrl.training.RunLogger` (or a TorchRL logger), else None."""
    from torchrl.record.loggers import WandbLogger

    logger = getattr(run_logger, "logger", run_logger)
    return logger.experiment if isinstance(logger, WandbLogger) else None


def log_evaluation(run_logger: Any, result: EvaluationResult, *, step: int, gif: Path | None = None,
                         prefix: str = "eval") -> dict[str, Any]:
    """Logs an evaluation: its summary and collision types as scalars (one history row) and, to W&B, the summary
    and collision tables and the GIF.

    Args:
        run_logger: the run's :class:`~drs_torchrl.training.RunLogger` (history + its TorchRL logger), or None.
        result: the evaluation (:func:`~drs_torchrl.evaluation.evaluate_policy`).
        step: the step (frames) the evaluation belongs to.
        gif: the episode GIF (:func:`evaluation_gif`), if one was made.
        prefix: the key prefix.

    Returns:
        ``{"collisions": {type: count}, "collision_shares": {type: share}, "gif": path or None, "wandb": [keys]}``.

    Examples:
        >>> import json, tempfile, pathlib, torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.evaluation import EvaluationResult
        >>> from drs_torchrl.training import RunLogger
        >>> from drs_torchrl.training.media import log_evaluation
        >>> res = EvaluationResult(TensorDict({}, [2]), {"cr": 50.0, "episodes": 2}, [1, 2], 80,
        ...                        {"av_av": 0.0, "bv_ahead": 1.0, "bv_side": 0.0, "ped": 1.0, "off_road": 0.0})
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> out = log_evaluation(RunLogger(d), res, step=80)
        >>> out["collision_shares"]
        {'av_av': 0.0, 'bv_ahead': 0.5, 'bv_side': 0.0, 'ped': 0.5}
        >>> json.loads((d / "history.jsonl").read_text())["eval/collision_share/ped"]
        0.5
    """
    counts = {t: float(result.collisions.get(t, 0.0)) for t in (*COLLISION_TYPES, "off_road")
              if t in result.collisions or t in COLLISION_TYPES}
    shares = collision_shares(counts)
    out: dict[str, Any] = {"collisions": counts, "collision_shares": shares, "gif": gif, "wandb": []}
    if run_logger is None:
        return out
    scalars = {f"{prefix}/{k}": v for k, v in result.summary.items()}
    if result.collisions:
        scalars.update({f"{prefix}/collisions/{t}": v for t, v in counts.items()})
        scalars.update({f"{prefix}/collision_share/{t}": v for t, v in shares.items()})
    run_logger.log(scalars, step=step)  # one history row per evaluation
    exp = _wandb_run(run_logger)
    if exp is not None:
        import wandb

        rows = [[k, "Episodes" if k == "episodes" else METRIC_LABELS.get(k, k), float(v)]
                for k, v in result.summary.items()]
        payload: dict[str, Any] = {
            f"{prefix}/summary": wandb.Table(columns=["metric", "label", "value"], data=rows),
            f"{prefix}/collision_types": wandb.Table(columns=["type", "count", "share"],
                                                     data=[[t, counts[t], shares[t]] for t in COLLISION_TYPES]),
        }
        if gif is not None:
            payload[f"{prefix}/episode"] = wandb.Video(str(gif), format="gif")
        exp.log({**payload, "frames": int(step)})
        out["wandb"] = sorted(payload)
    return out


def periodic_evaluation(run: Any, policy: Any) -> bool:
    """The evaluation during training: every ``cfg.eval.interval`` iterations (0 or unset: never; the final one is
    :meth:`Run.finish <drs_torchrl.training.Run.finish>`'s), ``policy`` is evaluated like the final evaluation, with
    the same media (``eval/*`` at the current frames, ``media/eval_<frames>.gif``, the W&B tables and GIF).

    ``policy`` is the collection policy (deterministic actions: an e-greedy wrapper acts greedily). libsumo holds
    one simulation per process, so while the collector's env runs in this process (``collector.num_workers=1``
    with ``env.backend=libsumo``) the evaluation env runs over TraCI (the same simulation, in a SUMO process of
    its own). Called by :meth:`Run.end_iteration <drs_torchrl.training.Run.end_iteration>`; returns whether it
    evaluated.
    """
    from drs_torchrl.training.builders import _plain, cfg_get
    from drs_torchrl.training.recipe import final_evaluation

    from drs_torchrl.training.reliability import INTERRUPT

    interval = int(cfg_get(run.cfg, "eval.interval", 0) or 0)
    if interval <= 0 or run.iteration % interval or run.iteration >= run.n_iters or policy is None:
        return False
    if INTERRUPT.requested:  # a SIGINT/SIGTERM is pending: checkpoint and stop first
        return False
    cfg = run.cfg
    in_process = int(cfg_get(cfg, "collector.num_workers", 1)) == 1 and cfg_get(cfg, "collector.backend", "local") == "local"
    if in_process and cfg_get(cfg, "env.backend", "libsumo") == "libsumo":
        cfg = json.loads(json.dumps(_plain(cfg)))
        cfg.setdefault("env", {})["backend"] = "traci"
    return final_evaluation(cfg, run.algorithm.name, policy, run.dir, run.logger, step=run.frames) is not None


def _wandb_dir(run_logger: Any) -> Path | None:
    exp = _wandb_run(run_logger)
    try:
        return Path(exp.dir).parent if exp is not None else None  # <run_dir>/wandb/offline-run-*/files -> the run
    except Exception:  # a finished run may no longer answer
        return None


def run_summary(run_dir: str | Path, checkpoint: str | Path, run_logger: Any = None, *, algorithm: str = "",
                evaluation: Mapping[str, Any] | None = None) -> str:
    """The end-of-run text: where the checkpoint, the W&B run and the evaluation GIF are, and how to evaluate.

    Args:
        run_dir: the run folder.
        checkpoint: the final checkpoint (``last.pt``).
        run_logger: the run's logger (call before it is closed: a finished W&B run no longer names its folder).
        algorithm: named in the headline.
        evaluation: what :func:`~drs_torchrl.training.final_evaluation` returned in ``eval.json`` (for the GIF),
            default read from ``<run_dir>/eval.json``.

    Returns:
        A few lines; the last is the command that evaluates the checkpoint (``recipes/evaluate.py``).

    Examples:
        >>> from drs_torchrl.training.media import run_summary
        >>> print(run_summary("outputs/run", "outputs/run/checkpoints/last.pt", algorithm="cppo"))
        run finished (cppo): outputs/run
          checkpoint: outputs/run/checkpoints/last.pt
          W&B run:    none (logger.backend is not wandb)
          GIF:        none (no final evaluation, or eval.gif=false)
          evaluate:   python recipes/evaluate.py 'checkpoints=[outputs/run/checkpoints/last.pt]' episodes=200
    """
    run_dir = Path(run_dir)
    if evaluation is None:
        path = run_dir / "eval.json"
        evaluation = json.loads(path.read_text()) if path.is_file() else {}
    wandb_dir = _wandb_dir(run_logger)
    gif = (evaluation.get("media") or {}).get("gif")
    wb = (f"{wandb_dir} (offline; upload with: wandb sync {wandb_dir})" if wandb_dir is not None
          else "none (logger.backend is not wandb)")
    lines = [
        f"run finished{f' ({algorithm})' if algorithm else ''}: {run_dir}",
        f"  checkpoint: {checkpoint}",
        f"  W&B run:    {wb}",
        f"  GIF:        {gif or 'none (no final evaluation, or eval.gif=false)'}",
        f"  evaluate:   python recipes/evaluate.py {shlex.quote(f'checkpoints=[{checkpoint}]')} episodes=200",
    ]
    return "\n".join(lines)
