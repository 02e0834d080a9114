"""Small pieces every training recipe shares: seeding, the run folder, periodic checkpoints, the final evaluation,
and checkpoint evaluation (``recipes/evaluate.py``).
"""

from __future__ import annotations

import json
import random
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drs_torchrl.evaluation import EvaluationResult, evaluate_policy, summary_markdown
from drs_torchrl.training.builders import build_policy, cfg_get, make_env_factory
from drs_torchrl.training.checkpoint import load_checkpoint, save_checkpoint
from drs_torchrl.training.collector import make_collector
from drs_torchrl.training.reliability import INTERRUPT, check_resume, continue_history, validate_run_config
from drs_torchrl.training.stats import parameter_norms

__all__ = [
    "seed_everything", "hydra_run_dir", "Checkpointer", "final_evaluation", "evaluate_checkpoint", "start_run",
    "ReplayContents", "make_run_collector", "end_iteration",
]


def seed_everything(seed: int) -> None:
    """Seeds torch, numpy and Python's ``random``."""
    torch.manual_seed(int(seed))
    np.random.seed(int(seed) % 2**32)
    random.seed(int(seed))


def hydra_run_dir(default: str = ".") -> Path:
    """The output folder of the current Hydra job (``hydra.run.dir`` / the sweep subdir), else ``default``."""
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ImportError, ValueError):
        return Path(default)


class Checkpointer:
    """Writes ``<run_dir>/checkpoints/ckpt_<iteration>.pt`` every ``interval`` iterations and ``last.pt`` at the end.

    Args:
        run_dir: the run folder.
        algorithm: stored in the file and checked on resume.
        components: ``{name: obj with state_dict}`` saved every time.
        config: the run config (stored, plain).
        interval: iterations between checkpoints (0 or less: only the final one).
    """

    def __init__(self, run_dir: str | Path, algorithm: str, components: Mapping[str, Any], config: Any, interval: int) -> None:
        self.dir = Path(run_dir) / "checkpoints"
        self.algorithm, self.components, self.config, self.interval = algorithm, components, config, int(interval)
        self.last: Path | None = None

    def save(self, iteration: int, frames: int, name: str | None = None, extra: Mapping[str, Any] | None = None) -> Path:
        """Saves now (``ckpt_<iteration:06d>.pt`` unless ``name``)."""
        path = self.dir / (name or f"ckpt_{iteration:06d}.pt")
        self.last = save_checkpoint(path, algorithm=self.algorithm, iteration=iteration, frames=frames,
                                    components=self.components, config=self.config, extra=extra)
        return self.last

    def maybe_save(self, iteration: int, frames: int, extra: Mapping[str, Any] | None = None) -> Path | None:
        """Saves when ``iteration`` (completed iterations) is a multiple of ``interval``."""
        if self.interval > 0 and iteration % self.interval == 0:
            return self.save(iteration, frames, extra=extra)
        return None

    def resume(self, path: str | Path) -> dict[str, Any]:
        """Loads ``path`` into the components and restores the RNG states (call after building the collector)."""
        return load_checkpoint(path, algorithm=self.algorithm, components=self.components, restore_rng=True)


def _print_summary(title: str, summary: Mapping[str, float]) -> str:
    table = summary_markdown(summary, title=title)
    print(table, flush=True)
    return table


def final_evaluation(cfg: Any, algorithm: str, actor: Any, run_dir: str | Path, run_logger: Any = None,
                     step: int = 0) -> EvaluationResult | None:
    """Evaluates ``actor`` on ``cfg.eval.episodes`` evaluation seeds (0 skips), prints and writes the summary."""
    episodes = int(cfg_get(cfg, "eval.episodes", 0))
    if episodes <= 0:
        return None
    env = make_env_factory(cfg, algorithm)()
    try:
        res = evaluate_policy(env, actor, episodes=episodes, deterministic=bool(cfg_get(cfg, "eval.deterministic", True)),
                              progress=bool(cfg_get(cfg, "progress", True)))
    finally:
        env.close()
    title = f"{algorithm} on {cfg_get(cfg, 'env.scenario')} (seed {cfg_get(cfg, 'seed')}), {len(res.seeds)} evaluation episodes"
    table = _print_summary(title, res.summary)
    run_dir = Path(run_dir)
    (run_dir / "eval.md").write_text(table + "\n")
    (run_dir / "eval.json").write_text(json.dumps({"algorithm": algorithm, "scenario": cfg_get(cfg, "env.scenario"),
                                                   "seed": cfg_get(cfg, "seed"), "summary": res.summary,
                                                   "seeds": res.seeds}, indent=2) + "\n")
    if run_logger is not None:
        run_logger.log({f"eval/{k}": v for k, v in res.summary.items()}, step=step)
    return res


def evaluate_checkpoint(path: str | Path, *, episodes: int = 200, scenario: str | None = None,
                        deterministic: bool = True, progress: bool = True, overrides: Mapping[str, Any] | None = None,
                        seeds: Sequence[int] | None = None) -> tuple[EvaluationResult, dict[str, Any]]:
    """Rebuilds the env and policy of a checkpoint from its stored config and evaluates it.

    Args:
        path: a ``ckpt_*.pt`` written by a recipe.
        episodes: evaluation episodes (fixed evaluation seeds of the scenario).
        scenario: evaluate on another scenario than the one trained on.
        deterministic: greedy / arg-max actions.
        progress: a tqdm bar.
        overrides: ``{"env.horizon": 50, ...}`` applied to the stored config.
        seeds: explicit episode seeds instead of the evaluation seeds (e.g. training-range validation seeds for
            tuning, so that nothing is ever tuned on the evaluation seeds).

    Returns:
        ``(result, checkpoint)``.
    """
    ckpt = load_checkpoint(path)
    algorithm, cfg = ckpt["algorithm"], dict(ckpt["config"] or {})
    cfg = json.loads(json.dumps(cfg))  # deep copy
    if scenario is not None:
        cfg.setdefault("env", {})["scenario"] = scenario
    for dotted, value in (overrides or {}).items():
        node = cfg
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    env = make_env_factory(cfg, algorithm)()
    try:
        actor, modules = build_policy(algorithm, cfg, env.full_action_spec)
        load_checkpoint(path, algorithm=algorithm, components={f"model.{k}": m for k, m in modules.items()})
        res = evaluate_policy(env, actor, seeds=seeds, episodes=episodes, deterministic=deterministic, progress=progress)
    finally:
        env.close()
    return res, ckpt


def start_run(cfg: Any, algorithm: str) -> tuple[Path, Any, int, int]:
    """Seeds, then opens the run: ``(run_dir, run_logger, start_iteration, frames)``.

    The config is validated first (:func:`~drs_torchrl.training.reliability.validate_run_config`). With
    ``cfg.resume`` set, the checkpoint's algorithm and config are checked
    (:func:`~drs_torchrl.training.reliability.check_resume`: incompatible keys and a finished run are refused) and
    the start iteration / frame count come from it (its weights and RNG states are loaded later by
    :meth:`Checkpointer.resume`, after the collector exists); the run's ``history.jsonl`` starts with the
    checkpoint run's rows up to the checkpoint's frame count, so it holds the whole run. SIGINT/SIGTERM handlers are
    installed (:data:`~drs_torchrl.training.reliability.INTERRUPT`): :func:`end_iteration` then checkpoints and
    exits with the resume command.
    """
    from omegaconf import OmegaConf

    from drs_torchrl.training.logger import RunLogger, make_logger

    validate_run_config(cfg)
    torch.set_num_threads(int(cfg_get(cfg, "torch_threads", 1)))
    seed_everything(int(cfg.seed))
    run_dir = hydra_run_dir()
    start, frames = 0, 0
    if cfg_get(cfg, "resume"):
        head = load_checkpoint(cfg.resume, algorithm=algorithm)
        n_iters = int(cfg.collector.total_frames) // int(cfg.collector.frames_per_batch)
        check_resume(cfg, head, cfg.resume, n_iters)
        start, frames = int(head["iteration"]), int(head["frames"])
    logger = make_logger(
        str(cfg_get(cfg, "logger.backend", "wandb")), algorithm=algorithm, scenario=str(cfg.env.scenario),
        seed=int(cfg.seed), log_dir=run_dir, project=str(cfg_get(cfg, "logger.project", "drs_torchrl")),
        config=OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg),
    )
    run_logger = RunLogger(run_dir, logger, append=bool(start))
    if start:
        continue_history(run_logger.history_path, cfg.resume, frames)
    INTERRUPT.install()
    return run_dir, run_logger, start, frames


class ReplayContents:
    """Checkpoint adapter for a replay buffer: stores its items (in storage order) as plain tensors.

    ``load_state_dict`` empties the buffer and extends it with the stored items, so priorities set at insertion
    (the risk priorities of :class:`~drs_torchrl.data.RiskPrioritizedSampler`) are recomputed identically. The write
    cursor of a wrapped circular buffer and the sampler's random stream are not restored: a resumed DQN run continues
    with the same replay contents, not with bit-identical sampling (PPO-family recipes resume exactly).
    """

    def __init__(self, buffer: Any) -> None:
        self.buffer = buffer

    def state_dict(self) -> dict[str, Any]:
        n = len(self.buffer)
        if n == 0:
            return {"n": 0}
        items = self.buffer[torch.arange(n)]
        return {"n": n, "items": items.exclude("index", "priority_weight").to_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        from tensordict import TensorDict

        self.buffer.empty()
        if state["n"]:
            self.buffer.extend(TensorDict.from_dict(state["items"], batch_size=[state["n"]]))


def make_run_collector(cfg: Any, env_factory: Any, policy: Any, checkpointer: Checkpointer,
                       start_iter: int) -> tuple[Any, int]:
    """The collector of a training recipe, and its number of iterations; resumes ``cfg.resume`` if set.

    The collector gets ``(n_iters - start_iter) * frames_per_batch`` frames (``collector.*`` of the config). The
    checkpoint is loaded *after* the collector is built (building it draws random numbers, and the restored RNG
    states must win), then the policy weights are pushed to the workers.

    Returns:
        ``(collector, n_iters)`` with ``n_iters = total_frames // frames_per_batch``.
    """
    fpb = int(cfg.collector.frames_per_batch)
    n_iters = int(cfg.collector.total_frames) // fpb
    collector = make_collector(env_factory, policy, frames_per_batch=fpb, total_frames=max(n_iters - start_iter, 1) * fpb,
                               num_workers=int(cfg.collector.num_workers),
                               reset_at_each_iter=bool(cfg.collector.reset_at_each_iter))
    if cfg.resume:
        checkpointer.resume(cfg.resume)
        collector.update_policy_weights_()
    INTERRUPT.collector = collector  # shut down on SIGINT/SIGTERM (end_iteration)
    return collector, n_iters


def end_iteration(log: dict[str, float], *, iteration: int, frames: int, batch_frames: int, t0: float,
                  t_collect: float, modules: Mapping[str, torch.nn.Module], run_logger: Any,
                  checkpointer: Checkpointer, pbar: Any, show: Mapping[str, str] | None = None) -> None:
    """The bookkeeping that closes every training iteration of the recipes.

    Adds the parameter norms, ``frames``, ``iteration`` and the frame rates (``time/fps`` of the whole iteration since
    ``t0``, ``time/collect_fps`` of the collection that took ``t_collect`` seconds) to ``log``, logs it at step
    ``frames``, writes a checkpoint when ``iteration`` hits the interval, and advances the progress bar, whose
    postfix shows the task return, the collision rate and ``show`` (postfix name -> log key).

    After a SIGINT/SIGTERM (see :func:`start_run`) it writes a checkpoint of this iteration (if the interval did not
    just write one), prints the resume command and exits with status 128 + the signal number.
    """
    dt_iter = time.perf_counter() - t0
    log.update(parameter_norms(modules))
    log.update({"frames": frames, "iteration": iteration, "time/fps": batch_frames / dt_iter,
                "time/collect_fps": batch_frames / max(t_collect, 1e-9)})
    run_logger.log(log, step=frames)
    saved = checkpointer.maybe_save(iteration, frames)
    pbar.update(batch_frames)
    pbar.set_postfix(ret=f"{log['train/task_return']:.2f}", cr=f"{log['train/collision_rate']:.0f}%",
                     **{name: f"{log[key]:.2f}" for name, key in (show or {}).items()})
    if INTERRUPT.requested:
        pbar.close()
        INTERRUPT.stop(saved or checkpointer.save(iteration, frames), run_logger)
