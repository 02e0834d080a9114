"""Builders shared by the recipes and by checkpoint evaluation: config access, the decision step, the env factory.

One function per concern, so a recipe and ``recipes/evaluate.py`` rebuild exactly the same environment from the
config stored in a checkpoint (the networks and losses of each algorithm are in
:mod:`drs_torchrl.training.algorithms`):

* :func:`cfg_get` / :func:`cfg_kwargs` - read a config (dict or OmegaConf) the same way everywhere; a config section
  that mirrors a constructor's keyword arguments reaches the constructor as ``Cls(**cfg_kwargs(cfg.section))``;
* :func:`decision_dt` and :func:`action_spec` - what a recipe needs from the env before training, without starting
  SUMO;
* :func:`make_env_factory` - a picklable :class:`~drs_torchrl.envs.EnvFactory` with the transforms of the run:
  every algorithm gets the same env *and* the :class:`~drs_torchrl.transforms.DCZRiskAnnotator` (same observation,
  same action masks, risk logged for every algorithm); an algorithm whose spec says ``uses_alpha`` (DRS-PPO) adds
  the :class:`~drs_torchrl.transforms.AlphaScheduler`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

__all__ = ["action_spec", "cfg_get", "cfg_kwargs", "decision_dt", "make_env_factory"]


def cfg_get(cfg: Any, dotted: str, default: Any = None) -> Any:
    """``cfg.a.b`` for dicts and OmegaConf configs, ``default`` when a part is missing or None.

    Examples:
        >>> from drs_torchrl.training import cfg_get
        >>> cfg_get({"env": {"n_av": 3}}, "env.n_av"), cfg_get({"env": {}}, "env.horizon", 300)
        (3, 300)
    """
    node = cfg
    for part in dotted.split("."):
        if node is None:
            return default
        node = node.get(part, None) if isinstance(node, Mapping) or hasattr(node, "get") else getattr(node, part, None)
    return default if node is None else node


def _plain(x: Any) -> Any:
    try:
        from omegaconf import OmegaConf

        if OmegaConf.is_config(x):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return x


def cfg_kwargs(node: Any, *exclude: str, **override: Any) -> dict[str, Any]:
    """The keyword arguments a config section holds for a constructor: ``Cls(**cfg_kwargs(cfg.section))``.

    The one way config reaches constructors: a yaml section named after what it configures holds exactly that
    constructor's keyword arguments, except the recipe-level keys named in ``exclude`` (e.g. ``loss.reward_scale``,
    used by the recipe, not by the loss); ``override`` replaces or adds values computed by the recipe (e.g. the
    discount derived from the decision step). An unknown key in the yaml therefore fails loudly in the constructor.

    Examples:
        >>> from drs_torchrl.training import cfg_kwargs
        >>> cfg_kwargs({"lmbda": 0.95, "gamma": 0.9, "reward_scale": 0.01}, "reward_scale", gamma=0.8)
        {'lmbda': 0.95, 'gamma': 0.8}
        >>> cfg_kwargs(None)
        {}
    """
    plain = dict(_plain(node) or {})
    return {**{k: v for k, v in plain.items() if k not in exclude}, **override}


def decision_dt(cfg: Any) -> float:
    """The decision step (s) of a run's env, from its config alone: SUMO's step times ``env.decision_interval``.

    This is the value the env reports (``MASCSSimulation.dt``, read by
    :func:`~drs_torchrl.evaluation.env_step_length`) without building an env or starting SUMO: the scenario's
    registered ``step_length`` (:func:`~drs_torchrl.envs.scenarios.get_scenario`) times the decision interval. The
    single place a recipe gets ``dt`` from (discounts per second, training statistics).

    Examples:
        >>> from drs_torchrl.training import decision_dt
        >>> decision_dt({"env": {"decision_interval": 5}}), decision_dt({})
        (0.5, 0.1)
    """
    from drs_torchrl.envs.scenarios import get_scenario

    step_length = get_scenario(str(cfg_get(cfg, "env.scenario", "lveb"))).step_length
    return step_length * int(cfg_get(cfg, "env.decision_interval", 1))  # the core's default: 1


def action_spec(cfg: Any) -> Any:
    """The ``full_action_spec`` of a run's env (one categorical action per AV), without starting SUMO.

    Equal to ``make_env_factory(cfg, ...)().full_action_spec`` (tested); the value-based policies need it for
    e-greedy exploration.

    Examples:
        >>> from drs_torchrl.training import action_spec
        >>> action_spec({"env": {"n_av": 3}})["agents", "action"].shape
        torch.Size([3])
    """
    import torch
    from torchrl.data import Categorical, Composite

    from drs_torchrl.contract import AGENT_GROUP, N_ACTIONS

    n_av, device = int(cfg_get(cfg, "env.n_av", 2)), "cpu"  # make_env_factory's envs are on the CPU
    leaf = Categorical(n=N_ACTIONS, shape=(n_av,), dtype=torch.int64, device=device)
    return Composite({AGENT_GROUP: Composite({"action": leaf}, shape=(n_av,), device=device)}, shape=(), device=device)


#: the ``collector`` keys the run reads itself (the budget, the worlds of the env); the rest are make_collector's
RUN_COLLECTOR_KEYS = ("frames_per_batch", "total_frames", "num_worlds")


def collector_kwargs(cfg: Any) -> dict[str, Any]:
    """What :func:`~drs_torchrl.training.make_collector` gets from ``cfg.collector`` as keyword arguments
    (``num_workers``, ``reset_at_each_iter``, ``backend``, ...): the section without :data:`RUN_COLLECTOR_KEYS`.

    Examples:
        >>> from drs_torchrl.training.builders import collector_kwargs
        >>> collector_kwargs({"collector": {"num_workers": 2, "frames_per_batch": 600, "num_worlds": 4}})
        {'num_workers': 2}
    """
    return cfg_kwargs(cfg_get(cfg, "collector"), *RUN_COLLECTOR_KEYS)


def _check_whole_episodes(cfg: Any, worlds: int, horizon: int, interval: int) -> None:
    """With ``K > 1`` worlds a world plays one episode per batch and idles once it ends (envs/tiled_env.py): the
    batch must hold exactly one training episode per world, ``num_workers * K * ceil(horizon / interval)`` frames."""
    workers = int(cfg_get(cfg, "collector.num_workers", 1))
    fpb = int(cfg_get(cfg, "collector.frames_per_batch"))
    want = workers * worlds * -(-horizon // interval)
    if fpb != want:
        raise ValueError(
            f"collector.frames_per_batch={fpb} does not hold one training episode per world: with "
            f"collector.num_worlds={worlds}, collector.num_workers={workers} and episodes of {-(-horizon // interval)} "
            f"decisions (horizon {horizon} steps / decision_interval {interval}) set collector.frames_per_batch={want} "
            f"(and collector.total_frames a multiple of it).")


def make_env_factory(cfg: Any, algorithm: str, *, seed: int | None = None, training: bool = False):
    """The picklable env factory of a run (``cfg.env``, ``cfg.risk``, ``cfg.alpha``).

    The env it builds is a :class:`~drs_torchrl.envs.factory.DeterministicEpisodes` (every reset seeded from the
    collector's per-iteration seed, so training data is reproducible) ending with TorchRL's ``ActionMask``.

    Args:
        cfg: run config with ``env.{scenario, n_av, obs_mode, backend, horizon, max_nodes, kwargs}``, ``risk`` (the
            DCZRiskAnnotator's keyword arguments) and, for DRS-PPO, ``alpha`` (AlphaScheduler keyword arguments).
        algorithm: the run's algorithm (its spec's ``uses_alpha`` decides whether alpha is scheduled).
        seed: seed of the first reset (collectors reseed per iteration anyway).
        training: the collection env of a run: ``env.train_horizon`` (when set) caps the horizon, so training
            episodes can stop once every hazard is over while evaluation plays the full ``env.horizon``; with
            ``collector.num_worlds`` K > 1 the env holds K worlds in one SUMO simulation
            (:class:`~drs_torchrl.envs.tiled_env.MASCSTiledEnv`), and ``collector.frames_per_batch`` must be one
            training episode per world (``num_workers * K * ceil(horizon / decision_interval)``).

    Examples:
        >>> import pickle
        >>> from drs_torchrl.training import make_env_factory
        >>> factory = make_env_factory({"env": {"n_av": 2, "horizon": 10}}, "drs_ppo")
        >>> env = pickle.loads(pickle.dumps(factory))()
        >>> [type(t).__name__ for t in env.transform]
        ['DCZRiskAnnotator', 'AlphaScheduler', 'ActionMask']
        >>> env.close()
    """
    from drs_torchrl.envs import EnvFactory
    from drs_torchrl.envs.scenarios import get_scenario
    from drs_torchrl.envs.validation import check_horizon
    from drs_torchrl.training.algorithms import get_algorithm
    from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

    env_kw = {"obs_mode": cfg_get(cfg, "env.obs_mode", "fused"), "backend": cfg_get(cfg, "env.backend", "libsumo")}
    horizon = cfg_get(cfg, "env.horizon")
    if horizon is not None:
        horizon = check_horizon(horizon)  # 1.5 is refused, not truncated to 1
    if training and (train_horizon := cfg_get(cfg, "env.train_horizon")) is not None:
        train_horizon = check_horizon(train_horizon)
        horizon = train_horizon if horizon is None else min(horizon, train_horizon)
    if horizon is not None:
        env_kw["horizon"] = horizon
    for name in ("max_nodes", "decision_interval"):
        if (value := cfg_get(cfg, f"env.{name}")) is not None:
            env_kw[name] = int(value)
    for name in ("crash_penalty", "reward"):
        if (value := cfg_get(cfg, f"env.{name}")) is not None:
            env_kw[name] = str(value)
    if (constraints := cfg_get(cfg, "env.constraints")) is not None:
        env_kw["constraints"] = tuple(str(c) for c in _plain(constraints))
    env_kw.update(cfg_kwargs(cfg_get(cfg, "env.kwargs")))
    scenario = str(cfg_get(cfg, "env.scenario", "lveb"))
    spec = get_scenario(scenario)  # an unknown scenario fails here, before any SUMO starts
    if training and (worlds := int(cfg_get(cfg, "collector.num_worlds", 1))) > 1:
        env_kw["num_worlds"] = worlds
        _check_whole_episodes(cfg, worlds, horizon or spec.horizon, int(env_kw.get("decision_interval", 1)))
    # the annotator reads the scenario's lane width and road heading from its env (unless cfg.risk sets them)
    transforms = [functools.partial(DCZRiskAnnotator, **cfg_kwargs(cfg_get(cfg, "risk")))]
    if get_algorithm(algorithm).uses_alpha:
        transforms.append(functools.partial(AlphaScheduler, **cfg_kwargs(cfg_get(cfg, "alpha"))))
    return EnvFactory(
        scenario,
        int(cfg_get(cfg, "env.n_av", 2)),
        seed,
        transform_factories=transforms,
        deterministic_episodes=True,
        **env_kw,
    )
