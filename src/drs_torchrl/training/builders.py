"""Builders shared by the recipes and by checkpoint evaluation: environments and policies from a run config.

One function per concern, so a recipe and ``recipes/evaluate.py`` rebuild exactly the same environment and the
same networks from the config stored in a checkpoint:

* :func:`make_env_factory` - a picklable :class:`~drs_torchrl.envs.EnvFactory` with the transforms of the run:
  every algorithm gets the same env *and* the :class:`~drs_torchrl.transforms.DCZRiskAnnotator` (same observation,
  same action masks, risk logged for every algorithm); DRS-PPO adds the
  :class:`~drs_torchrl.transforms.AlphaScheduler`.
* :func:`build_policy` - the networks of an algorithm (``drs_ppo``, ``cppo``, ``ppo_lag``, ``cdqn``, ``cd3qn``):
  returns ``(actor, modules)`` where ``actor`` is the policy evaluated (deterministically) and ``modules`` the named
  ``nn.Module`` objects stored in checkpoints under ``"model.<name>"``.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from torch import nn

__all__ = ["ALGORITHMS", "USES_ALPHA", "make_env_factory", "build_policy", "cfg_get"]

#: Algorithms of the recipes (checkpoint ``algorithm`` field).
ALGORITHMS = ("drs_ppo", "cppo", "ppo_lag", "cdqn", "cd3qn")
#: Algorithms whose env also carries the AlphaScheduler.
USES_ALPHA = ("drs_ppo",)


def cfg_get(cfg: Any, dotted: str, default: Any = None) -> Any:
    """``cfg.a.b`` for dicts and OmegaConf configs, ``default`` when a part is missing or None."""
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


def make_env_factory(cfg: Any, algorithm: str, *, seed: int | None = None, training: bool = False):
    """The picklable env factory of a run (``cfg.env``, ``cfg.risk``, ``cfg.alpha``).

    The env it builds is a :class:`~drs_torchrl.training.DeterministicEpisodes` (every reset seeded from the
    collector's per-iteration seed), so training data is reproducible.

    Args:
        cfg: run config with ``env.{scenario, n_av, obs_mode, backend, horizon, max_nodes, kwargs}``, ``risk`` (the
            DCZRiskAnnotator's keyword arguments) and, for DRS-PPO, ``alpha`` (AlphaScheduler keyword arguments).
        algorithm: the run's algorithm (decides whether alpha is scheduled).
        seed: seed of the first reset (collectors reseed per iteration anyway).
        training: the collection env of a run: ``env.train_horizon`` (when set) caps the horizon, so training
            episodes can stop once every hazard is over while evaluation plays the full ``env.horizon``.
    """
    from drs_torchrl.training.collector import SeededEnvFactory
    from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

    env_kw = {"obs_mode": cfg_get(cfg, "env.obs_mode", "fused"), "backend": cfg_get(cfg, "env.backend", "libsumo")}
    from drs_torchrl.envs.validation import check_horizon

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
    if (crash_penalty := cfg_get(cfg, "env.crash_penalty")) is not None:
        env_kw["crash_penalty"] = str(crash_penalty)
    if (constraints := cfg_get(cfg, "env.constraints")) is not None:
        env_kw["constraints"] = tuple(str(c) for c in _plain(constraints))
    env_kw.update(_plain(cfg_get(cfg, "env.kwargs", {})) or {})
    transforms = [functools.partial(DCZRiskAnnotator, **(_plain(cfg_get(cfg, "risk", {})) or {}))]
    if algorithm in USES_ALPHA:
        transforms.append(functools.partial(AlphaScheduler, **(_plain(cfg_get(cfg, "alpha", {})) or {})))
    return SeededEnvFactory(
        str(cfg_get(cfg, "env.scenario", "lveb")),
        int(cfg_get(cfg, "env.n_av", 2)),
        seed,
        transform_factories=transforms,
        **env_kw,
    )


def build_policy(algorithm: str, cfg: Any, action_spec: Any = None) -> tuple[nn.Module, dict[str, nn.Module]]:
    """The networks of ``algorithm`` sized by ``cfg.model`` (``gcn_hidden``, ``mlp_hidden``, ``safety_ratio``).

    Returns:
        ``(actor, modules)``: the policy module (stochastic for PPO-family, greedy ``QValueActor`` for DQN) and the
        named modules that make up the algorithm's learnable state (actor nets, critics).

    Raises:
        ValueError: unknown algorithm.
    """
    gcn = tuple(int(x) for x in cfg_get(cfg, "model.gcn_hidden", (64, 128)))
    mlp = tuple(int(x) for x in cfg_get(cfg, "model.mlp_hidden", (128,)))
    if algorithm in ("cdqn", "cd3qn"):
        from drs_torchrl.modules.qnets import make_qvalue_actor

        actor = make_qvalue_actor(action_spec, dueling=algorithm == "cd3qn", gcn_hidden=gcn, mlp_hidden=mlp)
        return actor, {"qnet": actor}
    from drs_torchrl.modules import (
        TaskActorNet,
        ValueNet,
        build_safety_actor_net,
        make_critics,
        make_drs_actor,
        make_task_actor,
        make_value_module,
    )

    task_net = TaskActorNet(gcn_hidden=gcn, mlp_hidden=mlp)
    if algorithm == "drs_ppo":
        safety_net = build_safety_actor_net(task_net, float(cfg_get(cfg, "model.safety_ratio", 0.27)))
        actor = make_drs_actor(task_net, safety_net)
        critic, safety_critic = make_critics(bool(cfg_get(cfg, "model.shared_critic", True)), gcn_hidden=gcn, mlp_hidden=mlp)
        modules = {"task_actor": task_net, "safety_actor": safety_net, "critic": critic}
        if safety_critic is not None:
            modules["safety_critic"] = safety_critic
        return actor, modules
    if algorithm in ("cppo", "ppo_lag"):
        actor = make_task_actor(task_net)
        critic = make_value_module(ValueNet(gcn_hidden=gcn, mlp_hidden=mlp))
        modules = {"task_actor": task_net, "critic": critic}
        if algorithm == "ppo_lag":
            from drs_torchrl.objectives.ppo_lagrangian import make_cost_critic

            modules["cost_critic"] = make_cost_critic(net=ValueNet(gcn_hidden=gcn, mlp_hidden=mlp))
        return actor, modules
    raise ValueError(f"unknown algorithm {algorithm!r}; choose one of {ALGORITHMS}.")
