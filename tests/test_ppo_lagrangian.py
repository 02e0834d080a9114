"""PPO-Lagrangian: safety cost, Lagrangian advantage, IS weights, and the multiplier's dual ascent."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from drs_torchrl.contract import NODE_FEATURES, Keys
from drs_torchrl.data import RiskRolloutMinibatcher
from drs_torchrl.modules import make_task_actor, make_value_module
from drs_torchrl.objectives.ppo_lagrangian import COST_KEY, PPOLagrangianLoss

T, A, N = 12, 2, 5


def _obs(g: torch.Generator) -> dict:
    mask = torch.rand(T, A, 23, generator=g) > 0.3
    mask[..., 0] = True
    return {
        "observation": {
            "nodes": torch.randn(T, A, N, NODE_FEATURES, generator=g),
            "adjacency": torch.ones(T, A, N, N),
            "node_mask": torch.ones(T, A, N, dtype=torch.bool),
        },
        "action_mask": mask,
        "mask": torch.ones(T, A, dtype=torch.bool),
        "ttc": torch.full((T, A, 1), float("inf")),
    }


def _rollout(seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    nxt = _obs(g)
    nxt.update(
        {
            "reward": torch.randn(T, A, 1, generator=g),
            "done": torch.zeros(T, A, 1, dtype=torch.bool),
            "terminated": torch.zeros(T, A, 1, dtype=torch.bool),
            "info": {"collided": torch.zeros(T, A, dtype=torch.bool)},
        }
    )
    td = TensorDict({"agents": _obs(g), "next": {"agents": nxt}}, [T])
    td["agents", "mask"][8:, 1] = False  # AV 1 is gone after step 7
    td["next", "agents", "mask"][7:, 1] = False
    td["next", "agents", "done"][7:, 1] = True
    td["next", "agents", "terminated"][7:, 1] = True
    td["next", "agents", "info", "collided"][7:, 1] = True  # it crashed at step 7 (and stays "collided")
    td["next", "agents", "ttc"][3, 0] = 0.8  # a close call of AV 0
    return td


def _loss(**kw) -> PPOLagrangianLoss:
    torch.manual_seed(0)
    kw.setdefault("cost_limit", 0.05)
    return PPOLagrangianLoss(make_task_actor(), make_value_module(), **kw)


def _prepared(loss: PPOLagrangianLoss, seed: int = 0) -> TensorDict:
    td = _rollout(seed)
    with torch.no_grad():
        loss.actor_network(td)
    return loss.compute_advantages(td)


def test_cost_is_collision_plus_low_ttc_and_mean_excludes_finished_agents():
    loss = _loss(ttc_threshold=1.5, ttc_cost_weight=0.5)
    td = _rollout()
    cost = loss.compute_cost(td)
    assert cost.shape == (T, A, 1)
    expected = torch.zeros(T, A, 1)
    expected[7:, 1] = 1.0
    expected[3, 0] = 0.5
    torch.testing.assert_close(cost, expected)
    torch.testing.assert_close(td.get(("next", *COST_KEY)), expected)
    # alive agent-steps: 12 of AV 0 + 8 of AV 1 (t = 0..7); costs there: 0.5 + 1.0
    torch.testing.assert_close(loss.mean_cost(td), torch.tensor(1.5 / 20))
    collision_only = _loss(ttc_threshold=None).compute_cost(_rollout())
    assert collision_only.sum() == 5.0


def test_missing_ttc_or_collision_raise_clear_errors():
    td = _rollout()
    del td["next", "agents", "ttc"]
    with pytest.raises(KeyError, match="ttc_threshold=None"):
        _loss().compute_cost(td)
    td = _rollout()
    del td["next", "agents", "info"]
    with pytest.raises(KeyError, match="collision flag"):
        _loss().compute_cost(td)
    with pytest.raises(RuntimeError, match="compute_advantages"):
        _loss()(_rollout())
    with pytest.raises(ValueError, match="cost_limit"):
        _loss(cost_limit=-1.0)


def test_multiplier_rises_above_limit_and_falls_to_zero_below():
    loss = _loss(cost_limit=0.1, lagrange_lr=0.5)
    assert float(loss.lagrange_multiplier) == 0.0
    values = []
    for _ in range(4):
        values.append(float(loss.update_multiplier(0.3)))  # cost above the limit
    assert all(b > a for a, b in zip([0.0, *values], values))
    assert values[-1] == pytest.approx(4 * 0.5 * 0.2)
    falling = []
    for _ in range(10):
        falling.append(float(loss.update_multiplier(0.0)))  # below the limit
    assert falling[0] < values[-1]
    assert all(b <= a for a, b in zip(falling, falling[1:]))
    assert min(falling) == 0.0 and all(v >= 0.0 for v in falling)
    # from a rollout: its masked mean cost (0.075) is above a 0.05 limit
    loss2 = _loss(cost_limit=0.05, lagrange_lr=1.0)
    assert float(loss2.update_multiplier(_rollout())) == pytest.approx(0.025)
    capped = _loss(cost_limit=0.0, lagrange_lr=10.0, lagrange_max=2.0)
    assert float(capped.update_multiplier(1.0)) == 2.0
    # the multiplier is a buffer: saved with the loss, never touched by the optimiser
    assert "lagrange_multiplier" in capped.state_dict()
    assert all(p is not capped.lagrange_multiplier for p in capped.parameters())


@pytest.mark.parametrize("lam", [0.0, 3.0])
def test_objective_uses_lagrangian_advantage_and_is_weights(lam):
    loss = _loss(lagrange_init=lam, entropy_coeff=0.0)
    td = _prepared(loss)
    w = torch.rand(T, generator=torch.Generator().manual_seed(1)) + 0.1
    td["priority_weight"] = w
    out = loss(td)
    adv = td.get(("agents", "advantage"))[..., 0]
    cadv = td.get(("agents", "cost_advantage"))[..., 0]
    assert cadv.abs().sum() > 0  # the cost advantage is not trivially zero
    a_l = (adv - lam * cadv) / (1 + lam)
    m = td.get(Keys.mask).float() * w.unsqueeze(-1)
    # the actor is unchanged since collection, so the ratio is 1 and the objective is -E_w[A_L]
    torch.testing.assert_close(out["loss_objective"], -(a_l * m).sum() / m.sum(), rtol=1e-5, atol=1e-6)
    assert float(out["lagrange_multiplier"]) == lam
    assert "loss_entropy" not in out.keys()


def test_update_step_with_risk_minibatches_trains_all_networks():
    loss = _loss()
    td = _prepared(loss)
    loss.update_multiplier(td)
    td.set(Keys.risk, torch.rand(T, A, 1, generator=torch.Generator().manual_seed(2)) * 0.9 + 0.1)
    minibatches = RiskRolloutMinibatcher(4, generator=torch.Generator().manual_seed(0))
    minibatches.set_rollout(td)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    groups = {
        "actor": list(loss.ppo.actor_network_params.values(True, True)),
        "critic": list(loss.ppo.critic_network_params.values(True, True)),
        "cost_critic": list(loss.cost_critic_network.parameters()),
    }
    before = {k: [p.detach().clone() for p in v] for k, v in groups.items()}
    for mb in minibatches:
        out = loss(mb)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        assert torch.isfinite(total)
        opt.zero_grad()
        total.backward()
        opt.step()
    for name, params in groups.items():
        assert any(not torch.equal(b, p) for b, p in zip(before[name], params)), name


def test_update_step_on_env_rollout():
    from torchrl.envs import TransformedEnv

    from drs_torchrl.envs import make_env
    from drs_torchrl.transforms import DCZRiskAnnotator

    loss = _loss(cost_limit=0.01)
    env = TransformedEnv(make_env("lveb", n_av=2, seed=0), DCZRiskAnnotator())
    try:
        with torch.no_grad():
            rollout = env.rollout(40, loss.actor_network, break_when_any_done=False)
    finally:
        env.close()
    loss.compute_advantages(rollout)
    cost = rollout.get(("next", *COST_KEY))
    assert cost.shape == rollout.get(("next", *Keys.reward)).shape and (cost >= 0).all()
    for key in (("agents", "advantage"), ("agents", "cost_advantage"), ("agents", "cost_value_target")):
        assert torch.isfinite(rollout.get(key)).all(), key
    lam = float(loss.update_multiplier(rollout))
    assert lam == pytest.approx(max(0.0, loss.lagrange_lr * (float(loss.mean_cost(rollout)) - 0.01)), abs=1e-6)
    minibatches = RiskRolloutMinibatcher(16, without_replacement=True, generator=torch.Generator().manual_seed(0))
    minibatches.set_rollout(rollout)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    for mb in minibatches:
        out = loss(mb)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        assert torch.isfinite(total)
        opt.zero_grad()
        total.backward()
        opt.step()


def test_set_keys_reroutes_cost_and_advantages():
    loss = _loss()
    loss.set_keys(cost=("agents", "my_cost"), cost_advantage=("agents", "my_cost_adv"))
    td = _prepared(loss)
    assert ("next", "agents", "my_cost") in td.keys(True, True)
    assert ("agents", "my_cost_adv") in td.keys(True, True)
    assert ("agents", "cost_advantage") not in td.keys(True, True)
    assert torch.isfinite(loss(td)["loss_objective"])
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(costs=("agents", "x"))
