"""GraphEncoder: information reaches the ego, padding never leaks, ego output is invariant to non-ego order."""

import pytest
import torch

from drs_torchrl.contract import NODE_FEATURES
from drs_torchrl.modules.gcn import GraphEncoder, normalized_adjacency


def _graph(batch=(3, 2), n_real=5, n_pad=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = n_real + n_pad
    nodes = torch.randn(*batch, n, NODE_FEATURES, generator=g)
    nodes[..., n_real:, :] = 0.0
    mask = torch.zeros(*batch, n, dtype=torch.bool)
    mask[..., :n_real] = True
    adj = (torch.rand(*batch, n, n, generator=g) < 0.6).float()
    adj = torch.maximum(adj, adj.transpose(-1, -2))
    adj[..., n_real:, :] = 0
    adj[..., :, n_real:] = 0
    return nodes, adj, mask


def test_shapes_and_leading_dims():
    enc = GraphEncoder()
    nodes, adj, mask = _graph(batch=(4, 3, 2))
    out = enc(nodes, adj, mask)
    assert out.shape == (4, 3, 2, 128) and enc.out_features == 128
    enc2 = GraphEncoder(hidden_sizes=(8,), out_features=5)
    assert enc2(nodes[0, 0, 0], adj[0, 0, 0], mask[0, 0, 0]).shape == (5,)


def test_normalized_adjacency_matches_formula():
    nodes, adj, mask = _graph(batch=(), n_real=4, n_pad=2)
    a_hat = normalized_adjacency(adj, mask)
    a = adj[:4, :4].clone()
    a.fill_diagonal_(0)
    a = a + torch.eye(4)
    d = a.sum(-1).rsqrt()
    ref = d[:, None] * a * d[None, :]
    torch.testing.assert_close(a_hat[:4, :4], ref)
    torch.testing.assert_close(a_hat[4:, 4:], torch.eye(2))
    assert a_hat[:4, 4:].abs().sum() == 0 and a_hat[4:, :4].abs().sum() == 0


@pytest.mark.parametrize("direction", ["ego_row", "ego_col"])
def test_background_vehicle_reaches_ego(direction):
    """A BV linked to the ego in either direction (or 2 hops away) gets a non-zero gradient at the ego output."""
    torch.manual_seed(0)
    enc = GraphEncoder()
    n = 6
    nodes = torch.randn(n, NODE_FEATURES, requires_grad=True)
    mask = torch.tensor([True] * 4 + [False] * 2)
    adj = torch.zeros(n, n)
    # ego(0) - BV(2) direct link given in only one direction; BV(3) only linked to BV(2) (two hops)
    if direction == "ego_row":
        adj[0, 2] = 1
    else:
        adj[2, 0] = 1
    adj[2, 3] = 1
    out = enc(nodes, adj, mask)
    out.sum().backward()
    grad_norm = nodes.grad.norm(dim=-1)
    assert grad_norm[2] > 0, "direct neighbour's features do not reach the ego"
    assert grad_norm[3] > 0, "two-hop neighbour's features do not reach the ego"
    assert grad_norm[1] == 0, "an unlinked node must not influence the ego"
    assert torch.all(grad_norm[4:] == 0), "padding must not influence the ego"


def test_padding_changes_nothing():
    enc = GraphEncoder()
    nodes, adj, mask = _graph(n_real=5, n_pad=3)
    ref = enc(nodes, adj, mask)
    # garbage in the padding slots (features and links) must be ignored
    nodes2, adj2 = nodes.clone(), adj.clone()
    nodes2[..., 5:, :] = torch.randn_like(nodes2[..., 5:, :]) * 100
    adj2[..., :, 5:] = 1
    adj2[..., 5:, :] = 1
    torch.testing.assert_close(enc(nodes2, adj2, mask), ref)
    # removing the padding altogether gives the same ego output
    torch.testing.assert_close(enc(nodes[..., :5, :], adj[..., :5, :5], mask[..., :5]), ref, atol=1e-6, rtol=1e-5)


def test_permuting_non_ego_nodes_leaves_ego_unchanged():
    enc = GraphEncoder()
    nodes, adj, mask = _graph(n_real=6, n_pad=2)
    ref = enc(nodes, adj, mask)
    perm = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(7, generator=torch.Generator().manual_seed(3))])
    out = enc(nodes[..., perm, :], adj[..., perm, :][..., :, perm], mask[..., perm])
    torch.testing.assert_close(out, ref, atol=1e-6, rtol=1e-5)


def test_bad_inputs_raise():
    enc = GraphEncoder()
    nodes, adj, mask = _graph()
    with pytest.raises(ValueError, match="in_features"):
        enc(nodes[..., :10], adj, mask)
    with pytest.raises(ValueError, match="shape mismatch"):
        enc(nodes, adj[..., :4, :4], mask)
    with pytest.raises(ValueError, match="hidden_sizes"):
        GraphEncoder(hidden_sizes=())


def test_ego_skip_carries_the_ego_row_unmixed():
    """With ``ego_skip`` the last ``ego_skip`` outputs are a function of node 0's features alone: on a complete graph
    the GCN part moves when the other participants change, the skip part does not (and follows node 0)."""
    torch.manual_seed(0)
    enc = GraphEncoder(hidden_sizes=(16, 16), ego_skip=8)
    assert enc.out_features == 24
    nodes = torch.randn(3, 6, 24)
    adj, mask = torch.ones(3, 6, 6), torch.ones(3, 6, dtype=torch.bool)
    base = enc(nodes, adj, mask)
    others = nodes.clone()
    others[:, 1:] = torch.randn(3, 5, 24)
    moved = enc(others, adj, mask)
    assert torch.equal(moved[:, 16:], base[:, 16:])
    assert (moved[:, :16] - base[:, :16]).abs().max() > 1e-3
    ego = nodes.clone()
    ego[:, 0] += 1.0
    assert (enc(ego, adj, mask)[:, 16:] - base[:, 16:]).abs().max() > 1e-3
    with pytest.raises(ValueError, match="ego_skip"):
        GraphEncoder(ego_skip=-1)


def test_every_kit_network_has_the_ego_skip_and_the_safety_actor_keeps_its_ratio():
    from drs_torchrl.modules import GraphQNet, TaskActorNet, ValueNet, build_safety_actor_net, count_parameters

    task = TaskActorNet()
    for net in (task, ValueNet(), GraphQNet(), build_safety_actor_net(task)):
        assert net.encoder.ego_skip > 0, type(net).__name__
    assert TaskActorNet(ego_skip=0).encoder.skip is None
    for t in (task, TaskActorNet(ego_skip=0)):
        assert abs(count_parameters(build_safety_actor_net(t)) / count_parameters(t) - 0.27) < 0.01


def _reference_forward(enc: GraphEncoder, nodes, adjacency, node_mask):
    """The encoder as written before the update round three: Â recomputed, every hidden layer masked."""
    a_hat = normalized_adjacency(adjacency.to(nodes.dtype), node_mask, enc.symmetrize)
    m = node_mask.to(nodes.dtype).unsqueeze(-1)
    h = nodes * m
    *hidden, last = zip(enc.layers, enc.activations)
    for layer, act in hidden:
        if layer.in_features < layer.out_features:
            h = act(layer(a_hat @ h)) * m
        else:
            h = act(a_hat @ torch.nn.functional.linear(h, layer.weight) + layer.bias) * m
    layer, act = last
    z = act(layer((a_hat[..., :1, :] @ h)[..., 0, :])) * m[..., 0, :]
    if enc.skip is not None:
        z = torch.cat([z, enc.skip(nodes[..., 0, :])], -1)
    return enc.head(z)


@pytest.mark.parametrize("hidden", [(16, 32), (32, 16, 24), (8,)])
def test_unmasked_hidden_layers_and_shared_adjacency_are_bit_identical(hidden):
    torch.manual_seed(0)
    enc = GraphEncoder(hidden_sizes=hidden, ego_skip=8)
    for p in enc.parameters():  # biases away from zero: padding rows of the hidden layers are relu(b) != 0 unmasked
        torch.nn.init.uniform_(p, -0.5, 0.7)
    nodes, adj, mask = _graph(batch=(6, 2), n_real=4, n_pad=4, seed=3)
    nodes[..., 4:, :] = 5.0  # padding features and links that the mask must cancel
    adj[..., 4:, :] = 1.0
    mask[0, 0, 1:] = False  # an ego alone
    mask[1, 1, :] = False  # a finished agent: every node padding
    grads = []
    for fn in (lambda *a: _reference_forward(enc, *a), enc, enc):  # the second `enc` call reuses the cached Â
        enc.zero_grad()
        out = fn(nodes, adj, mask)
        (out * torch.linspace(-1, 1, out.shape[-1])).sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in enc.parameters()]))
    for out, g in grads[1:]:
        assert torch.equal(out, grads[0][0])
        assert all(torch.equal(a, b) for a, b in zip(g, grads[0][1]))


def test_shared_adjacency_is_reused_only_for_the_same_unchanged_inputs():
    from drs_torchrl.modules.gcn import _last_adjacency

    nodes, adj, mask = _graph(seed=4)

    def get(a, m, sym=True):
        return _last_adjacency.get((a, m), (sym,), lambda: normalized_adjacency(a, m, sym))

    first = get(adj, mask)
    assert get(adj, mask) is first  # the same tensors: reused
    assert torch.equal(get(adj, mask, False), normalized_adjacency(adj, mask, False))
    adj[0, 0, 0, 1] = 1.0 - adj[0, 0, 0, 1]  # an in-place write: recomputed
    fresh = get(adj, mask)
    assert fresh is not first and torch.equal(fresh, normalized_adjacency(adj, mask))
    other = mask.clone()
    other[..., 1] = False  # another node mask (a new tensor): recomputed
    assert torch.equal(get(adj, other), normalized_adjacency(adj, other))
    with torch.inference_mode():  # never cached there (inference tensors have no version counter)
        a2, m2 = adj.clone(), mask.clone()
        assert torch.equal(get(a2, m2), normalized_adjacency(adj, mask))
    assert torch.equal(get(a2, m2), normalized_adjacency(adj, mask))
    grad_adj = adj.clone().requires_grad_()
    assert get(grad_adj, mask) is not get(grad_adj, mask)  # inputs that require grad: never cached


def test_encoders_sharing_inputs_see_in_place_writes_to_the_nodes():
    torch.manual_seed(0)
    a, b = GraphEncoder(hidden_sizes=(16, 32)), GraphEncoder(hidden_sizes=(16, 32))
    nodes, adj, mask = _graph(seed=6)
    a(nodes, adj, mask)
    nodes.mul_(2.0)  # the cached masked features and aggregation must not be reused
    assert torch.equal(b(nodes, adj, mask), _reference_forward(b, nodes, adj, mask))
