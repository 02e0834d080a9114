"""The algorithm registry: one :class:`AlgorithmSpec` per algorithm, registered in one place.

A spec names what makes an algorithm: its networks (``build_policy``), its loss (``build_loss``), whether its env
carries the alpha schedule, and the recipe config it is trained with. The recipes, checkpoint evaluation
(``recipes/evaluate.py``, :func:`~drs_torchrl.training.evaluate_checkpoint`) and the env builder look an algorithm
up by the name stored in the config and in every checkpoint (``algorithm``), so a new algorithm is one
:func:`register_algorithm` call plus its recipe.

Built-in algorithms and their recipes (``config_name`` is both ``recipes/<config_name>.py`` and
``recipes/config/<config_name>.yaml``, whose sections are the builders' inputs):

=========  ========  ===========  ==========  ==========  =================================================
name       label     config_name  needs_risk  uses_alpha  loss
=========  ========  ===========  ==========  ==========  =================================================
drs_ppo    DRS-PPO   drs_ppo      yes         yes         :class:`~drs_torchrl.objectives.DualPPOLoss`
cppo       CPPO      ppo          no          no          :func:`~drs_torchrl.objectives.make_cppo_loss`
ppo_lag    PPO-Lag   ppo_lag      no          no          :class:`~drs_torchrl.objectives.ppo_lagrangian.PPOLagrangianLoss`
cdqn       CDQN      dqn          no          no          TorchRL ``DQNLoss``
cd3qn      CD3QN     dqn          no          no          TorchRL ``DQNLoss`` (double, dueling net)
=========  ========  ===========  ==========  ==========  =================================================
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from torch import nn

from drs_torchrl.training.builders import action_spec as _action_spec
from drs_torchrl.training.builders import cfg_get, cfg_kwargs, decision_dt

__all__ = ["ALGORITHMS", "AlgorithmSpec", "build_policy", "get_algorithm", "register_algorithm", "unregister_algorithm"]

PolicyBuilder = Callable[..., "tuple[nn.Module, dict[str, nn.Module]]"]
LossBuilder = Callable[[Any, nn.Module, Mapping[str, nn.Module]], nn.Module]


@dataclass(frozen=True)
class AlgorithmSpec:
    """What defines an algorithm for the recipes, the env builder and checkpoint evaluation.

    Args:
        name: the ``algorithm`` of configs and checkpoints (``"drs_ppo"``).
        label: its name in result tables (``"DRS-PPO"``).
        config_name: the recipe that trains it, ``recipes/<config_name>.py`` with ``recipes/config/<config_name>.yaml``.
        build_policy: ``(cfg, action_spec=None) -> (actor, modules)``: the policy (stochastic for the PPO family,
            greedy for DQN) and the named ``nn.Module`` objects of its learnable state, stored in checkpoints under
            ``"model.<name>"``.
        build_loss: ``(cfg, actor, modules) -> loss``: the loss module, with its value estimator, from ``cfg.loss``.
        needs_risk: its learner reads the per-step DCZ risk (risk-prioritised minibatches, the alpha schedule).
            Every algorithm's env carries the risk annotator anyway (same masks, risk logged for all).
        uses_alpha: its env carries the :class:`~drs_torchrl.transforms.AlphaScheduler` (``cfg.alpha``).

    Examples:
        >>> from drs_torchrl.training import get_algorithm
        >>> spec = get_algorithm("drs_ppo")
        >>> spec.label, spec.config_name, spec.uses_alpha
        ('DRS-PPO', 'drs_ppo', True)
        >>> actor, modules = spec.build_policy({"model": {"gcn_hidden": [8], "mlp_hidden": [8]}})
        >>> sorted(modules)
        ['critic', 'safety_actor', 'task_actor']
    """

    name: str
    label: str
    config_name: str
    build_policy: PolicyBuilder
    build_loss: LossBuilder
    needs_risk: bool = False
    uses_alpha: bool = False


_REGISTRY: dict[str, AlgorithmSpec] = {}
#: The registered algorithms, ``{name: AlgorithmSpec}`` (a live read-only view: ``"cppo" in ALGORITHMS``).
ALGORITHMS: Mapping[str, AlgorithmSpec] = MappingProxyType(_REGISTRY)


def register_algorithm(spec: AlgorithmSpec, *, replace: bool = False) -> AlgorithmSpec:
    """Adds ``spec`` to the registry (under ``spec.name``) and returns it.

    Raises:
        ValueError: the name is taken and ``replace`` is False.

    Examples:
        >>> from drs_torchrl.training import ALGORITHMS, AlgorithmSpec, get_algorithm, register_algorithm
        >>> from drs_torchrl.training import unregister_algorithm
        >>> cppo = get_algorithm("cppo")
        >>> _ = register_algorithm(AlgorithmSpec("my_ppo", "My-PPO", "ppo", cppo.build_policy, cppo.build_loss))
        >>> "my_ppo" in ALGORITHMS
        True
        >>> _ = unregister_algorithm("my_ppo"); "my_ppo" in ALGORITHMS
        False
    """
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"algorithm {spec.name!r} is already registered; pass replace=True to override it.")
    _REGISTRY[spec.name] = spec
    return spec


def unregister_algorithm(name: str) -> AlgorithmSpec | None:
    """Removes ``name`` from the registry (e.g. an algorithm a test or a notebook registered); returns its spec,
    ``None`` for a name that is not registered.

    Examples:
        >>> from drs_torchrl.training import ALGORITHMS, AlgorithmSpec, get_algorithm, register_algorithm
        >>> from drs_torchrl.training import unregister_algorithm
        >>> cppo = get_algorithm("cppo")
        >>> spec = register_algorithm(AlgorithmSpec("tmp_ppo", "Tmp", "ppo", cppo.build_policy, cppo.build_loss))
        >>> unregister_algorithm("tmp_ppo") is spec, "tmp_ppo" in ALGORITHMS, unregister_algorithm("tmp_ppo")
        (True, False, None)
    """
    return _REGISTRY.pop(str(name), None)


def get_algorithm(name: str) -> AlgorithmSpec:
    """The spec registered under ``name`` (a config's or a checkpoint's ``algorithm``).

    Raises:
        ValueError: unknown algorithm, naming the registered ones.

    Examples:
        >>> from drs_torchrl.training import get_algorithm
        >>> get_algorithm("cd3qn").label
        'CD3QN'
    """
    try:
        return _REGISTRY[str(name)]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {tuple(_REGISTRY)}.") from None


def build_policy(algorithm: str, cfg: Any, action_spec: Any = None) -> tuple[nn.Module, dict[str, nn.Module]]:
    """``get_algorithm(algorithm).build_policy(cfg, action_spec)``: the networks of a config or checkpoint.

    Examples:
        >>> from drs_torchrl.training import build_policy
        >>> actor, modules = build_policy("cppo", {"model": {"gcn_hidden": [8], "mlp_hidden": [8]}})
        >>> sorted(modules)
        ['critic', 'task_actor']
    """
    return get_algorithm(algorithm).build_policy(cfg, action_spec)


# ---------------------------------------------------------------------------------------------- built-in builders
def _hidden(cfg: Any) -> dict[str, Any]:
    from drs_torchrl.modules import DEFAULT_EGO_SKIP

    return {"gcn_hidden": tuple(int(x) for x in cfg_get(cfg, "model.gcn_hidden", (64, 128))),
            "mlp_hidden": tuple(int(x) for x in cfg_get(cfg, "model.mlp_hidden", (128,))),
            "ego_skip": int(cfg_get(cfg, "model.ego_skip", DEFAULT_EGO_SKIP) or 0)}


def _drs_ppo_policy(cfg: Any, action_spec: Any = None) -> tuple[nn.Module, dict[str, nn.Module]]:
    """Hybrid actor (task head + a safety head of ``model.safety_ratio`` of its size) and the critic(s)."""
    from drs_torchrl.modules import TaskActorNet, build_safety_actor_net, make_critics, make_drs_actor

    task_net = TaskActorNet(**_hidden(cfg))  # construction order = parameter-initialisation order: keep it
    safety_net = build_safety_actor_net(task_net, float(cfg_get(cfg, "model.safety_ratio", 0.27)),
                                        risk_input=bool(cfg_get(cfg, "model.safety_reads_risk", False)))
    actor = make_drs_actor(task_net, safety_net)
    critic, safety_critic = make_critics(bool(cfg_get(cfg, "model.shared_critic", True)), **_hidden(cfg))
    modules = {"task_actor": task_net, "safety_actor": safety_net, "critic": critic}
    if safety_critic is not None:
        modules["safety_critic"] = safety_critic
    return actor, modules


def _ppo_policy(cfg: Any, action_spec: Any = None, *, cost_critic: bool = False) -> tuple[nn.Module, dict[str, nn.Module]]:
    """Task actor and critic (and, for PPO-Lagrangian, the cost critic)."""
    from drs_torchrl.modules import TaskActorNet, ValueNet, make_task_actor, make_value_module

    task_net = TaskActorNet(**_hidden(cfg))  # construction order = parameter-initialisation order: keep it
    actor = make_task_actor(task_net)
    modules = {"task_actor": task_net, "critic": make_value_module(ValueNet(**_hidden(cfg)))}
    if cost_critic:
        from drs_torchrl.objectives.ppo_lagrangian import make_cost_critic

        modules["cost_critic"] = make_cost_critic(net=ValueNet(**_hidden(cfg)))
    return actor, modules


def _dqn_policy(cfg: Any, action_spec: Any = None, *, dueling: bool = False) -> tuple[nn.Module, dict[str, nn.Module]]:
    """The greedy ``QValueActor`` (dueling head for CD3QN)."""
    from drs_torchrl.modules.qnets import make_qvalue_actor

    spec = _action_spec(cfg) if action_spec is None else action_spec
    actor = make_qvalue_actor(spec, dueling=dueling, **_hidden(cfg))
    return actor, {"qnet": actor}


#: ``loss.*`` keys the PPO-family recipes use themselves (the discount is derived from them).
_RECIPE_LOSS_KEYS = ("gamma_per_second", "reward_scale")
#: ``loss.*`` keys only DualPPOLoss takes: the shared ``+preset=paper`` sets them, the single-head losses skip them
_DUAL_ONLY_LOSS_KEYS = ("ratio_mode", "head_weights")


def _ppo_gamma(cfg: Any) -> float:
    from drs_torchrl.training.targets import step_discount

    return step_discount(decision_dt(cfg), gamma=cfg_get(cfg, "loss.gamma"),
                         gamma_per_second=cfg_get(cfg, "loss.gamma_per_second"))


def _drs_ppo_loss(cfg: Any, actor: nn.Module, modules: Mapping[str, nn.Module]) -> nn.Module:
    """:class:`~drs_torchrl.objectives.DualPPOLoss` from ``cfg.loss``, both GAEs built (before any resume)."""
    from drs_torchrl.objectives import DualPPOLoss

    gamma = _ppo_gamma(cfg)
    loss = DualPPOLoss(actor, modules["critic"], modules.get("safety_critic"),
                       **cfg_kwargs(cfg_get(cfg, "loss"), *_RECIPE_LOSS_KEYS, gamma=gamma))
    loss.make_value_estimator(gamma=gamma, lmbda=cfg_get(cfg, "loss.lmbda"))
    return loss


def _cppo_loss(cfg: Any, actor: nn.Module, modules: Mapping[str, nn.Module]) -> nn.Module:
    """TorchRL's ``ClipPPOLoss`` on the per-agent keys with GAE, finished agents masked (``make_cppo_loss``)."""
    from drs_torchrl.objectives import make_cppo_loss

    return make_cppo_loss(actor, modules["critic"], **cfg_kwargs(cfg_get(cfg, "loss"), *_RECIPE_LOSS_KEYS,
                                                                 *_DUAL_ONLY_LOSS_KEYS, gamma=_ppo_gamma(cfg)))


def _ppo_lag_loss(cfg: Any, actor: nn.Module, modules: Mapping[str, nn.Module]) -> nn.Module:
    """:class:`~drs_torchrl.objectives.ppo_lagrangian.PPOLagrangianLoss` from ``cfg.loss``."""
    from drs_torchrl.objectives.ppo_lagrangian import PPOLagrangianLoss

    return PPOLagrangianLoss(actor, modules["critic"], modules["cost_critic"],
                             **cfg_kwargs(cfg_get(cfg, "loss"), *_RECIPE_LOSS_KEYS, *_DUAL_ONLY_LOSS_KEYS,
                                          gamma=_ppo_gamma(cfg)))


def _dqn_loss(cfg: Any, actor: nn.Module, modules: Mapping[str, nn.Module], *, double_default: bool) -> nn.Module:
    """TorchRL's ``DQNLoss`` on the per-agent keys, finished agents masked; ``double_dqn`` null: ``double_default``.

    ``cfg.loss`` also configures the target updater (``target_update``, ``tau``, ``hard_update_interval``, read by
    the recipe), so its keys are read one by one here.
    """
    from torchrl.objectives import DQNLoss

    from drs_torchrl.contract import Keys
    from drs_torchrl.modules.qnets import ACTION_VALUE_KEY, CHOSEN_ACTION_VALUE_KEY

    double = cfg_get(cfg, "double_dqn")
    loss = DQNLoss(actor, double_dqn=bool(double_default if double is None else double), delay_value=True,
                   loss_function=cfg_get(cfg, "loss.loss_function", "l2"))
    loss.set_keys(action=Keys.action, action_value=ACTION_VALUE_KEY, value=CHOSEN_ACTION_VALUE_KEY,
                  reward=Keys.reward, done=Keys.done, terminated=Keys.terminated)
    loss.loss_mask_key = Keys.mask
    loss.make_value_estimator(gamma=cfg_get(cfg, "loss.gamma"))
    return loss


for _spec in (
    AlgorithmSpec("drs_ppo", "DRS-PPO", "drs_ppo", _drs_ppo_policy, _drs_ppo_loss, needs_risk=True, uses_alpha=True),
    AlgorithmSpec("cppo", "CPPO", "ppo", _ppo_policy, _cppo_loss),
    AlgorithmSpec("ppo_lag", "PPO-Lag", "ppo_lag", functools.partial(_ppo_policy, cost_critic=True), _ppo_lag_loss),
    AlgorithmSpec("cdqn", "CDQN", "dqn", _dqn_policy, functools.partial(_dqn_loss, double_default=False)),
    AlgorithmSpec("cd3qn", "CD3QN", "dqn", functools.partial(_dqn_policy, dueling=True),
                  functools.partial(_dqn_loss, double_default=True)),
):
    register_algorithm(_spec)
