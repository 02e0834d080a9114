"""Hybrid distribution, actor/critic networks and the actor factories."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType
from torchrl.envs.utils import ExplorationType, set_exploration_type

from drs_torchrl.contract import N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules import (
    HybridMaskedCategorical,
    SafetyActorNet,
    TaskActorNet,
    build_safety_actor_net,
    count_parameters,
    make_critics,
    make_drs_actor,
    make_task_actor,
)


def _random_mask(shape, gen, p=0.5):
    mask = torch.rand(*shape, generator=gen) < p
    mask[..., 0] = True  # hold is always legal
    return mask


def _obs_td(batch=6, agents=2, nodes=7, alpha=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    node_mask = torch.ones(batch, agents, nodes, dtype=torch.bool)
    node_mask[..., 5:] = False
    td = TensorDict(
        {
            "agents": {
                "observation": {
                    "nodes": torch.randn(batch, agents, nodes, NODE_FEATURES, generator=g) * node_mask[..., None],
                    "adjacency": (torch.rand(batch, agents, nodes, nodes, generator=g) < 0.5).float(),
                    "node_mask": node_mask,
                },
                "action_mask": _random_mask((batch, agents, N_ACTIONS), g),
                "alpha": torch.rand(batch, agents, 1, generator=g) if alpha is None else torch.full((batch, agents, 1), float(alpha)),
            }
        },
        [batch],
    )
    return td


@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_hybrid_endpoints_are_the_heads(alpha):
    g = torch.Generator().manual_seed(1)
    lt, ls = torch.randn(5, 23, generator=g), torch.randn(5, 23, generator=g)
    mask = _random_mask((5, 23), g)
    d = HybridMaskedCategorical(lt, ls, torch.full((5, 1), alpha), mask)
    head = lt if alpha == 0.0 else ls
    ref = torch.softmax(head.masked_fill(~mask, -float("inf")), -1)
    torch.testing.assert_close(d.probs, ref, atol=1e-6, rtol=0)


def test_hybrid_log_prob_is_log_of_mixture_and_masked_never_sampled():
    g = torch.Generator().manual_seed(2)
    lt, ls = torch.randn(64, 23, generator=g) * 3, torch.randn(64, 23, generator=g) * 3
    mask = _random_mask((64, 23), g)
    alpha = torch.rand(64, 1, generator=g)
    d = HybridMaskedCategorical(lt, ls, alpha, mask)
    pt = torch.softmax(lt.masked_fill(~mask, -float("inf")), -1)
    ps = torch.softmax(ls.masked_fill(~mask, -float("inf")), -1)
    a = d.sample((200,))
    assert mask.gather(-1, a.T).all(), "an illegal action was sampled"
    ref = torch.log((1 - alpha) * pt + alpha * ps).gather(-1, a.T).T
    torch.testing.assert_close(d.log_prob(a), ref, atol=1e-5, rtol=1e-5)
    assert torch.all(d.probs[~mask] == 0)
    torch.testing.assert_close(d.probs.sum(-1), torch.ones(64))
    # per-head helpers agree with the heads
    torch.testing.assert_close(d.task_log_prob(a[0]).exp(), pt.gather(-1, a[0, :, None]).squeeze(-1))
    torch.testing.assert_close(d.safe_log_prob(a[0]).exp(), ps.gather(-1, a[0, :, None]).squeeze(-1))
    assert torch.equal(d.deterministic_sample, d.probs.argmax(-1))
    assert mask.gather(-1, d.mode[:, None]).all()


def test_hybrid_gradients_finite_with_masks_and_extreme_logits():
    g = torch.Generator().manual_seed(3)
    lt = (torch.randn(32, 23, generator=g) * 50).requires_grad_()
    ls = (torch.randn(32, 23, generator=g) * 50).requires_grad_()
    mask = _random_mask((32, 23), g, p=0.3)
    mask[0] = False  # a finished agent: all-False mask row
    alpha = torch.rand(32, 1, generator=g)
    d = HybridMaskedCategorical(lt, ls, alpha, mask)
    a = torch.where(mask.any(-1), d.sample(), torch.zeros(32, dtype=torch.long))
    loss = d.log_prob(a).sum() + d.entropy().sum() + d.task_entropy().sum() + d.safe_entropy().sum()
    loss.backward()
    assert torch.isfinite(loss)
    assert torch.isfinite(lt.grad).all() and torch.isfinite(ls.grad).all()
    assert lt.grad.abs().sum() > 0 and ls.grad.abs().sum() > 0
    torch.testing.assert_close(d.probs[0], torch.full((23,), 1 / 23))


def test_hybrid_bad_inputs():
    with pytest.raises(ValueError, match="must match"):
        HybridMaskedCategorical(torch.zeros(2, 23), torch.zeros(2, 22), 0.5)
    with pytest.raises(TypeError, match="bool"):
        HybridMaskedCategorical(torch.zeros(2, 23), torch.zeros(2, 23), 0.5, mask=torch.ones(2, 23))
    with pytest.raises(ValueError, match="alpha"):
        HybridMaskedCategorical(torch.zeros(2, 23), torch.zeros(2, 23), torch.ones(2, 3))


def test_safety_actor_parameter_ratio_at_default_sizes():
    task = TaskActorNet()
    safe = build_safety_actor_net(task)
    ratio = count_parameters(safe) / count_parameters(task)
    assert 0.25 <= ratio <= 0.29, ratio
    for r in (0.1, 0.5):
        got = count_parameters(build_safety_actor_net(task, r)) / count_parameters(task)
        assert abs(got - r) < 0.02, (r, got)
    with pytest.raises(ValueError, match="ratio"):
        build_safety_actor_net(task, 0.0)


def test_safety_actor_uses_detached_task_probs():
    task, safe = TaskActorNet(), SafetyActorNet(width=16)
    td = _obs_td()
    obs = td["agents", "observation"]
    lt = task(obs["nodes"], obs["adjacency"], obs["node_mask"])
    ls = safe(obs["nodes"], obs["adjacency"], obs["node_mask"], lt, td["agents", "action_mask"])
    ls.sum().backward()
    assert all(p.grad is None for p in task.parameters()), "safety output must not train the task actor"
    # the task output does influence the safety logits (as an input)
    lt2 = lt.detach() + torch.randn_like(lt)
    ls2 = safe(obs["nodes"], obs["adjacency"], obs["node_mask"], lt2, td["agents", "action_mask"])
    assert not torch.allclose(ls, ls2)


def test_drs_actor_keys_shapes_and_log_prob():
    actor = make_drs_actor()
    with set_exploration_type(ExplorationType.RANDOM):
        td = actor(_obs_td(batch=64))
    a = td[Keys.action]
    assert a.shape == (64, 2) and a.dtype == torch.int64
    assert td[Keys.action_mask].gather(-1, a[..., None]).all()
    for k in (Keys.logits_task, Keys.logits_safe):
        assert td[k].shape == (64, 2, N_ACTIONS)
    d = HybridMaskedCategorical(td[Keys.logits_task], td[Keys.logits_safe], td[Keys.alpha], td[Keys.action_mask])
    torch.testing.assert_close(td[Keys.action_log_prob], d.log_prob(a))
    assert not torch.equal(a, d.probs.argmax(-1)), "RANDOM exploration must sample"
    # deterministic mode (also the default outside any exploration context) takes the hybrid arg-max
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td2 = actor(td.clone())
    assert torch.equal(td2[Keys.action], d.probs.argmax(-1))
    assert torch.equal(actor(td.clone())[Keys.action], d.probs.argmax(-1))


def test_drs_actor_alpha_zero_matches_task_actor():
    task = TaskActorNet()
    drs, cppo = make_drs_actor(task), make_task_actor(task)
    td = _obs_td(alpha=0.0)
    td_d = drs(td.clone())
    td_c = cppo.get_dist(td.clone())
    torch.testing.assert_close(td_c.log_prob(td_d[Keys.action]), td_d[Keys.action_log_prob], atol=1e-6, rtol=0)


def test_critics_shapes_and_shared_trunk():
    critic, none = make_critics()
    assert none is None
    td = critic(_obs_td())
    assert td[Keys.state_value].shape == (6, 2, 1) and td[Keys.safety_state_value].shape == (6, 2, 1)
    c1, c2 = make_critics(shared_trunk=False)
    td = c2(c1(_obs_td()))
    assert td[Keys.state_value].shape == td[Keys.safety_state_value].shape == (6, 2, 1)


def test_a_risk_reading_safety_head_conditions_on_the_risk_and_the_actor_feeds_it():
    # model.safety_reads_risk (issue 31): the safety head's MLP also reads ("agents", "risk")
    from tensordict import TensorDict

    from drs_torchrl.contract import Keys
    from drs_torchrl.modules import TaskActorNet, build_safety_actor_net, count_parameters, make_drs_actor

    torch.manual_seed(0)
    task = TaskActorNet()
    safe = build_safety_actor_net(task, risk_input=True)
    assert safe.risk_input and 0.25 <= count_parameters(safe) / count_parameters(task) <= 0.29
    actor = make_drs_actor(task, safe)
    assert Keys.risk in actor.in_keys
    T, A, N = 3, 2, 5
    td = TensorDict({"agents": {
        "observation": {"nodes": torch.randn(T, A, N, 24), "adjacency": torch.ones(T, A, N, N),
                        "node_mask": torch.ones(T, A, N, dtype=torch.bool)},
        "action_mask": torch.ones(T, A, 23, dtype=torch.bool), "alpha": torch.full((T, A, 1), 0.8)}}, [T])
    low, high = td.clone(), td.clone()
    low[Keys.risk], high[Keys.risk] = torch.full((T, A, 1), 0.1), torch.full((T, A, 1), 1.0)
    out_low, out_high = actor(low), actor(high)
    torch.testing.assert_close(out_low[Keys.logits_task], out_high[Keys.logits_task])  # the task head: blind to it
    assert not torch.allclose(out_low[Keys.logits_safe], out_high[Keys.logits_safe])
    with pytest.raises(ValueError, match="reads the DCZ risk"):
        actor(td.clone())  # no risk in the data: named
    with pytest.raises(ValueError, match="reads the DCZ risk"):
        safe(td[Keys.nodes], td[Keys.adjacency], td[Keys.node_mask], torch.randn(T, A, 23), td[Keys.action_mask])
    assert Keys.risk not in make_drs_actor(task, build_safety_actor_net(task)).in_keys  # the default: as the paper
