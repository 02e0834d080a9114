"""Centralised value networks for the task and safety streams (V_task, V_safe).

:class:`ValueNet` is a GCN encoder with one or more scalar value heads. :func:`make_critics` returns TensorDict
modules writing ``("agents", "state_value")`` (V_task) and ``("agents", "safety_state_value")`` (V_safe), either as
one module with a shared graph trunk and two heads (``shared_trunk=True``, the default: one GCN pass for both
values) or as two independent modules.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.modules import MLP

from drs_torchrl.contract import NODE_FEATURES, Keys
from drs_torchrl.modules._tdmodule import TensorOutModule
from drs_torchrl.modules.gcn import DEFAULT_EGO_SKIP, GraphEncoder

__all__ = ["ValueNet", "make_critics", "make_value_module"]


class ValueNet(nn.Module):
    """GCN ego embedding -> ``n_heads`` independent MLP heads, each giving a ``[*, 1]`` value.

    ``forward`` returns one tensor per head (a tensor if ``n_heads == 1``, else a tuple).

    Examples:
        >>> net = ValueNet(n_heads=2)
        >>> v_task, v_safe = net(torch.randn(3, 2, 5, 24), torch.ones(3, 2, 5, 5), torch.ones(3, 2, 5, dtype=torch.bool))
        >>> v_task.shape, v_safe.shape
        (torch.Size([3, 2, 1]), torch.Size([3, 2, 1]))
    """

    def __init__(
        self,
        in_features: int = NODE_FEATURES,
        gcn_hidden: Sequence[int] = (64, 128),
        mlp_hidden: Sequence[int] = (128,),
        n_heads: int = 1,
        activation: type[nn.Module] = nn.ReLU,
        ego_skip: int = DEFAULT_EGO_SKIP,
    ) -> None:
        super().__init__()
        if n_heads < 1:
            raise ValueError(f"n_heads must be >= 1, got {n_heads}")
        self.encoder = GraphEncoder(in_features, gcn_hidden, activation=activation, ego_skip=ego_skip)
        self.heads = nn.ModuleList(
            MLP(in_features=self.encoder.out_features, out_features=1, num_cells=list(mlp_hidden), activation_class=activation)
            for _ in range(n_heads)
        )

    def forward(self, nodes: Tensor, adjacency: Tensor, node_mask: Tensor) -> Tensor | tuple[Tensor, ...]:
        z = self.encoder(nodes, adjacency, node_mask)
        out = tuple(head(z) for head in self.heads)
        return out[0] if len(out) == 1 else out


def make_value_module(
    net: nn.Module | None = None,
    *,
    out_keys: Sequence = (Keys.state_value,),
    nodes_key=Keys.nodes,
    adjacency_key=Keys.adjacency,
    node_mask_key=Keys.node_mask,
) -> TensorDictModule:
    """Wrap a value network (default: a one-head :class:`ValueNet`) reading the graph observation.

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = make_value_module()
        >>> td = TensorDict({"agents": {"observation": {"nodes": torch.randn(3, 2, 5, 24),
        ...     "adjacency": torch.ones(3, 2, 5, 5), "node_mask": torch.ones(3, 2, 5, dtype=torch.bool)}}}, [3])
        >>> critic(td)["agents", "state_value"].shape
        torch.Size([3, 2, 1])
    """
    out_keys = list(out_keys)
    net = ValueNet(n_heads=len(out_keys)) if net is None else net
    return TensorOutModule(net, in_keys=[nodes_key, adjacency_key, node_mask_key], out_keys=out_keys)


def make_critics(
    shared_trunk: bool = True,
    *,
    gcn_hidden: Sequence[int] = (64, 128),
    mlp_hidden: Sequence[int] = (128,),
    ego_skip: int = DEFAULT_EGO_SKIP,
    value_key=Keys.state_value,
    safety_value_key=Keys.safety_state_value,
    nodes_key=Keys.nodes,
    adjacency_key=Keys.adjacency,
    node_mask_key=Keys.node_mask,
) -> tuple[TensorDictModule, TensorDictModule | None]:
    """Build V_task and V_safe.

    Returns ``(critic, safety_critic)``: with ``shared_trunk=True`` ``critic`` writes both value keys and
    ``safety_critic`` is ``None``; otherwise two independent modules. Both forms plug into
    :class:`~drs_torchrl.objectives.DualPPOLoss` (``critic_network=``, ``safety_critic_network=``).

    Examples:
        >>> critic, safety_critic = make_critics()
        >>> critic.out_keys, safety_critic
        ([('agents', 'state_value'), ('agents', 'safety_state_value')], None)
    """
    keys = dict(nodes_key=nodes_key, adjacency_key=adjacency_key, node_mask_key=node_mask_key)
    sizes = dict(gcn_hidden=gcn_hidden, mlp_hidden=mlp_hidden, ego_skip=ego_skip)
    if shared_trunk:
        net = ValueNet(**sizes, n_heads=2)
        return make_value_module(net, out_keys=(value_key, safety_value_key), **keys), None
    task = make_value_module(ValueNet(**sizes), out_keys=(value_key,), **keys)
    safe = make_value_module(ValueNet(**sizes), out_keys=(safety_value_key,), **keys)
    return task, safe
