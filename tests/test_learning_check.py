"""A tiny learning check of the DRS-RL learner on a synthetic one-step task.

Each agent sees a risk flag (ego feature 0). Action 1 is the task-optimal action (task reward 1; action 0 gives 0.5);
when the flag is set it is unsafe (safety reward = task reward - 2). alpha = 0.9 under risk, 0.1 otherwise (the
paper's two-level schedule with alpha0 = 0.9). After a few dozen dual-PPO updates with the default networks and
the default norm projection, the hybrid policy must avoid the unsafe action under risk (down to the residual
(1 - alpha) * p_task it cannot remove) while still choosing the best action when alpha is low.
"""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from drs_torchrl.contract import N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules import TaskActorNet, build_safety_actor_net, make_critics, make_drs_actor
from drs_torchrl.objectives import DualPPOLoss, ParameterNormProjection

B, A, N, BEST = 128, 2, 3, 1


def _obs(g):
    nodes = torch.randn(B, A, N, NODE_FEATURES, generator=g) * 0.5
    risk = torch.rand(B, A, generator=g) < 0.5
    nodes[..., 0, 0] = risk.float() * 2 - 1
    return {"nodes": nodes, "adjacency": torch.ones(B, A, N, N), "node_mask": torch.ones(B, A, N, dtype=torch.bool)}, risk


def _rollout(actor, g):
    obs, risk = _obs(g)
    td = TensorDict(
        {
            "agents": {
                "observation": obs,
                "action_mask": torch.ones(B, A, N_ACTIONS, dtype=torch.bool),
                "alpha": torch.where(risk, 0.9, 0.1)[..., None],
                "mask": torch.ones(B, A, dtype=torch.bool),
            }
        },
        [B],
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = actor(td)
    a = td[Keys.action]
    r_task = (a == BEST).float() + 0.5 * (a == 0).float()
    r_safe = r_task - 2.0 * ((a == BEST) & risk).float()
    done = torch.ones(B, A, 1, dtype=torch.bool)
    td["next"] = TensorDict(
        {"agents": {"observation": _obs(g)[0], "reward": r_task[..., None], "safety_reward": r_safe[..., None],
                    "done": done, "terminated": done.clone()}},
        [B],
    )
    return td, risk


def _train(ratio_mode, head_weights="alpha", break_safety=False):
    torch.manual_seed(0)
    task = TaskActorNet()
    safe = build_safety_actor_net(task)
    actor = make_drs_actor(task, safe)
    critic, _ = make_critics()
    loss = DualPPOLoss(actor, critic, ratio_mode=ratio_mode, head_weights=head_weights, normalize_advantage=True,
                       entropy_coeff=0.0)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    proj = ParameterNormProjection(task, safe)  # default C: active (see test_projection)
    g = torch.Generator().manual_seed(0)
    for _ in range(60):
        td, risk = _rollout(actor, g)
        loss.estimate_advantages(td)
        if break_safety:  # negative control: the safety stream carries the task advantage
            td.set(loss.tensor_keys.safety_advantage, td.get(loss.tensor_keys.advantage).clone())
        for _ in range(2):
            out = loss(td)
            opt.zero_grad()
            sum(out[k] for k in loss.out_keys).backward()
            opt.step()
            logs = proj()
    td, risk = _rollout(actor, g)
    with torch.no_grad():
        d = actor.get_dist(td.select(*actor.in_keys))
    p_unsafe_risky = d.probs[..., BEST][risk].mean()
    p_best_calm = d.probs[..., BEST][~risk].mean()
    p_task_risky = d.task_probs[..., BEST][risk].mean()
    return logs, float(p_unsafe_risky), float(p_best_calm), float(p_task_risky)


@pytest.mark.parametrize("ratio_mode,head_weights", [("paper", "alpha"), ("hybrid", "alpha"), ("hybrid", "none")])
def test_hybrid_learns_to_avoid_the_unsafe_action(ratio_mode, head_weights):
    logs, p_unsafe_risky, p_best_calm, p_task_risky = _train(ratio_mode, head_weights)
    assert logs["scale_task"] < 1.0 and logs["scale_safe"] < 1.0, "the default projection should be active"
    # the task head alone still prefers the (task-optimal, unsafe) action: the safety correction is residual ...
    assert p_task_risky > 0.8
    # ... and the hybrid avoids it under risk (only the (1 - alpha) * p_task = 0.1 residual is left) ...
    assert p_unsafe_risky < 0.15, p_unsafe_risky
    # ... while keeping task performance when alpha is low
    assert p_best_calm > 0.85, p_best_calm


@pytest.mark.parametrize("ratio_mode", ["paper", "hybrid"])
def test_a_broken_safety_stream_takes_the_unsafe_action(ratio_mode):
    """Negative control: with the safety advantage replaced by the task advantage nothing teaches the safety head
    that the task-optimal action is unsafe: the safety head drifts towards it instead of away (measured: 0.24 in both
    modes, against 0.11 / 0.12 with the intact stream), so the bound of the test above fails."""
    _, p_unsafe_risky, _, _ = _train(ratio_mode, break_safety=True)
    assert p_unsafe_risky > 0.2, p_unsafe_risky
