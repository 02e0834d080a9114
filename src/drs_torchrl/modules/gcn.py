"""Dense, batched graph convolution over the ego-centric interaction graph.

Every observation of the key contract is ego-centric: node 0 is the observing AV, then the other AVs, background
vehicles, pedestrians and zero padding (``node_mask`` False). :class:`GraphEncoder` runs a few GCN layers
(Kipf & Welling) on the dense graph and returns the embedding of node 0, so one network serves every agent of a
centralised policy by batching over the agent dimension.

Direction of information flow: a layer computes ``H' = act(Â H W)`` where row ``i`` of ``Â`` collects the
neighbours that node ``i`` *receives from*. With the default ``symmetrize=True`` the adjacency is made undirected
(``A or A^T``), so the ego receives from every participant it is linked to in either direction; this fixes the
reference implementation, whose aggregation direction meant AV embeddings never received background-vehicle
features.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from drs_torchrl.contract import NODE_FEATURES

__all__ = ["GraphEncoder", "normalized_adjacency", "DEFAULT_EGO_SKIP"]

#: Width of the ego skip of the kit's task networks, critics and Q-networks (0 = the paper's plain GCN).
DEFAULT_EGO_SKIP = 64


def normalized_adjacency(adjacency: Tensor, node_mask: Tensor, symmetrize: bool = True) -> Tensor:
    """Symmetrically normalised adjacency with self-loops, restricted to real nodes.

    Computes ``D^-1/2 (A_m + I) D^-1/2`` with ``A_m[i, j] = A[i, j] * m_i * m_j`` (zero diagonal) and ``D`` the row
    sums of ``A_m + I``. Every node (padding included) keeps its self-loop, so no degree is ever zero; padding nodes
    are linked to nothing else, so they neither send nor receive.

    Args:
        adjacency: ``[*, N, N]`` float or bool, non-zero where a link exists. Row ``i`` lists what node ``i``
            receives from (before symmetrisation).
        node_mask: ``[*, N]`` bool (or 0/1), True for real participants.
        symmetrize: if True (default) use ``max(A, A^T)`` so links work in both directions.

    Returns:
        ``[*, N, N]`` normalised adjacency, same dtype as ``adjacency`` (float32 if it was bool).

    Examples:
        >>> import torch
        >>> a = torch.tensor([[0., 1., 0.], [1., 0., 0.], [0., 0., 0.]])
        >>> m = torch.tensor([True, True, False])
        >>> normalized_adjacency(a, m)
        tensor([[0.5000, 0.5000, 0.0000],
                [0.5000, 0.5000, 0.0000],
                [0.0000, 0.0000, 1.0000]])
    """
    if adjacency.shape[-1] != adjacency.shape[-2]:
        raise ValueError(f"adjacency must be square in its last two dims, got shape {tuple(adjacency.shape)}")
    if node_mask.shape[-1] != adjacency.shape[-1]:
        raise ValueError(
            f"node_mask last dim {node_mask.shape[-1]} does not match the adjacency's {adjacency.shape[-1]} nodes"
        )
    a = adjacency.to(torch.get_default_dtype()) if not adjacency.is_floating_point() else adjacency
    a = (a != 0).to(a.dtype)
    if symmetrize:
        a = torch.maximum(a, a.transpose(-1, -2))
    m = node_mask.to(a.dtype)
    n = a.shape[-1]
    eye = torch.eye(n, dtype=a.dtype, device=a.device)
    a = a * (m.unsqueeze(-1) * m.unsqueeze(-2)) * (1.0 - eye) + eye
    d_inv_sqrt = a.sum(-1).rsqrt()
    return d_inv_sqrt.unsqueeze(-1) * a * d_inv_sqrt.unsqueeze(-2)


class _LastResult:
    """The last result of one computation on a few tensors, reused while :meth:`GraphEncoder.forward` is called again
    on the very same tensors.

    The DRS-PPO loss runs three encoders (task actor, safety actor, critic) on one minibatch, and the actor two on
    every collected step: all read the very same ``adjacency``, ``node_mask`` and ``nodes`` tensors, so ``Â``, the
    masked node features and (for a widening first layer) their aggregation ``Â H`` are computed once and handed to
    the others (the same tensors: bit-identical). An entry is reused only for the same tensor objects (held here,
    so their ids cannot be recycled) at the same version counters (an in-place write misses), the same extra key and
    grad mode, outside inference mode, and never for inputs that require grad.
    """

    def __init__(self) -> None:
        self.key: tuple | None = None
        self.inputs: tuple = ()
        self.value = None

    def get(self, inputs: tuple, extra: tuple, compute):
        if torch.is_inference_mode_enabled() or any(t.requires_grad or t.is_inference() for t in inputs):
            return compute()
        key = (*((id(t), t._version) for t in inputs), extra, torch.is_grad_enabled())
        if self.key == key and all(a is b for a, b in zip(self.inputs, inputs)):
            return self.value
        value = compute()
        self.key, self.inputs, self.value = key, inputs, value
        return value


_last_adjacency, _last_inputs, _last_aggregate = _LastResult(), _LastResult(), _LastResult()


def _masked_nodes(nodes: Tensor, node_mask: Tensor) -> tuple[Tensor, Tensor]:
    m = node_mask.to(nodes.dtype).unsqueeze(-1)
    return m, nodes * m


class GraphEncoder(nn.Module):
    """Dense batched GCN encoder returning the ego (node 0) embedding.

    Layer ``k`` computes ``H_{k+1} = act(Â H_k W_k + b_k) * m`` with ``Â`` from :func:`normalized_adjacency` and
    ``m`` the node mask (on the input features and the output; ``Â`` links a padding node to nothing but itself, so
    padding rows never reach a real node and the hidden layers skip the mask: the same values). With ``L`` layers the ego
    sees its ``L``-hop neighbourhood. The output is ``H_L[..., 0, :]``, optionally followed by a linear map to
    ``out_features``. Leading dims are arbitrary (batch, time, agents, ...). The products are evaluated in the
    cheaper order: ``(Â H) W`` where a layer widens, ``Â (H W)`` where it narrows, and the last layer for the ego row
    alone, ``(Â[0] H) W`` (the same function; float rounding differs from the naive order at the 1e-7 level).

    Args:
        in_features: node feature width (default :data:`~drs_torchrl.contract.NODE_FEATURES`).
        hidden_sizes: width of each GCN layer; its length is the number of hops.
        out_features: if given, a final ``nn.Linear`` maps the ego embedding to this width; else the embedding
            width is ``hidden_sizes[-1]``.
        activation: activation class applied after every GCN layer.
        symmetrize: make the adjacency undirected (see :func:`normalized_adjacency`).
        ego_skip: width of the ego skip (node 0's own features through ``Linear`` + ``activation``, concatenated to
            the GCN ego embedding); 0 (default) = the plain GCN. The output width is ``hidden_sizes[-1] + ego_skip``
            before the optional ``out_features`` map.

    Examples:
        >>> import torch
        >>> enc = GraphEncoder(hidden_sizes=(16, 32))
        >>> nodes = torch.randn(4, 2, 6, 24)           # batch, agents, nodes, features
        >>> adj = torch.ones(4, 2, 6, 6)
        >>> mask = torch.tensor([True] * 4 + [False] * 2).expand(4, 2, 6)
        >>> enc(nodes, adj, mask).shape, enc.out_features
        (torch.Size([4, 2, 32]), 32)
        >>> skip = GraphEncoder(hidden_sizes=(16, 32), ego_skip=8)
        >>> skip(nodes, adj, mask).shape, skip.out_features
        (torch.Size([4, 2, 40]), 40)
    """

    out_features: int

    def __init__(
        self,
        in_features: int = NODE_FEATURES,
        hidden_sizes: Sequence[int] = (64, 128),
        out_features: int | None = None,
        activation: type[nn.Module] = nn.ReLU,
        symmetrize: bool = True,
        ego_skip: int = 0,
    ) -> None:
        super().__init__()
        hidden_sizes = tuple(int(h) for h in hidden_sizes)
        if not hidden_sizes or any(h <= 0 for h in hidden_sizes):
            raise ValueError(f"hidden_sizes must be a non-empty sequence of positive ints, got {hidden_sizes}")
        if in_features <= 0:
            raise ValueError(f"in_features must be positive, got {in_features}")
        self.in_features = int(in_features)
        self.symmetrize = bool(symmetrize)
        widths = (self.in_features, *hidden_sizes)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.activations = nn.ModuleList(activation() for _ in hidden_sizes)
        if isinstance(ego_skip, bool) or int(ego_skip) != ego_skip or ego_skip < 0:
            raise ValueError(f"ego_skip must be a non-negative int (0 = no skip), got {ego_skip!r}")
        self.ego_skip = int(ego_skip)
        self.skip: nn.Module | None = None
        if self.ego_skip:
            self.skip = nn.Sequential(nn.Linear(self.in_features, self.ego_skip), activation())
        width = hidden_sizes[-1] + self.ego_skip
        if out_features is not None:
            self.head: nn.Module = nn.Linear(width, int(out_features))
            self.out_features = int(out_features)
        else:
            self.head = nn.Identity()
            self.out_features = width

    def forward(self, nodes: Tensor, adjacency: Tensor, node_mask: Tensor) -> Tensor:
        """Encode ``[*, N, F]`` nodes with ``[*, N, N]`` adjacency and ``[*, N]`` mask into ``[*, out_features]``."""
        if nodes.shape[-1] != self.in_features:
            raise ValueError(
                f"nodes have {nodes.shape[-1]} features but the encoder was built with in_features="
                f"{self.in_features}; pass in_features={nodes.shape[-1]} or fix the observation"
            )
        if nodes.shape[:-1] != node_mask.shape or adjacency.shape[:-1] != node_mask.shape:
            raise ValueError(
                "shape mismatch: nodes [*, N, F], adjacency [*, N, N] and node_mask [*, N] must share [*, N]; got "
                f"{tuple(nodes.shape)}, {tuple(adjacency.shape)}, {tuple(node_mask.shape)}"
            )
        adjacency = adjacency.to(nodes.dtype)
        # Â, the masked features and their aggregation: shared by the encoders reading the same tensors (_LastResult)
        a_hat = _last_adjacency.get((adjacency, node_mask), (self.symmetrize,),
                                    lambda: normalized_adjacency(adjacency, node_mask, self.symmetrize))
        m, h = _last_inputs.get((nodes, node_mask), (), lambda: _masked_nodes(nodes, node_mask))
        *hidden, last = zip(self.layers, self.activations)
        for i, (layer, act) in enumerate(hidden):
            # Â H W in the cheaper order: aggregate on the narrower side of the layer. A padding row of H is not
            # zeroed: Â[i, j] = 0 (exactly) for a real node i and a padding node j, so it adds exact zeros to the real
            # rows, the same values and gradients as with the mask (one [*, N, width] product less each way)
            if layer.in_features < layer.out_features:
                agg = _last_aggregate.get((a_hat, h), (), lambda: a_hat @ h) if i == 0 else a_hat @ h
                h = act(layer(agg))
            else:
                h = act(a_hat @ nn.functional.linear(h, layer.weight) + layer.bias)
        # only the ego row of the last layer is returned: (Â[0] H) W, one aggregated row through the layer
        layer, act = last
        z = act(layer((a_hat[..., :1, :] @ h)[..., 0, :])) * m[..., 0, :]
        if self.skip is not None:  # the ego's own features, unmixed (node 0 is always a real participant)
            z = torch.cat([z, self.skip(nodes[..., 0, :])], -1)
        return self.head(z)
