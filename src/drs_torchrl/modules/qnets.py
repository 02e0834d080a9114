"""Value-based baselines of the paper: CDQN and CD3QN over the shared graph observation.

Both are *centralised* in the paper's sense: every AV reads the same fused (V2V) interaction graph, seen from its own
ego node, and all AVs share one Q-network (parameter sharing over the agent dimension). The network is the project's
GCN (:class:`~drs_torchrl.modules.gcn.GraphEncoder`) followed by

- CDQN: an MLP head giving one Q-value per action;
- CD3QN (double + dueling): a value head ``V(s)`` and an advantage head ``A(s, a)`` combined as
  ``Q = V + A - mean_{a legal} A`` (the mean runs over the legal actions of the action mask only, so the
  normalisation is not pulled by actions the agent can never take). "Double" is a property of the loss:
  ``DQNLoss(double_dqn=True, delay_value=True)``.

Illegal actions are masked where TorchRL selects actions: :func:`make_qvalue_actor` builds a
:class:`~torchrl.modules.QValueActor` with ``action_mask_key`` (greedy argmax over legal actions only; the stored
``action_value`` holds ``finfo.min`` at illegal actions) and :func:`make_egreedy_policy` adds an
:class:`~torchrl.modules.EGreedyModule` that draws its random actions from the masked spec.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictSequential
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Categorical, Composite, TensorSpec
from torchrl.modules import MLP, EGreedyModule, QValueActor

from drs_torchrl.contract import AGENT_GROUP, N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules._tdmodule import TensorOutModule
from drs_torchrl.modules.gcn import DEFAULT_EGO_SKIP, GraphEncoder

__all__ = [
    "ACTION_VALUE_KEY",
    "CHOSEN_ACTION_VALUE_KEY",
    "GraphQNet",
    "make_egreedy_policy",
    "make_qvalue_actor",
]

#: Default keys of the Q-values (not in ``contract.Keys``: only the value-based baselines write them).
ACTION_VALUE_KEY = (AGENT_GROUP, "action_value")
CHOSEN_ACTION_VALUE_KEY = (AGENT_GROUP, "chosen_action_value")


class GraphQNet(nn.Module):
    """GCN Q-network over the ego-centric graph, plain (CDQN) or dueling (CD3QN).

    ``forward(nodes [*, N, F], adjacency [*, N, N], node_mask [*, N], action_mask [*, n_actions] = None)`` returns
    Q-values ``[*, n_actions]`` for every leading dim (batch, time, agents). The action mask only enters the dueling
    normalisation (mean of the advantages over legal actions; all actions when ``action_mask`` is None or a row has
    no legal action); selection-time masking is the job of :class:`~torchrl.modules.QValueActor`.

    Args:
        in_features: node feature width.
        gcn_hidden: GCN layer widths (one per hop).
        mlp_hidden: hidden widths of each head.
        n_actions: number of discrete actions.
        dueling: build the dueling form (CD3QN).
        activation: activation class.

    Examples:
        >>> import torch
        >>> net = GraphQNet(dueling=True)
        >>> nodes, adj = torch.randn(4, 2, 6, 24), torch.ones(4, 2, 6, 6)
        >>> node_mask = torch.ones(4, 2, 6, dtype=torch.bool)
        >>> action_mask = torch.rand(4, 2, 23) > 0.3
        >>> q = net(nodes, adj, node_mask, action_mask)
        >>> v, adv = net.dueling_streams(nodes, adj, node_mask)
        >>> q.shape, v.shape, adv.shape
        (torch.Size([4, 2, 23]), torch.Size([4, 2, 1]), torch.Size([4, 2, 23]))
    """

    def __init__(
        self,
        in_features: int = NODE_FEATURES,
        gcn_hidden: Sequence[int] = (64, 128),
        mlp_hidden: Sequence[int] = (128,),
        n_actions: int = N_ACTIONS,
        dueling: bool = False,
        activation: type[nn.Module] = nn.ReLU,
        ego_skip: int = DEFAULT_EGO_SKIP,
    ) -> None:
        super().__init__()
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.encoder = GraphEncoder(in_features, gcn_hidden, activation=activation, ego_skip=ego_skip)
        self.n_actions = int(n_actions)
        self.dueling = bool(dueling)
        width = self.encoder.out_features

        def head(out: int) -> MLP:
            return MLP(in_features=width, out_features=out, num_cells=list(mlp_hidden), activation_class=activation)

        if self.dueling:
            self.value_head = head(1)
            self.advantage_head = head(self.n_actions)
        else:
            self.q_head = head(self.n_actions)

    def dueling_streams(self, nodes: Tensor, adjacency: Tensor, node_mask: Tensor) -> tuple[Tensor, Tensor]:
        """The raw dueling streams ``(V [*, 1], A [*, n_actions])`` (dueling nets only)."""
        if not self.dueling:
            raise RuntimeError("dueling_streams needs a dueling GraphQNet (dueling=True).")
        z = self.encoder(nodes, adjacency, node_mask)
        return self.value_head(z), self.advantage_head(z)

    def forward(
        self, nodes: Tensor, adjacency: Tensor, node_mask: Tensor, action_mask: Tensor | None = None
    ) -> Tensor:
        if not self.dueling:
            return self.q_head(self.encoder(nodes, adjacency, node_mask))
        value, adv = self.dueling_streams(nodes, adjacency, node_mask)
        if action_mask is None:
            return value + adv - adv.mean(-1, keepdim=True)
        if action_mask.shape != adv.shape:
            raise ValueError(
                f"action_mask of shape {tuple(action_mask.shape)} does not match the Q-values {tuple(adv.shape)}; "
                f"it must be [*, {self.n_actions}] bool."
            )
        legal = action_mask.to(torch.bool)
        # A row without any legal action (should not happen: finished AVs allow action 0) uses every action.
        legal = legal | ~legal.any(-1, keepdim=True)
        legal_f = legal.to(adv.dtype)
        mean_adv = (adv * legal_f).sum(-1, keepdim=True) / legal_f.sum(-1, keepdim=True)
        return value + adv - mean_adv


def _action_spec(action_spec: TensorSpec | None, action_key: NestedKey, n_actions: int) -> TensorSpec | None:
    if action_spec is None:
        return None
    action_spec = action_spec.clone()  # EGreedyModule mutates the mask of its spec
    if isinstance(action_spec, Composite):
        if action_key not in action_spec.keys(True, True):
            raise KeyError(
                f"The action spec has no entry {action_key!r}; pass env.full_action_spec or the action leaf spec."
            )
        leaf = action_spec[action_key]
    else:
        leaf = action_spec
    n = getattr(getattr(leaf, "space", None), "n", None)
    if not isinstance(leaf, Categorical) or n != n_actions:
        raise ValueError(
            f"The action spec at {action_key!r} must be Categorical with {n_actions} actions, got {leaf!r}."
        )
    return action_spec


def make_qvalue_actor(
    action_spec: TensorSpec | None = None,
    *,
    dueling: bool = False,
    net: GraphQNet | None = None,
    gcn_hidden: Sequence[int] = (64, 128),
    mlp_hidden: Sequence[int] = (128,),
    n_actions: int = N_ACTIONS,
    ego_skip: int = DEFAULT_EGO_SKIP,
    nodes_key: NestedKey = Keys.nodes,
    adjacency_key: NestedKey = Keys.adjacency,
    node_mask_key: NestedKey = Keys.node_mask,
    action_mask_key: NestedKey = Keys.action_mask,
    action_key: NestedKey = Keys.action,
    action_value_key: NestedKey = ACTION_VALUE_KEY,
    chosen_action_value_key: NestedKey = CHOSEN_ACTION_VALUE_KEY,
) -> QValueActor:
    """The CDQN (``dueling=False``) or CD3QN (``dueling=True``) greedy actor, a TorchRL ``QValueActor``.

    It writes ``action_value_key`` (Q-values, ``finfo.min`` at illegal actions), ``action_key`` (greedy legal
    action) and ``chosen_action_value_key``. Plug it into ``DQNLoss(actor, double_dqn=..., delay_value=True)`` with
    ``loss.set_keys(action=..., action_value=..., value=..., reward=Keys.reward, done=Keys.done,
    terminated=Keys.terminated)`` and ``loss.loss_mask_key = Keys.mask`` (see ``docs/replay_and_baselines.md``).

    Args:
        action_spec: the env's ``full_action_spec`` (or the action leaf spec). Needed for e-greedy and for the
            action-shape check; cloned.

    Keyword Args:
        dueling: CD3QN's dueling head.
        net: a prebuilt :class:`GraphQNet` (overrides ``dueling``, ``gcn_hidden``, ``mlp_hidden``, ``ego_skip``).
        gcn_hidden, mlp_hidden, n_actions, ego_skip: see :class:`GraphQNet`.
        nodes_key, adjacency_key, node_mask_key, action_mask_key, action_key, action_value_key,
            chosen_action_value_key: TensorDict keys.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> actor = make_qvalue_actor(dueling=True)
        >>> mask = torch.zeros(3, 2, 23, dtype=torch.bool); mask[..., 4] = True
        >>> td = TensorDict({"agents": {"observation": {"nodes": torch.randn(3, 2, 5, 24),
        ...     "adjacency": torch.ones(3, 2, 5, 5), "node_mask": torch.ones(3, 2, 5, dtype=torch.bool)},
        ...     "action_mask": mask}}, [3])
        >>> actor(td)["agents", "action"]
        tensor([[4, 4],
                [4, 4],
                [4, 4]])
    """
    if net is None:
        net = GraphQNet(gcn_hidden=gcn_hidden, mlp_hidden=mlp_hidden, n_actions=n_actions, dueling=dueling,
                        ego_skip=ego_skip)
    in_keys = [nodes_key, adjacency_key, node_mask_key]
    if getattr(net, "dueling", False):
        in_keys.append(action_mask_key)
    module = TensorOutModule(net, in_keys=in_keys, out_keys=[action_value_key])
    spec = _action_spec(action_spec, action_key, net.n_actions)
    return QValueActor(
        module,
        spec=spec,
        action_space="categorical",
        action_key=action_key,
        action_value_key=action_value_key,
        chosen_action_value_key=chosen_action_value_key,
        action_mask_key=action_mask_key,
    )


def make_egreedy_policy(
    actor: QValueActor,
    action_spec: TensorSpec,
    *,
    eps_init: float = 1.0,
    eps_end: float = 0.05,
    annealing_num_steps: int = 10_000,
    action_key: NestedKey = Keys.action,
    action_mask_key: NestedKey = Keys.action_mask,
) -> TensorDictSequential:
    """Greedy ``actor`` followed by a masked :class:`~torchrl.modules.EGreedyModule` (the collection policy).

    Random actions are drawn from ``action_spec`` restricted to the legal actions at ``action_mask_key``. Call
    ``policy[-1].step(n)`` after collecting ``n`` frames to anneal epsilon.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical, Composite
        >>> spec = Composite(agents=Composite(action=Categorical(23, shape=(2,)), shape=(2,)))
        >>> policy = make_egreedy_policy(make_qvalue_actor(spec), spec, eps_init=1.0)
        >>> mask = torch.zeros(3, 2, 23, dtype=torch.bool); mask[..., 7] = True
        >>> td = TensorDict({"agents": {"observation": {"nodes": torch.randn(3, 2, 5, 24),
        ...     "adjacency": torch.ones(3, 2, 5, 5), "node_mask": torch.ones(3, 2, 5, dtype=torch.bool)},
        ...     "action_mask": mask}}, [3])
        >>> bool((policy(td)["agents", "action"] == 7).all())
        True
    """
    if not 0.0 <= eps_end <= eps_init <= 1.0:
        raise ValueError(f"need 0 <= eps_end <= eps_init <= 1, got eps_init={eps_init}, eps_end={eps_end}.")
    spec = _action_spec(action_spec, action_key, _n_actions(actor))
    explore = EGreedyModule(
        spec,
        eps_init=eps_init,
        eps_end=eps_end,
        annealing_num_steps=annealing_num_steps,
        action_key=action_key,
        action_mask_key=action_mask_key,
    )
    return TensorDictSequential(actor, explore)


def _n_actions(actor: QValueActor) -> int:
    for m in actor.modules():
        if isinstance(m, GraphQNet):
            return m.n_actions
    return N_ACTIONS
