"""Policy and value modules: dense GCN encoder, task/safety actors and critics, hybrid distribution, actor factory."""

from drs_torchrl.modules.actors import (
    DEFAULT_SAFETY_RATIO,
    SafetyActorNet,
    TaskActorNet,
    build_safety_actor_net,
    count_parameters,
    make_drs_actor,
    make_task_actor,
)
from drs_torchrl.modules.critics import ValueNet, make_critics, make_value_module
from drs_torchrl.modules.distributions import HybridMaskedCategorical, KeyedMaskedCategorical, masked_log_softmax
from drs_torchrl.modules.gcn import DEFAULT_EGO_SKIP, GraphEncoder, normalized_adjacency
from drs_torchrl.modules.qnets import (
    ACTION_VALUE_KEY,
    CHOSEN_ACTION_VALUE_KEY,
    GraphQNet,
    make_egreedy_policy,
    make_qvalue_actor,
)

__all__ = [
    "ACTION_VALUE_KEY",
    "CHOSEN_ACTION_VALUE_KEY",
    "GraphQNet",
    "make_egreedy_policy",
    "make_qvalue_actor",
    "DEFAULT_SAFETY_RATIO",
    "DEFAULT_EGO_SKIP",
    "GraphEncoder",
    "HybridMaskedCategorical",
    "KeyedMaskedCategorical",
    "SafetyActorNet",
    "TaskActorNet",
    "ValueNet",
    "build_safety_actor_net",
    "count_parameters",
    "make_critics",
    "make_drs_actor",
    "make_task_actor",
    "make_value_module",
    "masked_log_softmax",
    "normalized_adjacency",
]
