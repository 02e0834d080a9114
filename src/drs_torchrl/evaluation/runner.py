"""Evaluation runner: a policy on a scenario's fixed evaluation seeds, deterministic actions, the paper's metrics.

:func:`evaluate_policy` plays one full episode per evaluation seed (``env.reset(seed=s)``, then steps until every
AV is done), stacks the episodes (padded, with a validity flag) and scores them with the one metrics module
(:class:`~drs_torchrl.evaluation.EpisodeMetrics`). Actions are taken under
``set_exploration_type(ExplorationType.DETERMINISTIC)`` by default (the arg-max of a stochastic policy, the greedy
action of a Q-network). The evaluation seeds come from the environment's API
(:func:`evaluation_seeds`), disjoint from the training seeds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase, pad_sequence
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from drs_torchrl.evaluation.metrics import EpisodeMetrics, collision_counts, summarize

__all__ = ["EvaluationResult", "evaluate_policy", "evaluation_seeds", "env_step_length", "play_episode", "progress_bar"]

_VALID = ("collector", "mask")


def evaluation_seeds(scenario: str, n: int) -> list[int]:
    """The first ``n`` fixed evaluation seeds of ``scenario`` (:func:`~drs_torchrl.envs.scenarios.eval_seeds`).

    Raises:
        ValueError: ``n`` is not positive or larger than the scenario's evaluation set (10,000 seeds).
    """
    from drs_torchrl.envs.scenarios import EVAL_RANGE, eval_seeds

    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise ValueError(f"evaluation episodes n={n!r} must be an integer >= 1.")
    if n > EVAL_RANGE:
        raise ValueError(f"the {scenario} evaluation set has {EVAL_RANGE} seeds; asked for n={n}.")
    return [int(s) for s in eval_seeds(scenario, n)]


def progress_bar(total: int, desc: str, *, unit: str = "ep", enabled: bool = True, file: Any = None) -> Any:
    """One overall tqdm bar (with its ETA) for long work made of many parts: checkpoints x episodes, sweep cells.

    Pass it as ``progress=`` to :func:`evaluate_policy` (and ``evaluate_checkpoint`` / ``evaluate_reference``) to
    advance it by one per episode; print beside it with ``bar.write(...)``. ``enabled=False`` (a ``progress=false``
    switch) gives a silent bar with the same interface (which counts nothing). ``file``: where it draws (default
    stderr).

    Examples:
        >>> import io
        >>> from drs_torchrl.evaluation import progress_bar
        >>> bar = progress_bar(3, "checkpoints", unit="ckpt", file=io.StringIO())
        >>> _ = bar.update(2)
        >>> bar.n, bar.total
        (2, 3)
        >>> bar.close()
        >>> "checkpoints:  67%" in bar.fp.getvalue() and "2/3 [" in bar.fp.getvalue()  # done / total [elapsed<ETA]
        True
    """
    from tqdm.auto import tqdm

    return tqdm(total=int(total), desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, smoothing=0.05,
                file=file)


def env_step_length(env: EnvBase, default: float = 0.1) -> float:
    """The simulation step length (s) of a MASCS env (possibly transformed), else ``default``."""
    base = getattr(env, "base_env", env)
    sim = getattr(base, "sim", None)
    for name in ("dt", "step_length", "delta_t"):
        value = getattr(sim, name, None)
        if isinstance(value, (int, float)) and value > 0:
            return float(value)
    return float(default)


@dataclass
class EvaluationResult:
    """Per-episode metrics ``[E]``, their means, the seeds, the frames played and the AV collisions by type.

    ``collisions``: ``{type: count}`` over all episodes (:data:`~drs_torchrl.evaluation.metrics.COLLISION_TYPES`
    plus ``off_road``; :func:`~drs_torchrl.evaluation.metrics.collision_shares` turns it into shares), empty when
    the trajectories carry no collision info.
    """

    episodes: TensorDictBase
    summary: dict[str, float]
    seeds: list[int]
    frames: int
    collisions: dict[str, float] = field(default_factory=dict)


def play_episode(env: EnvBase, policy: Callable, seed: int, max_steps: int = 100_000) -> TensorDictBase:
    """One full episode from ``env.reset(seed=seed)`` until every AV is done, as a ``[T]`` trajectory.

    Acts with whatever exploration type is set by the caller (``evaluate_policy`` sets DETERMINISTIC).
    """
    td = env.reset(seed=int(seed))
    steps = []
    for _ in range(max_steps):
        td = policy(td)
        td = env.step(td)
        steps.append(td.copy())
        if bool(td.get(("next", "done")).all()):
            break
        td = step_mdp(td, reward_keys=env.reward_keys, done_keys=env.done_keys, action_keys=env.action_keys)
    else:
        raise RuntimeError(
            f"evaluate_policy: the episode of seed {seed} did not end within max_steps={max_steps}; raise max_steps "
            "to at least the env horizon."
        )
    return torch.stack(steps, 0)


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    *,
    seeds: Sequence[int] | None = None,
    episodes: int = 200,
    scenario: str | None = None,
    deterministic: bool = True,
    max_steps: int = 100_000,
    dt: float | None = None,
    progress: bool | Any = True,
    metrics: EpisodeMetrics | None = None,
    keep_keys: Sequence[Any] | None = None,
) -> EvaluationResult:
    """Plays one episode per evaluation seed and returns the paper's metrics.

    Args:
        env: a MASCS env (transformed as in training, so the policy sees the same inputs).
        policy: the actor (``TensorDictModule``); ``deterministic`` takes its mode / greedy action.
        seeds: explicit episode seeds; default the first ``episodes`` evaluation seeds of ``scenario``.
        episodes: number of evaluation episodes when ``seeds`` is None (200 is the paper's test size).
        scenario: the scenario of the seed set (default: ``env.base_env.scenario``).
        deterministic: act with ``ExplorationType.DETERMINISTIC`` (else sample).
        max_steps: safety cap on an episode's length.
        dt: step length for TT (default: the env's).
        progress: True: a tqdm bar of its own; False: none; a bar (anything with ``update``, e.g. the overall
            :func:`~drs_torchrl.evaluation.progress_bar` of ``recipes/evaluate.py``): advanced by one per episode.
        metrics: a configured :class:`EpisodeMetrics` (default: contract keys).
        keep_keys: keys kept in the stacked trajectories before scoring (default: all).

    Returns:
        :class:`EvaluationResult`.

    Examples:
        >>> from drs_torchrl.envs import MaskedRandomPolicy, make_env
        >>> from drs_torchrl.evaluation import evaluate_policy
        >>> env = make_env("lveb", n_av=2, horizon=20)
        >>> res = evaluate_policy(env, MaskedRandomPolicy(seed=0), episodes=2, progress=False)
        >>> res.episodes.batch_size, sorted(res.summary)[:3]
        (torch.Size([2]), ['ala', 'alo', 'arrived'])
        >>> env.close()
    """
    if seeds is None:
        scenario = scenario or getattr(getattr(env, "base_env", env), "scenario", None)
        if scenario is None:
            raise ValueError("evaluate_policy: pass seeds=... or scenario=... (the env does not name its scenario).")
        seeds = evaluation_seeds(scenario, episodes)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("evaluate_policy: no evaluation seeds given.")
    metrics = metrics or EpisodeMetrics(dt or env_step_length(env))
    it, bar = seeds, progress if hasattr(progress, "update") else None
    if progress is True:
        from tqdm.auto import tqdm

        it = tqdm(seeds, desc="evaluation", unit="ep")
    trajs, frames = [], 0
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for s in it:
            traj = play_episode(env, policy, s, max_steps)
            if keep_keys is not None:
                traj = traj.select(*keep_keys, strict=False)
            traj.set(_VALID, torch.ones(traj.shape, dtype=torch.bool))
            frames += traj.shape[0]
            trajs.append(traj)
            if bar is not None:
                bar.update(1)
    stacked = pad_sequence(trajs, pad_dim=0, return_mask=False)
    per_episode = metrics(stacked)
    per_episode.set("seed", torch.tensor(seeds, dtype=torch.int64))
    summary = summarize(per_episode.exclude("seed"))
    alive = stacked.get(metrics.mask_key).bool().reshape(*stacked.batch_size, -1)
    if (valid := stacked.get(_VALID, None)) is not None:
        alive = alive & valid.bool().unsqueeze(-1)
    info_key = metrics.collided_key[:-1] if isinstance(metrics.collided_key, tuple) else ()
    collisions = collision_counts(stacked, alive, info_key) if info_key else {}
    return EvaluationResult(per_episode, summary, seeds, frames, collisions)
