"""CDQN / CD3QN modules: masking (greedy and e-greedy), dueling identity, DQNLoss updates."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DQNLoss, SoftUpdate

from drs_torchrl.contract import N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules.qnets import (
    ACTION_VALUE_KEY,
    CHOSEN_ACTION_VALUE_KEY,
    GraphQNet,
    make_egreedy_policy,
    make_qvalue_actor,
)

A, N = 2, 7


def _spec(n_agents: int = A) -> Composite:
    return Composite(agents=Composite(action=Categorical(N_ACTIONS, shape=(n_agents,)), shape=(n_agents,)))


def _obs(batch: int, seed: int = 0, legal_p: float = 0.3) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(batch, A, N_ACTIONS, generator=g) < legal_p
    mask[..., 0] |= ~mask.any(-1)  # at least one legal action (the env keeps action 0 for finished AVs)
    node_mask = torch.ones(batch, A, N, dtype=torch.bool)
    node_mask[..., 5:] = False
    return TensorDict(
        {
            "agents": {
                "observation": {
                    "nodes": torch.randn(batch, A, N, NODE_FEATURES, generator=g),
                    "adjacency": (torch.rand(batch, A, N, N, generator=g) > 0.5).float(),
                    "node_mask": node_mask,
                },
                "action_mask": mask,
            }
        },
        [batch],
    )


@pytest.mark.parametrize("dueling", [False, True])
def test_greedy_never_picks_masked_actions(dueling):
    torch.manual_seed(0)
    actor = make_qvalue_actor(_spec(), dueling=dueling)
    td = actor(_obs(512, seed=1, legal_p=0.15))
    action = td.get(Keys.action)
    mask = td.get(Keys.action_mask)
    assert action.shape == (512, A)
    assert mask.gather(-1, action.unsqueeze(-1)).all()
    # the greedy action is the best legal one, and the mask actually changes choices
    net = actor.module[0].module
    obs = [td.get(k) for k in (Keys.nodes, Keys.adjacency, Keys.node_mask)]
    q = net(*obs, mask) if dueling else net(*obs)
    assert torch.equal(action, q.masked_fill(~mask, -torch.inf).argmax(-1))
    assert (q.argmax(-1) != action).float().mean() > 0.3
    torch.testing.assert_close(
        td.get(CHOSEN_ACTION_VALUE_KEY).squeeze(-1), q.gather(-1, action.unsqueeze(-1)).squeeze(-1)
    )


@pytest.mark.parametrize("dueling", [False, True])
def test_egreedy_never_picks_masked_actions(dueling):
    torch.manual_seed(1)
    spec = _spec()
    policy = make_egreedy_policy(make_qvalue_actor(spec, dueling=dueling), spec, eps_init=0.5, eps_end=0.5)
    td = _obs(2048, seed=2, legal_p=0.2)
    mask = td.get(Keys.action_mask)
    with set_exploration_type(ExplorationType.RANDOM):
        out = policy(td.clone())
    action = out.get(Keys.action)
    assert mask.gather(-1, action.unsqueeze(-1)).all()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy_action = policy(td.clone()).get(Keys.action)
    assert mask.gather(-1, greedy_action.unsqueeze(-1)).all()
    explored = (action != greedy_action).float().mean()
    assert 0.2 < explored < 0.5  # about eps * (1 - 1/n_legal) of the choices were random
    # the spec passed in is not mutated by the exploration module
    assert spec["agents", "action"].mask is None


def test_egreedy_anneals():
    spec = _spec()
    policy = make_egreedy_policy(make_qvalue_actor(spec), spec, eps_init=1.0, eps_end=0.1, annealing_num_steps=10)
    policy[-1].step(10)
    assert float(policy[-1].eps) == pytest.approx(0.1, abs=1e-5)


def test_dueling_identity_over_legal_actions():
    torch.manual_seed(2)
    net = GraphQNet(dueling=True)
    td = _obs(256, seed=3, legal_p=0.4)
    obs = [td.get(k) for k in (Keys.nodes, Keys.adjacency, Keys.node_mask)]
    mask = td.get(Keys.action_mask)
    q = net(*obs, mask)
    v, adv = net.dueling_streams(*obs)
    m = mask.float()
    legal_mean_adv = (adv * m).sum(-1, keepdim=True) / m.sum(-1, keepdim=True)
    torch.testing.assert_close(q, v + adv - legal_mean_adv)
    # the legal mean of Q equals V, and the ranking of legal actions is the advantage's
    torch.testing.assert_close(((q * m).sum(-1, keepdim=True) / m.sum(-1, keepdim=True)), v)
    assert torch.equal(q.masked_fill(~mask, -torch.inf).argmax(-1), adv.masked_fill(~mask, -torch.inf).argmax(-1))
    # without a mask: plain mean over all actions
    torch.testing.assert_close(net(*obs), v + adv - adv.mean(-1, keepdim=True))
    with pytest.raises(ValueError, match="action_mask"):
        net(*obs, mask[..., :5])


def test_plain_net_has_no_dueling_streams():
    net = GraphQNet()
    with pytest.raises(RuntimeError, match="dueling"):
        net.dueling_streams(torch.zeros(1, 3, NODE_FEATURES), torch.zeros(1, 3, 3), torch.ones(1, 3, dtype=torch.bool))


def test_bad_action_spec_is_rejected():
    with pytest.raises(ValueError, match="Categorical with 23"):
        make_qvalue_actor(Composite(agents=Composite(action=Categorical(5, shape=(2,)), shape=(2,))))
    with pytest.raises(KeyError, match="full_action_spec"):
        make_qvalue_actor(Composite(other=Categorical(23)))


def make_dqn_loss(actor, double: bool) -> DQNLoss:
    loss = DQNLoss(actor, double_dqn=double, delay_value=True, action_space="categorical")
    loss.set_keys(
        action=Keys.action,
        action_value=ACTION_VALUE_KEY,
        value=CHOSEN_ACTION_VALUE_KEY,
        reward=Keys.reward,
        done=Keys.done,
        terminated=Keys.terminated,
        priority=("agents", "td_error"),
    )
    loss.loss_mask_key = Keys.mask
    loss.make_value_estimator(gamma=0.9)
    return loss


def _transitions(batch: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = _obs(batch, seed=seed)
    nxt = _obs(batch, seed=seed + 100)
    mask = td.get(Keys.action_mask)
    action = torch.multinomial(mask.reshape(-1, N_ACTIONS).float(), 1, generator=g).reshape(batch, A)
    td.set(Keys.action, action)
    alive = torch.rand(batch, A, generator=g) > 0.2
    td.set(Keys.mask, alive)
    done = (torch.rand(batch, A, 1, generator=g) > 0.9) | ~alive.unsqueeze(-1)
    nxt.set(Keys.reward, torch.randn(batch, A, 1, generator=g))
    nxt.set(Keys.done, done)
    nxt.set(Keys.terminated, done)
    td.set("next", nxt)
    return td


@pytest.mark.parametrize("dueling,double", [(False, False), (True, True)])
def test_dqn_loss_update_step_synthetic(dueling, double):
    torch.manual_seed(3)
    actor = make_qvalue_actor(_spec(), dueling=dueling)
    loss = make_dqn_loss(actor, double)
    updater = SoftUpdate(loss, eps=0.5)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    batch = _transitions(64)
    batch["priority_weight"] = torch.rand(64)
    before = [p.detach().clone() for p in loss.value_network_params.values(True, True)]
    out = loss(batch)
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    opt.step()
    updater.step()
    after = list(loss.value_network_params.values(True, True))
    assert any(not torch.equal(b, a) for b, a in zip(before, after))
    assert batch.get(("agents", "td_error")).shape == (64, A, 1)


def test_dqn_loss_step_on_env_batch():
    from torchrl.envs import TransformedEnv

    from drs_torchrl.data import make_risk_replay_buffer
    from drs_torchrl.envs import make_env
    from drs_torchrl.transforms import DCZRiskAnnotator

    env = TransformedEnv(make_env("lveb", n_av=2, seed=0), DCZRiskAnnotator())
    try:
        torch.manual_seed(0)
        actor = make_qvalue_actor(env.full_action_spec, dueling=True)
        policy = make_egreedy_policy(actor, env.full_action_spec, eps_init=0.5, eps_end=0.5)
        with set_exploration_type(ExplorationType.RANDOM):
            rollout = env.rollout(30, policy, break_when_any_done=False)
    finally:
        env.close()
    taken = rollout.get(Keys.action)
    assert rollout.get(Keys.action_mask).gather(-1, taken.unsqueeze(-1)).all()
    rb = make_risk_replay_buffer(100, batch_size=16, generator=torch.Generator().manual_seed(0))
    index = rb.extend(rollout)
    risk, alive = rollout.get(Keys.risk)[..., 0], rollout.get(Keys.mask)
    expected = torch.where(alive, risk, 0.0).amax(-1).clamp_min(rb.sampler.floor)
    torch.testing.assert_close(rb.sampler.priorities(index), expected)
    batch = rb.sample()
    loss = make_dqn_loss(actor, double=True)
    updater = SoftUpdate(loss, eps=0.9)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    out = loss(batch)
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    grads = [p.grad for p in loss.value_network_params.values(True, True) if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    opt.step()
    updater.step()
