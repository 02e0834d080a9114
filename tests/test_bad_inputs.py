"""Bad inputs to the transforms, actors, losses, projection and risk buffers (issue 18): wrong keys, shapes and dtypes.

Each case must raise an error that names the key (or value), what it got, what is expected and the fix; before,
each of them failed deep inside torch/TorchRL (broadcasting, ``'NoneType' has no attribute ...``) or went through
silently. The table "Transforms, modules and losses: wrong keys and shapes" of docs/reliability.md lists them. No
SUMO: hand-built TensorDicts only.
"""

import pytest
import torch
from tensordict import TensorDict

from drs_torchrl.contract import KIN_FEATURES, N_ACTIONS, NODE_FEATURES, Keys, Kin, NodeKind
from drs_torchrl.data import RiskRolloutMinibatcher, make_risk_replay_buffer
from drs_torchrl.modules import make_critics, make_drs_actor, make_task_actor, make_value_module
from drs_torchrl.objectives import DualPPOLoss, ParameterNormProjection, PPOLagrangianLoss, make_cppo_loss
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator, LowTTCActionMask

T, A, N = 6, 2, 4
KIN = r"\('agents', 'observation', 'kinematics'\)"
AMASK = r"\('agents', 'action_mask'\)"
LOGP = r"\('agents', 'action_log_prob'\)"


# ---------------------------------------------------------------------------------------------- helpers
def _kin(width=KIN_FEATURES, agents=A, nodes=3):
    k = torch.zeros(agents, nodes, width)
    if width == KIN_FEATURES:
        k[..., Kin.LENGTH], k[..., Kin.WIDTH], k[..., Kin.SPEED], k[..., Kin.KIND] = 4.5, 1.8, 10.0, NodeKind.AV
        k[:, 1:, Kin.X] = 200.0
    return k


def _obs_td(kin=None, **agents):
    return TensorDict({"agents": {"observation": {"kinematics": _kin() if kin is None else kin}, **agents}}, [])


def _agents(n_actions=N_ACTIONS):
    return {"observation": {"nodes": torch.randn(T, A, N, NODE_FEATURES), "adjacency": torch.ones(T, A, N, N),
                            "node_mask": torch.ones(T, A, N, dtype=torch.bool)},
            "action_mask": torch.ones(T, A, n_actions, dtype=torch.bool), "mask": torch.ones(T, A, dtype=torch.bool),
            "ttc": torch.full((T, A, 1), 10.0), "alpha": torch.full((T, A, 1), 0.3)}


def _rollout():
    nxt = {**_agents(), "reward": torch.randn(T, A, 1), "safety_reward": torch.randn(T, A, 1),
           "done": torch.zeros(T, A, 1, dtype=torch.bool), "terminated": torch.zeros(T, A, 1, dtype=torch.bool),
           "info": {"collided": torch.zeros(T, A, dtype=torch.bool)}}
    return TensorDict({"agents": _agents(), "next": {"agents": nxt}}, [T])


@pytest.fixture(scope="module")
def cppo():
    torch.manual_seed(0)
    return make_cppo_loss(make_task_actor(), make_value_module(), clip_epsilon=0.2, entropy_coeff=0.01,
                          critic_coeff=0.5, loss_critic_type="smooth_l1", normalize_advantage=True, gamma=0.9,
                          lmbda=0.95)


@pytest.fixture(scope="module")
def lagrangian():
    torch.manual_seed(0)
    return PPOLagrangianLoss(make_task_actor(), make_value_module(), cost_limit=0.05)


@pytest.fixture(scope="module")
def drs():
    torch.manual_seed(0)
    actor, (critic, _) = make_drs_actor(), make_critics()
    return actor, critic


def _collected(actor):
    td = _rollout()
    with torch.no_grad():
        return actor(td)


# ---------------------------------------------------------------------------------------------- transforms
def test_alpha_risk_with_a_trailing_dim_other_than_1():
    td = TensorDict({"agents": {"risk": torch.rand(4, 2, 3)}}, [4])
    with pytest.raises(ValueError, match=r"AlphaScheduler: the risk \('agents', 'risk'\) has shape \(4, 2, 3\), "
                                         r"expected \[\.\.\., 1\].*risk\.amax\(-1, keepdim=True\)"):
        AlphaScheduler()(td)


@pytest.mark.parametrize("dtype", [torch.int64, torch.bool])
def test_alpha_risk_that_is_not_a_float(dtype):
    td = TensorDict({"agents": {"risk": torch.ones(4, 2, 1, dtype=dtype)}}, [4])
    with pytest.raises(TypeError, match=rf"the risk \('agents', 'risk'\) has dtype {dtype}, expected a floating-point "
                                        r"dtype.*risk\.float\(\)"):
        AlphaScheduler()(td)


@pytest.mark.parametrize("transform", [DCZRiskAnnotator, LowTTCActionMask], ids=["dcz", "ttc_mask"])
@pytest.mark.parametrize("width", [NODE_FEATURES, 10])
def test_kinematics_of_the_wrong_width(transform, width):
    td = _obs_td(_kin(width), action_mask=torch.ones(A, N_ACTIONS, dtype=torch.bool))
    with pytest.raises(ValueError, match=rf"{transform.__name__}: the raw kinematics {KIN} has shape \(2, 3, {width}\),"
                                         rf" expected \[\.\.\., A, N, {KIN_FEATURES}\].*kinematics_key="):
        transform()(td)


def test_dcz_kinematics_without_the_agent_dim():
    with pytest.raises(ValueError, match=rf"the raw kinematics {KIN} has shape \(3, {KIN_FEATURES}\), expected "
                                         r"\[\.\.\., A, N, 11\].*with the agent dim kept"):
        DCZRiskAnnotator()(_obs_td(_kin()[0]))


def test_dcz_integer_kinematics():
    with pytest.raises(TypeError, match=rf"the raw kinematics {KIN} has dtype torch.int64.*kin\.float\(\)"):
        DCZRiskAnnotator()(_obs_td(_kin().long()))


def test_dcz_node_mask_of_another_node_count():
    td = _obs_td()
    td["agents", "observation", "node_mask"] = torch.ones(A, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match=r"the node mask \('agents', 'observation', 'node_mask'\) has shape \(2, 4\), "
                                         r"expected \(2, 3\), the kinematics' \[\.\.\., A, N\].*node_mask_key="):
        DCZRiskAnnotator()(td)


@pytest.mark.parametrize("transform", [lambda: DCZRiskAnnotator(ttc_mask_threshold=1.2), LowTTCActionMask],
                         ids=["dcz", "ttc_mask"])
def test_action_mask_of_22_actions_into_constraint_e(transform):
    td = _obs_td(action_mask=torch.ones(A, 22, dtype=torch.bool))
    with pytest.raises(ValueError, match=rf"the action mask {AMASK} has shape \(2, 22\), expected \[\.\.\., 23\].*"
                                         r"action_table="):
        transform()(td)


def test_ttc_mask_float_action_mask():
    td = _obs_td(action_mask=torch.ones(A, N_ACTIONS))
    with pytest.raises(TypeError, match=rf"LowTTCActionMask: the action mask {AMASK} has dtype torch.float32, "
                                        r"expected torch.bool.*mask\.bool\(\)"):
        LowTTCActionMask()(td)


def test_ttc_mask_without_kinematics():
    td = TensorDict({"agents": {"action_mask": torch.ones(A, N_ACTIONS, dtype=torch.bool)}}, [])
    with pytest.raises(KeyError, match=rf"LowTTCActionMask needs the raw kinematics {KIN}.*kinematics_key="):
        LowTTCActionMask()(td)


def test_ttc_mask_without_action_mask():
    with pytest.raises(KeyError, match=rf"LowTTCActionMask needs the action mask {AMASK}.*action_mask_key="):
        LowTTCActionMask()(_obs_td())


# ---------------------------------------------------------------------------------------------- actors
@pytest.mark.parametrize("make", [make_task_actor, make_drs_actor], ids=["task", "drs"])
def test_actor_with_an_action_mask_of_22_actions(make):
    td = TensorDict({"agents": _agents(n_actions=22)}, [T])
    with pytest.raises(ValueError, match=rf"the action mask {AMASK} has shape \(6, 2, 22\), expected \[\.\.\., 23\].*"
                                         r"n_actions="):
        make()(td)


def test_drs_actor_without_alpha():
    td = TensorDict({"agents": _agents()}, [T]).exclude(Keys.alpha)
    with pytest.raises(KeyError, match=r"needs the safety weight alpha \('agents', 'alpha'\).*Put AlphaScheduler after "
                                       r"DCZRiskAnnotator"):
        make_drs_actor()(td)


def test_task_actor_without_action_mask_names_the_key_it_was_built_with():
    key = ("agents", "legal")
    td = TensorDict({"agents": _agents()}, [T]).exclude(Keys.action_mask)
    with pytest.raises(KeyError, match=r"needs the action mask \('agents', 'legal'\).*action_mask_key="):
        make_task_actor(action_mask_key=key)(td)


# ---------------------------------------------------------------------------------------------- MaskedClipPPOLoss
def _cppo_batch(loss):
    td = _collected(loss.actor_network)
    with torch.no_grad():
        loss.value_estimator(td)
    return td


def test_cppo_log_prob_with_a_trailing_dim(cppo):
    td = _cppo_batch(cppo)
    td[Keys.action_log_prob] = td[Keys.action_log_prob].unsqueeze(-1)
    with pytest.raises(ValueError, match=rf"MaskedClipPPOLoss: the log-prob of the collected action {LOGP} has shape "
                                         r"\(6, 2, 1\), expected \(6, 2\).*set_keys\(sample_log_prob=\.\.\.\)"):
        cppo(td)


@pytest.mark.parametrize("shape", [(T, A), (T, A, 2)])
def test_cppo_advantage_without_a_trailing_1(cppo, shape):
    td = _cppo_batch(cppo)
    td["advantage"] = torch.randn(shape)
    got = ", ".join(map(str, shape))
    with pytest.raises(ValueError, match=rf"the advantage 'advantage' has shape \({got}\), expected \[\.\.\., 1\].*"
                                         r"set_keys\(advantage=\.\.\.\)"):
        cppo(td)


def test_cppo_minibatch_without_advantage_nor_next(cppo):
    td = _cppo_batch(cppo).exclude("advantage", "next")
    with pytest.raises(KeyError, match=r"MaskedClipPPOLoss needs the advantage 'advantage'.*"
                                       r"loss\.value_estimator\(rollout\)"):
        cppo(td)


def test_cppo_without_log_prob(cppo):
    td = _cppo_batch(cppo).exclude(Keys.action_log_prob)
    with pytest.raises(KeyError, match=rf"needs the log-prob of the collected action {LOGP}.*return_log_prob=True"):
        cppo(td)


def test_cppo_agent_mask_of_the_wrong_shape(cppo):
    td = _cppo_batch(cppo)
    td[Keys.mask] = torch.ones(T, A, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match=r"the agent mask \('agents', 'mask'\) has shape \(6, 2, 3\), expected "
                                         r"\(6, 2\).*loss_mask_key"):
        cppo(td)


# ---------------------------------------------------------------------------------------------- PPOLagrangianLoss
def test_lagrangian_without_next(lagrangian):
    td = _collected(lagrangian.actor_network).exclude("next")
    with pytest.raises(KeyError, match=r"PPOLagrangianLoss\.compute_advantages needs the sub-tensordict 'next'.*"
                                       r"whole rollout"):
        lagrangian.compute_advantages(td)


@pytest.mark.parametrize("what", ["reward", "done", "terminated"])
def test_cppo_update_gae_without_reward_or_done(cppo, what):
    """The recipes' CPPO update runs the loss's value estimator on the rollout; before: TorchRL's GAE failed with
    "'NoneType' object has no attribute 'device'"."""
    from drs_torchrl.training.updates import PPOUpdate

    update = PPOUpdate({"collector": {"frames_per_batch": T}, "optim": {"minibatch_size": T}}, cppo,
                       torch.optim.Adam(cppo.parameters()))
    td = _collected(cppo.actor_network)
    del td["next", "agents", what]
    with pytest.raises(KeyError, match=rf"value_estimator needs the {what} \('next', 'agents', '{what}'\) in the "
                                       rf"rollout.*loss\.set_keys\({what}=\.\.\.\)"):
        update.advantages(td)


@pytest.mark.parametrize("what", ["reward", "done"])
def test_lagrangian_without_reward_or_done(lagrangian, what):
    td = _collected(lagrangian.actor_network)
    del td["next", "agents", what]
    with pytest.raises(KeyError, match=rf"needs the {what} \('next', 'agents', '{what}'\) in the rollout.*"
                                       rf"loss\.set_keys\({what}=\.\.\.\)"):
        lagrangian.compute_advantages(td)


@pytest.mark.parametrize("shape", [(T, A, 2), (T,)])
def test_lagrangian_collision_flag_of_the_wrong_shape(lagrangian, shape):
    td = _collected(lagrangian.actor_network)
    td["next", "agents", "info", "collided"] = torch.zeros(shape, dtype=torch.bool)
    with pytest.raises(ValueError, match=r"the collision flag \('next', 'agents', 'info', 'collided'\) has shape .*"
                                         r"expected \(6, 2\) or \(6, 2, 1\).*set_keys\(collided=\.\.\.\)"):
        lagrangian.compute_advantages(td)


def test_lagrangian_ttc_of_the_wrong_shape(lagrangian):
    td = _collected(lagrangian.actor_network)
    td["next", "agents", "ttc"] = torch.full((T, A, 3), 10.0)
    with pytest.raises(ValueError, match=r"the TTC \('next', 'agents', 'ttc'\) has shape \(6, 2, 3\), expected "
                                         r"\(6, 2, 1\).*ttc_threshold=None"):
        lagrangian.compute_advantages(td)


@pytest.mark.parametrize("name,shape", [("cost_advantage", (T, A, 2)), ("cost_value_target", (T, A))])
def test_lagrangian_cost_advantage_or_target_of_the_wrong_shape(lagrangian, name, shape):
    td = lagrangian.compute_advantages(_collected(lagrangian.actor_network))
    td["agents", name] = torch.zeros(shape)
    with pytest.raises(ValueError, match=rf"PPOLagrangianLoss: the {name} \('agents', '{name}'\) has shape .*"
                                         rf"expected \(6, 2, 1\).*compute_advantages"):
        lagrangian(td)


# ---------------------------------------------------------------------------------------------- DualPPOLoss
@pytest.mark.parametrize("ratio_mode", ["paper", "paper_is", "hybrid"])
def test_dual_ppo_log_prob_with_a_trailing_dim(drs, ratio_mode):
    actor, critic = drs
    td = _collected(actor)
    td[Keys.action_log_prob] = td[Keys.action_log_prob].unsqueeze(-1)
    with pytest.raises(ValueError, match=rf"DualPPOLoss: the sample_log_prob {LOGP} has shape \(6, 2, 1\), expected "
                                         r"\(6, 2\).*set_keys\(sample_log_prob=\.\.\.\)"):
        DualPPOLoss(actor, critic, ratio_mode=ratio_mode)(td)


@pytest.mark.parametrize("name", ["action_mask", "logits_task"])
def test_dual_ppo_action_mask_or_logits_of_22_actions(drs, name):
    actor, critic = drs
    td = _collected(actor)
    td["agents", name] = td["agents", name][..., :22].clone()
    with pytest.raises(ValueError, match=rf"DualPPOLoss: the {name} \('agents', '{name}'\) has shape \(6, 2, 22\), "
                                         rf"expected \(6, 2, 23\).*set_keys\({name}=\.\.\.\)"):
        DualPPOLoss(actor, critic)(td)


# ---------------------------------------------------------------------------------------------- projection
@pytest.mark.parametrize("kw", [{"max_norm": float("inf")}, {"ratio": float("inf")}, {"max_norm": "12"}],
                         ids=["max_norm_inf", "ratio_inf", "max_norm_str"])
def test_projection_bounds_must_be_finite_numbers(kw):
    name, value = next(iter(kw.items()))
    with pytest.raises(ValueError, match=rf"{name} \((C|rho)\) must be a finite number > 0, got {value!r}; .*e\.g\."):
        ParameterNormProjection(torch.nn.Linear(2, 2), torch.nn.Linear(2, 2), **kw)


def test_projection_names_the_model_without_parameters():
    with pytest.raises(ValueError, match=r"got a safety_model without parameters \(ReLU\): pass the safety model's "
                                         r"network itself"):
        ParameterNormProjection(torch.nn.Linear(2, 2), torch.nn.ReLU())


def test_projection_refuses_integer_tensors():
    with pytest.raises(TypeError, match=r"the task_model holds 1 entries that are not floating-point tensors \(first: "
                                        r"torch\.int64\)"):
        ParameterNormProjection([torch.ones(3, dtype=torch.long)], torch.nn.Linear(2, 2))


# ---------------------------------------------------------------------------------------------- risk buffers
@pytest.mark.parametrize("mask_key", [Keys.mask, None], ids=["with_mask", "mask_key_none"])
def test_buffer_risk_with_three_values_per_agent(mask_key):
    rb = make_risk_replay_buffer(100, batch_size=4, mask_key=mask_key)
    data = TensorDict({"agents": {"risk": torch.rand(10, A, 3), "mask": torch.ones(10, A, dtype=torch.bool)}}, [10])
    with pytest.raises(ValueError, match=r"RiskReplayBuffer: the risk \('agents', 'risk'\) has shape \(10, 2, 3\), "
                                         r"expected \(10, 'A', 1\) or \(10, 'A'\).*risk_key="):
        rb.extend(data)


def test_minibatcher_rollout_without_risk():
    rollout = TensorDict({"agents": {"mask": torch.ones(2, 5, A, dtype=torch.bool)}}, [2, 5])
    with pytest.raises(KeyError, match=r"RiskRolloutMinibatcher\.set_rollout needs the risk \('agents', 'risk'\) in "
                                       r"the rollout.*DCZRiskAnnotator"):
        RiskRolloutMinibatcher(4).set_rollout(rollout)


def test_minibatcher_risk_with_three_values_per_agent():
    rollout = TensorDict({"agents": {"risk": torch.rand(2, 5, A, 3), "mask": torch.ones(2, 5, A, dtype=torch.bool)}},
                         [2, 5])
    with pytest.raises(ValueError, match=r"the risk \('agents', 'risk'\) has shape \(10, 2, 3\)"):
        RiskRolloutMinibatcher(4).set_rollout(rollout)


def test_projection_refuses_a_bare_tensor_as_a_model():
    """Before: the tensor was iterated row by row and each row projected as if it were a parameter, silently."""
    w = torch.nn.Parameter(torch.randn(4, 3))
    with pytest.raises(TypeError, match=r"single tensor of shape \(4, 3\) as the task_model: pass the network"):
        ParameterNormProjection(w, torch.nn.Linear(2, 2), max_norm=1.0, ratio=0.27)
    ParameterNormProjection([w], torch.nn.Linear(2, 2), max_norm=1.0, ratio=0.27)  # a list of it is fine


def test_buffer_risk_of_another_agent_count_than_the_mask():
    """Before: TorchRL's "Failed to update priority" (the mismatch only in its cause)."""
    rb = make_risk_replay_buffer(10)
    data = TensorDict({"agents": {"risk": torch.rand(4, 3, 1), "mask": torch.ones(4, 2, dtype=torch.bool)}}, [4])
    with pytest.raises(ValueError, match=r"has shape \(4, 3, 1\), expected 2 agents, those of the agent mask "
                                         r"\('agents', 'mask'\) of shape \(4, 2\)"):
        rb.extend(data)

