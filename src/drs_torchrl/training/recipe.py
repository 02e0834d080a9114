"""Small pieces every training recipe shares: seeding, the run folder, periodic checkpoints, the final evaluation,
and checkpoint evaluation (``recipes/evaluate.py``). :class:`~drs_torchrl.training.Run` puts them together.
"""

from __future__ import annotations

import json
import random
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drs_torchrl.evaluation import EvaluationResult, evaluate_policy, summary_markdown
from drs_torchrl.training.algorithms import ALGORITHMS, build_policy
from drs_torchrl.training.builders import cfg_get, make_env_factory
from drs_torchrl.training.checkpoint import load_checkpoint, save_checkpoint
from drs_torchrl.training.media import _gif_options, evaluation_gif, log_evaluation

__all__ = ["seed_everything", "hydra_run_dir", "Checkpointer", "final_evaluation", "evaluate_checkpoint", "load_policy",
           "ReplayContents"]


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

    Examples:
        >>> import tempfile, torch
        >>> from drs_torchrl.training import Checkpointer
        >>> net = torch.nn.Linear(2, 1)
        >>> ckpt = Checkpointer(tempfile.mkdtemp(), "cppo", {"model.critic": net}, {"seed": 0}, interval=2)
        >>> ckpt.maybe_save(1, 100), ckpt.maybe_save(2, 200).name
        (None, 'ckpt_000002.pt')
        >>> with torch.no_grad():
        ...     _ = net.weight.zero_()
        >>> ckpt.resume(ckpt.last)["frames"], bool(net.weight.abs().sum() > 0)
        (200, True)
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
    """Evaluates ``actor`` on ``cfg.eval.episodes`` evaluation seeds (0 skips), prints and writes the summary.

    Writes ``eval.md`` and ``eval.json`` (summary, seeds, collision types, media) in ``run_dir`` and logs the
    summary (``eval/<metric>``) at ``step``; then the media of :mod:`drs_torchrl.training.media`: the collision-type
    counts and shares, the first episode as ``media/eval_<step>.gif`` (unless ``cfg.eval.gif`` is false) and, with
    W&B, the summary and collision tables and the GIF. Every recipe's evaluation goes through here.
    """
    episodes = int(cfg_get(cfg, "eval.episodes", 0))
    if episodes <= 0:
        return None
    gif_opts = _gif_options(cfg_get(cfg, "eval"))
    run_dir = Path(run_dir)
    label = ALGORITHMS[algorithm].label if algorithm in ALGORITHMS else algorithm
    gif = None
    env = make_env_factory(cfg, algorithm)()
    try:
        res = evaluate_policy(env, actor, episodes=episodes, deterministic=bool(cfg_get(cfg, "eval.deterministic", True)),
                              progress=bool(cfg_get(cfg, "progress", True)))
        if gif_opts["gif"]:  # the first evaluation episode again (deterministic), drawn
            gif = evaluation_gif(env, actor, res.seeds[0], run_dir / "media" / f"eval_{int(step):06d}.gif",
                                 title=f"{label} {cfg_get(cfg, 'env.scenario')}", size=gif_opts["size"],
                                 fps=gif_opts["fps"], max_frames=gif_opts["max_frames"])
    finally:
        env.close()
    title = f"{algorithm} on {cfg_get(cfg, 'env.scenario')} (seed {cfg_get(cfg, 'seed')}), {len(res.seeds)} evaluation episodes"
    table = _print_summary(title, res.summary)
    (run_dir / "eval.md").write_text(table + "\n")
    media = log_evaluation(run_logger, res, step=step, gif=gif)  # eval/<metric>, collision types, W&B media
    (run_dir / "eval.json").write_text(json.dumps({"algorithm": algorithm, "scenario": cfg_get(cfg, "env.scenario"),
                                                   "seed": cfg_get(cfg, "seed"), "step": step, "summary": res.summary,
                                                   "seeds": res.seeds, "collisions": media["collisions"],
                                                   "collision_shares": media["collision_shares"],
                                                   "media": {"gif": str(gif) if gif else None}}, indent=2) + "\n")
    return res


def evaluate_checkpoint(path: str | Path, *, episodes: int = 200, scenario: str | None = None,
                        deterministic: bool = True, progress: bool | Any = True, overrides: Mapping[str, Any] | None = None,
                        seeds: Sequence[int] | None = None) -> tuple[EvaluationResult, dict[str, Any]]:
    """Rebuilds the env and policy of a checkpoint from its stored config and evaluates it.

    Args:
        path: a ``ckpt_*.pt`` written by a recipe.
        episodes: evaluation episodes (fixed evaluation seeds of the scenario).
        scenario: evaluate on another scenario than the one trained on.
        deterministic: greedy / arg-max actions.
        progress: a tqdm bar of its own (True), none (False), or a bar to advance by one per episode
            (:func:`~drs_torchrl.evaluation.progress_bar`).
        overrides: ``{"env.horizon": 50, ...}`` applied to the stored config.
        seeds: explicit episode seeds instead of the evaluation seeds (e.g. training-range validation seeds for
            tuning, so that nothing is ever tuned on the evaluation seeds).

    Returns:
        ``(result, checkpoint)``.
    """
    env, actor, ckpt = load_policy(path, scenario=scenario, overrides=overrides)
    try:
        res = evaluate_policy(env, actor, seeds=seeds, episodes=episodes, deterministic=deterministic, progress=progress)
    finally:
        env.close()
    return res, ckpt


def load_policy(path: str | Path, *, scenario: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> tuple[Any, Any, dict[str, Any]]:
    """The env and the trained actor of a checkpoint, rebuilt from its stored config (the env as in training, with
    its transforms, so that the actor sees the same inputs).

    Args:
        path: a ``ckpt_*.pt`` written by a recipe.
        scenario: build the env on another scenario than the one trained on.
        overrides: ``{"env.horizon": 50, ...}`` applied to the stored config.

    Returns:
        ``(env, actor, checkpoint)``; the caller closes the env. ``checkpoint["config"]`` is the stored config
        (without the overrides).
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
    except BaseException:
        env.close()
        raise
    return env, actor, ckpt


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
