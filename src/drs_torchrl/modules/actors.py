"""Task and safety actor networks, the parameter-ratio builder, and the DRS / task-only actor factories.

All networks are centralised: one set of weights shared by every AV, applied over the agent dim of the ego-centric
observations (``[*, A, N, F]`` nodes, ``[*, A, N, N]`` adjacency, ``[*, A, N]`` node mask).

* :class:`TaskActorNet` - :class:`~drs_torchrl.modules.gcn.GraphEncoder` -> MLP -> task logits.
* :class:`SafetyActorNet` - a small GCN over the same graph plus the task head's *detached* masked probabilities
  -> MLP -> safety logits. :func:`build_safety_actor_net` sizes it to a requested fraction of the task actor's
  parameters (0.27 by default, the paper's figure).
* :func:`make_drs_actor` - a :class:`~torchrl.modules.ProbabilisticActor` over
  :class:`~drs_torchrl.modules.distributions.HybridMaskedCategorical` writing the action, its hybrid log-prob and
  both heads' logits (the loss recomputes the old per-head log-probs from those logits).
* :func:`make_task_actor` - the task head alone under TorchRL's ``MaskedCategorical`` (the CPPO baseline;
  :class:`~drs_torchrl.modules.distributions.KeyedMaskedCategorical`, whose errors name the mask key), so the
  baseline uses exactly the same task network.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictSequential
from torch import Tensor, nn
from torchrl.modules import MLP, ProbabilisticActor

from drs_torchrl.contract import N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules.distributions import (
    HybridMaskedCategorical,
    KeyedMaskedCategorical,
    _check_mask_width,
    masked_log_softmax,
)
from drs_torchrl.modules._tdmodule import TensorOutModule
from drs_torchrl.modules.gcn import DEFAULT_EGO_SKIP, GraphEncoder

__all__ = [
    "TaskActorNet",
    "SafetyActorNet",
    "build_safety_actor_net",
    "count_parameters",
    "make_drs_actor",
    "make_task_actor",
    "DEFAULT_SAFETY_RATIO",
    "DEFAULT_EGO_SKIP",
]

#: The paper's size of the safety model relative to the task model.
DEFAULT_SAFETY_RATIO = 0.27


def count_parameters(module: nn.Module) -> int:
    """Number of trainable scalars of ``module``.

    Examples:
        >>> count_parameters(torch.nn.Linear(3, 2))
        8
    """
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class TaskActorNet(nn.Module):
    """Task policy network: GCN ego embedding -> MLP -> ``n_actions`` logits.

    Args:
        in_features: node feature width.
        gcn_hidden: GCN layer widths (one per hop).
        mlp_hidden: hidden widths of the MLP head.
        n_actions: number of discrete actions.
        activation: activation class used everywhere.
        ego_skip: width of the encoder's ego skip (the ego's own features beside the GCN embedding, see
            :class:`~drs_torchrl.modules.gcn.GraphEncoder`); 0 = the plain GCN of the paper.

    Examples:
        >>> net = TaskActorNet()
        >>> nodes, adj = torch.randn(5, 2, 8, 24), torch.ones(5, 2, 8, 8)
        >>> net(nodes, adj, torch.ones(5, 2, 8, dtype=torch.bool)).shape
        torch.Size([5, 2, 23])
    """

    def __init__(
        self,
        in_features: int = NODE_FEATURES,
        gcn_hidden: Sequence[int] = (64, 128),
        mlp_hidden: Sequence[int] = (128,),
        n_actions: int = N_ACTIONS,
        activation: type[nn.Module] = nn.ReLU,
        ego_skip: int = DEFAULT_EGO_SKIP,
    ) -> None:
        super().__init__()
        self.encoder = GraphEncoder(in_features, gcn_hidden, activation=activation, ego_skip=ego_skip)
        self.head = MLP(
            in_features=self.encoder.out_features,
            out_features=n_actions,
            num_cells=list(mlp_hidden),
            activation_class=activation,
        )
        self.n_actions = n_actions

    def forward(self, nodes: Tensor, adjacency: Tensor, node_mask: Tensor) -> Tensor:
        return self.head(self.encoder(nodes, adjacency, node_mask))


class SafetyActorNet(nn.Module):
    """Lightweight safety policy network over the state and the task head's output.

    The input is the ego embedding of a small GCN concatenated with the task head's masked probabilities,
    **detached** (the safety head corrects the task policy but never trains it).

    Args:
        in_features: node feature width.
        width: width of every hidden layer (GCN layers and MLP).
        n_hops: number of GCN layers.
        n_mlp_layers: number of hidden MLP layers.
        n_actions: number of discrete actions.
        activation: activation class used everywhere.
        ego_skip: give the encoder an ego skip of ``width`` units (see
            :class:`~drs_torchrl.modules.gcn.GraphEncoder`).
        risk_input: the MLP also reads the agent's DCZ risk (``[*, A, 1]``, the annotator's ``("agents",
            "risk")``; beyond the paper, issue 31): the head that takes over at the warning sees the quantity
            that triggers it. :func:`make_drs_actor` then feeds the risk key.

    Examples:
        >>> net = SafetyActorNet(width=16)
        >>> nodes, adj, nm = torch.randn(5, 2, 8, 24), torch.ones(5, 2, 8, 8), torch.ones(5, 2, 8, dtype=torch.bool)
        >>> logits_task, amask = torch.randn(5, 2, 23), torch.ones(5, 2, 23, dtype=torch.bool)
        >>> net(nodes, adj, nm, logits_task, amask).shape
        torch.Size([5, 2, 23])
    """

    def __init__(
        self,
        in_features: int = NODE_FEATURES,
        width: int = 48,
        n_hops: int = 2,
        n_mlp_layers: int = 1,
        n_actions: int = N_ACTIONS,
        activation: type[nn.Module] = nn.ReLU,
        ego_skip: bool = True,
        risk_input: bool = False,
    ) -> None:
        super().__init__()
        if width <= 0 or n_hops <= 0 or n_mlp_layers < 0:
            raise ValueError(f"need width > 0, n_hops > 0, n_mlp_layers >= 0; got {width}, {n_hops}, {n_mlp_layers}")
        self.encoder = GraphEncoder(in_features, (width,) * n_hops, activation=activation,
                                    ego_skip=width if ego_skip else 0)
        self.risk_input = bool(risk_input)
        self.head = MLP(
            in_features=self.encoder.out_features + n_actions + int(self.risk_input),
            out_features=n_actions,
            num_cells=[width] * n_mlp_layers,
            activation_class=activation,
        )
        self.width = width
        self.n_actions = n_actions

    def forward(
        self, nodes: Tensor, adjacency: Tensor, node_mask: Tensor, logits_task: Tensor, action_mask: Tensor,
        risk: Tensor | None = None,
    ) -> Tensor:
        _check_mask_width("SafetyActorNet", action_mask, logits_task, Keys.action_mask)  # the task head's width
        p_task = masked_log_softmax(logits_task.detach(), action_mask.bool()).exp()
        parts = [self.encoder(nodes, adjacency, node_mask), p_task]
        if self.risk_input:
            if risk is None:
                raise ValueError(f"this SafetyActorNet reads the DCZ risk (risk_input=True) but got none: run the env "
                                 f"with a DCZRiskAnnotator writing {Keys.risk!r} and build the actor with make_drs_actor")
            parts.append(risk.to(p_task.dtype).reshape(*p_task.shape[:-1], 1))
        return self.head(torch.cat(parts, -1))


def build_safety_actor_net(
    task_net: nn.Module | int,
    ratio: float = DEFAULT_SAFETY_RATIO,
    *,
    in_features: int = NODE_FEATURES,
    n_hops: int = 2,
    n_mlp_layers: int = 1,
    n_actions: int = N_ACTIONS,
    activation: type[nn.Module] = nn.ReLU,
    ego_skip: bool | None = None,
    risk_input: bool = False,
) -> SafetyActorNet:
    """Build a :class:`SafetyActorNet` whose parameter count is closest to ``ratio`` times the task actor's.

    The hidden width is the integer that minimises ``|params(safety) / params(task) - ratio|``.

    Args:
        task_net: the task actor (or its parameter count).
        ratio: requested size ratio safety/task, in ``(0, 1]`` (0.27 in the paper).
        in_features, n_hops, n_mlp_layers, n_actions, activation: see :class:`SafetyActorNet`.
        ego_skip: give the safety encoder an ego skip; ``None`` (default): as the task net's encoder has one (a
            plain ``int`` task size: yes).
        risk_input: see :class:`SafetyActorNet`.

    Examples:
        >>> task = TaskActorNet()
        >>> safe = build_safety_actor_net(task)
        >>> round(count_parameters(safe) / count_parameters(task), 2)
        0.27
    """
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must lie in (0, 1], got {ratio}")
    target = ratio * (task_net if isinstance(task_net, int) else count_parameters(task_net))
    if ego_skip is None:
        encoder = getattr(task_net, "encoder", None)
        ego_skip = bool(getattr(encoder, "ego_skip", 1))
    skip = 1 if ego_skip else 0

    def n_params(w: int) -> int:
        gcn = (in_features + 1) * w * (1 + skip) + (n_hops - 1) * (w + 1) * w
        mlp_in = w * (1 + skip) + n_actions + int(risk_input)
        if n_mlp_layers == 0:
            return gcn + (mlp_in + 1) * n_actions
        mlp = (mlp_in + 1) * w + (n_mlp_layers - 1) * (w + 1) * w + (w + 1) * n_actions
        return gcn + mlp

    hi = 1
    while n_params(hi) < target:
        hi *= 2
    best = min(range(1, hi + 1), key=lambda w: abs(n_params(w) - target))
    net = SafetyActorNet(in_features, best, n_hops, n_mlp_layers, n_actions, activation, bool(ego_skip), risk_input)
    if count_parameters(net) != n_params(best):  # the closed form must track the architecture
        raise AssertionError(f"parameter formula mismatch: {count_parameters(net)} != {n_params(best)}")
    return net


def _obs_keys(nodes_key, adjacency_key, node_mask_key):
    return [nodes_key, adjacency_key, node_mask_key]


def make_drs_actor(
    task_net: nn.Module | None = None,
    safety_net: nn.Module | None = None,
    *,
    safety_ratio: float = DEFAULT_SAFETY_RATIO,
    spec=None,
    nodes_key=Keys.nodes,
    adjacency_key=Keys.adjacency,
    node_mask_key=Keys.node_mask,
    action_mask_key=Keys.action_mask,
    alpha_key=Keys.alpha,
    logits_task_key=Keys.logits_task,
    logits_safe_key=Keys.logits_safe,
    action_key=Keys.action,
    log_prob_key=Keys.action_log_prob,
    risk_key=Keys.risk,
    default_interaction_type: InteractionType = InteractionType.DETERMINISTIC,
) -> ProbabilisticActor:
    """The DRS-RL hybrid actor: task head + safety head mixed by ``alpha`` under a masked residual policy.

    Reads the observation (nodes, adjacency, node mask), the action mask and ``alpha``; writes both heads' logits,
    the sampled action and its log-probability under the hybrid policy (``return_log_prob=True``). As for any
    TorchRL ``ProbabilisticActor``, the default interaction type is ``DETERMINISTIC`` (the hybrid arg-max, used
    for evaluation: the authors test greedily), while collectors sample (they run under
    ``set_exploration_type(ExplorationType.RANDOM)`` by default).

    Args:
        task_net: a :class:`TaskActorNet` (default-sized one if ``None``).
        safety_net: a :class:`SafetyActorNet`; if ``None`` one is built at ``safety_ratio`` of ``task_net``.
        safety_ratio: size ratio for the built safety net.
        spec: optional action spec (e.g. ``env.full_action_spec[Keys.action]``).
        *_key: TensorDict keys (defaults from :class:`~drs_torchrl.contract.Keys`); ``risk_key`` is read only by a
            safety net built with ``risk_input=True``.
        default_interaction_type: how an action is drawn outside any ``set_exploration_type`` context.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_drs_actor()
        >>> td = TensorDict({"agents": {
        ...     "observation": {"nodes": torch.randn(4, 2, 6, 24), "adjacency": torch.ones(4, 2, 6, 6),
        ...                     "node_mask": torch.ones(4, 2, 6, dtype=torch.bool)},
        ...     "action_mask": torch.ones(4, 2, 23, dtype=torch.bool), "alpha": torch.full((4, 2, 1), 0.8)}}, [4])
        >>> td = actor(td)
        >>> td["agents", "action"].shape, td["agents", "action_log_prob"].shape, td["agents", "logits_safe"].shape
        (torch.Size([4, 2]), torch.Size([4, 2]), torch.Size([4, 2, 23]))
    """
    task_net = TaskActorNet() if task_net is None else task_net
    safety_net = build_safety_actor_net(task_net, safety_ratio) if safety_net is None else safety_net
    obs = _obs_keys(nodes_key, adjacency_key, node_mask_key)
    safety_in = [*obs, logits_task_key, action_mask_key] + ([risk_key] if getattr(safety_net, "risk_input", False) else [])
    nets = TensorDictSequential(
        TensorOutModule(task_net, in_keys=obs, out_keys=[logits_task_key]),
        TensorOutModule(safety_net, in_keys=safety_in, out_keys=[logits_safe_key]),
    )
    return ProbabilisticActor(
        nets,
        in_keys={"logits_task": logits_task_key, "logits_safe": logits_safe_key, "mask": action_mask_key, "alpha": alpha_key},
        out_keys=[action_key],
        spec=spec,
        distribution_class=HybridMaskedCategorical,
        distribution_kwargs={"mask_key": action_mask_key, "alpha_key": alpha_key},
        return_log_prob=True,
        log_prob_key=log_prob_key,
        default_interaction_type=default_interaction_type,
    )


def make_task_actor(
    task_net: nn.Module | None = None,
    *,
    spec=None,
    nodes_key=Keys.nodes,
    adjacency_key=Keys.adjacency,
    node_mask_key=Keys.node_mask,
    action_mask_key=Keys.action_mask,
    logits_key=Keys.logits_task,
    action_key=Keys.action,
    log_prob_key=Keys.action_log_prob,
    default_interaction_type: InteractionType = InteractionType.DETERMINISTIC,
) -> ProbabilisticActor:
    """Task-only masked actor (TorchRL ``MaskedCategorical``) for the CPPO baseline, on the same task network.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_task_actor()
        >>> mask = torch.zeros(4, 2, 23, dtype=torch.bool); mask[..., :3] = True
        >>> td = TensorDict({"agents": {
        ...     "observation": {"nodes": torch.randn(4, 2, 6, 24), "adjacency": torch.ones(4, 2, 6, 6),
        ...                     "node_mask": torch.ones(4, 2, 6, dtype=torch.bool)}, "action_mask": mask}}, [4])
        >>> bool(actor(td)["agents", "action"].lt(3).all())
        True
    """
    task_net = TaskActorNet() if task_net is None else task_net
    module = TensorOutModule(
        task_net, in_keys=_obs_keys(nodes_key, adjacency_key, node_mask_key), out_keys=[logits_key]
    )
    return ProbabilisticActor(
        module,
        in_keys={"logits": logits_key, "mask": action_mask_key},
        out_keys=[action_key],
        spec=spec,
        distribution_class=KeyedMaskedCategorical,
        distribution_kwargs={"mask_key": action_mask_key},
        return_log_prob=True,
        log_prob_key=log_prob_key,
        default_interaction_type=default_interaction_type,
    )

