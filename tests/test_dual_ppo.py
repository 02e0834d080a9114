"""DualPPOLoss against TorchRL's ClipPPOLoss, IS weights, masks, gradient routing, ratio modes, GAE streams."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import MaskedCategorical, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from drs_torchrl.contract import N_ACTIONS, NODE_FEATURES, Keys
from drs_torchrl.modules import (
    HybridMaskedCategorical,
    SafetyActorNet,
    TaskActorNet,
    make_critics,
    make_drs_actor,
    make_task_actor,
    make_value_module,
)
from drs_torchrl.objectives import DualPPOLoss

ADV, SADV = ("agents", "advantage"), ("agents", "safety_advantage")
VT, SVT = ("agents", "value_target"), ("agents", "safety_value_target")


def _obs(T, A, N, g):
    node_mask = torch.ones(T, A, N, dtype=torch.bool)
    node_mask[..., N - 2 :] = False
    return {
        "nodes": torch.randn(T, A, N, NODE_FEATURES, generator=g) * node_mask[..., None],
        "adjacency": (torch.rand(T, A, N, N, generator=g) < 0.6).float(),
        "node_mask": node_mask,
    }


def make_batch(actor, T=16, A=2, N=6, alpha=None, seed=0, dead_fraction=0.2):
    """A synthetic rollout following the key contract, with actions drawn by ``actor``."""
    g = torch.Generator().manual_seed(seed)
    amask = torch.rand(T, A, N_ACTIONS, generator=g) < 0.6
    amask[..., 0] = True
    alive = torch.rand(T, A, generator=g) >= dead_fraction
    done = torch.zeros(T, A, 1, dtype=torch.bool)
    done[-1] = True
    td = TensorDict(
        {
            "agents": {
                "observation": _obs(T, A, N, g),
                "action_mask": amask,
                "alpha": torch.rand(T, A, 1, generator=g) if alpha is None else torch.full((T, A, 1), float(alpha)),
                "mask": alive,
            },
            "next": {
                "agents": {
                    "observation": _obs(T, A, N, g),
                    "reward": torch.randn(T, A, 1, generator=g),
                    "safety_reward": torch.randn(T, A, 1, generator=g),
                    "done": done,
                    "terminated": done.clone(),
                }
            },
        },
        [T],
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(seed)
        td = actor(td)
    td[ADV] = torch.randn(T, A, 1, generator=g)
    td[SADV] = torch.randn(T, A, 1, generator=g)
    td[VT] = torch.randn(T, A, 1, generator=g)
    td[SVT] = torch.randn(T, A, 1, generator=g)
    return td


def _perturb(module, scale=0.05, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=g) * scale)


def _clip_loss(actor, critic, advantage_key, value_target_key, value_key):
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=False)
    loss.set_keys(advantage=advantage_key, value_target=value_target_key, value=value_key,
                  action=Keys.action, sample_log_prob=Keys.action_log_prob)
    loss.loss_mask_key = Keys.mask
    return loss


def _grads_zero(module):
    return all(p.grad is None or p.grad.abs().max() == 0 for p in module.parameters())


def _grads_nonzero(module):
    return any(p.grad is not None and p.grad.abs().max() > 0 for p in module.parameters())


@pytest.mark.parametrize("ratio_mode", ["paper", "paper_is", "hybrid"])
def test_alpha0_equals_clip_ppo_on_task_head(ratio_mode):
    torch.manual_seed(0)
    task, safe = TaskActorNet(), SafetyActorNet(width=24)
    drs = make_drs_actor(task, safe)
    critic, _ = make_critics()
    td = make_batch(drs, alpha=0.0)
    cppo = make_task_actor(task)
    # the behaviour log-prob of the task-only policy (at alpha = 0 it is the hybrid's, to float rounding)
    with torch.no_grad():
        lp = cppo.get_dist(td.clone()).log_prob(td[Keys.action])
    torch.testing.assert_close(lp, td[Keys.action_log_prob], atol=1e-6, rtol=0)
    td[Keys.action_log_prob] = lp
    _perturb(task, 0.08)  # policy moved since collection: ratios != 1, some clipped
    dual = DualPPOLoss(drs, critic, ratio_mode=ratio_mode, entropy_coeff=0.01)
    ref = _clip_loss(cppo, make_value_module(), ADV, VT, Keys.state_value)(td.clone())
    out = dual(td.clone())
    assert ref["clip_fraction"] > 0
    torch.testing.assert_close(out["loss_objective_task"], ref["loss_objective"], atol=1e-6, rtol=0)
    torch.testing.assert_close(out["loss_entropy_task"], ref["loss_entropy"], atol=1e-6, rtol=0)
    # (ClipPPOLoss's clip_fraction averages over finished agents too; ours is over alive agents only)
    assert 0 < out["clip_fraction_task"] < 1
    assert out["loss_objective_safe"] == 0 and out["alpha_mean"] == 0
    (out["loss_objective_task"] + out["loss_objective_safe"] + out["loss_entropy_task"] + out["loss_entropy_safe"]).backward()
    assert _grads_nonzero(task)
    assert _grads_zero(safe), "alpha = 0: the safety head must get no gradient"


@pytest.mark.parametrize("ratio_mode", ["paper", "paper_is", "hybrid"])
def test_alpha1_equals_clip_ppo_on_safety_head(ratio_mode):
    torch.manual_seed(0)
    task, safe = TaskActorNet(), SafetyActorNet(width=24)
    drs = make_drs_actor(task, safe)
    critic, _ = make_critics()
    td = make_batch(drs, alpha=1.0)
    obs = [Keys.nodes, Keys.adjacency, Keys.node_mask]
    safe_only = ProbabilisticActor(
        TensorDictSequential(
            TensorDictModule(task, in_keys=obs, out_keys=[Keys.logits_task]),
            TensorDictModule(safe, in_keys=[*obs, Keys.logits_task, Keys.action_mask], out_keys=[Keys.logits_safe]),
        ),
        in_keys={"logits": Keys.logits_safe, "mask": Keys.action_mask},
        out_keys=[Keys.action],
        distribution_class=MaskedCategorical,
        return_log_prob=True,
        log_prob_key=Keys.action_log_prob,
    )
    with torch.no_grad():
        td[Keys.action_log_prob] = safe_only.get_dist(td.clone()).log_prob(td[Keys.action])
    _perturb(safe, 0.15)  # the safety head is smaller: a larger step moves its ratios past the clip
    dual = DualPPOLoss(drs, critic, ratio_mode=ratio_mode)
    ref = _clip_loss(safe_only, make_value_module(out_keys=[Keys.safety_state_value]), SADV, SVT, Keys.safety_state_value)
    ref = ref(td.clone())
    out = dual(td.clone())
    assert ref["clip_fraction"] > 0
    torch.testing.assert_close(out["loss_objective_safe"], ref["loss_objective"], atol=1e-6, rtol=0)
    torch.testing.assert_close(out["loss_entropy_safe"], ref["loss_entropy"], atol=1e-6, rtol=0)
    assert out["loss_objective_task"] == 0 and out["alpha_mean"] == 1
    (out["loss_objective_task"] + out["loss_objective_safe"] + out["loss_entropy_task"] + out["loss_entropy_safe"]).backward()
    assert _grads_nonzero(safe)
    assert _grads_zero(task), "alpha = 1: the task head must get no gradient"


@pytest.mark.parametrize("ratio_mode", ["paper", "paper_is", "hybrid"])
def test_is_weights_act_as_weighted_mean(ratio_mode):
    """Integer IS weights give the same losses as repeating each sample that many times."""
    torch.manual_seed(0)
    drs = make_drs_actor(TaskActorNet(), SafetyActorNet(width=16))
    critic, _ = make_critics()
    td = make_batch(drs, T=10)
    _perturb(drs, 0.05)
    loss = DualPPOLoss(drs, critic, ratio_mode=ratio_mode)
    w = torch.tensor([1, 2, 3, 1, 1, 2, 3, 3, 1, 2])
    weighted = td.clone()
    weighted[Keys.priority_weight] = w.float()
    repeated = td[torch.arange(10).repeat_interleave(w)]
    out_w, out_r, out_1 = loss(weighted), loss(repeated), loss(td)
    for key in loss.out_keys:
        torch.testing.assert_close(out_w[key], out_r[key], atol=1e-6, rtol=1e-5)
    assert not torch.allclose(out_w["loss_objective_task"], out_1["loss_objective_task"])
    # constant weights change nothing (normalised mean)
    const = td.clone()
    const[Keys.priority_weight] = torch.full((10,), 0.37)
    torch.testing.assert_close(loss(const)["loss_critic_task"], out_1["loss_critic_task"])


@pytest.mark.parametrize("ratio_mode", ["paper", "paper_is", "hybrid"])
def test_masked_agents_contribute_nothing(ratio_mode):
    torch.manual_seed(0)
    task, safe = TaskActorNet(), SafetyActorNet(width=16)
    drs = make_drs_actor(task, safe)
    critic, _ = make_critics()
    td = make_batch(drs, dead_fraction=0.3)
    _perturb(drs, 0.05)
    loss = DualPPOLoss(drs, critic, ratio_mode=ratio_mode)
    dead = ~td[Keys.mask]
    assert dead.any() and (~dead).any()
    garbage = td.clone()
    g = torch.Generator().manual_seed(5)
    for key in (ADV, SADV, VT, SVT):
        garbage[key] = torch.where(dead[..., None], torch.randn(td[key].shape, generator=g) * 1e6, td[key])
    garbage[Keys.alpha] = torch.where(dead[..., None], torch.rand(td[Keys.alpha].shape, generator=g), td[Keys.alpha])
    lt = garbage[Keys.logits_task]
    garbage[Keys.logits_task] = torch.where(dead[..., None], torch.randn(lt.shape, generator=g) * 100, lt)
    garbage[Keys.action_log_prob] = torch.where(dead, torch.full_like(td[Keys.action_log_prob], -1e4), td[Keys.action_log_prob])

    def grads(data):
        for p in list(drs.parameters()) + list(critic.parameters()):
            p.grad = None
        out = loss(data)
        sum(out[k] for k in loss.out_keys).backward()
        return out, [p.grad.clone() for p in list(drs.parameters()) + list(critic.parameters()) if p.grad is not None]

    out_ref, g_ref = grads(td)
    out_gar, g_gar = grads(garbage)
    for key in loss.out_keys:
        torch.testing.assert_close(out_gar[key], out_ref[key], atol=1e-6, rtol=1e-5)
    assert len(g_ref) == len(g_gar)
    for a, b in zip(g_ref, g_gar):
        assert torch.isfinite(b).all()
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("ratio_mode", ["paper", "paper_is", "hybrid"])
@pytest.mark.parametrize("shared_trunk", [True, False])
def test_each_term_reaches_only_its_own_parameters(ratio_mode, shared_trunk):
    torch.manual_seed(0)
    task, safe = TaskActorNet(), SafetyActorNet(width=16)
    drs = make_drs_actor(task, safe)
    critic, safety_critic = make_critics(shared_trunk=shared_trunk)
    td = make_batch(drs)
    _perturb(drs, 0.05)
    loss = DualPPOLoss(drs, critic, safety_critic, ratio_mode=ratio_mode)
    if shared_trunk:
        v_task = [critic.module.encoder, critic.module.heads[0]]
        v_safe = [critic.module.encoder, critic.module.heads[1]]
    else:
        v_task, v_safe = [critic], [safety_critic]
    owners = {
        "loss_objective_task": [task],
        "loss_entropy_task": [task],
        "loss_objective_safe": [safe],
        "loss_entropy_safe": [safe],
        "loss_critic_task": v_task,
        "loss_critic_safe": v_safe,
    }
    everything = [task, safe, critic] + ([safety_critic] if safety_critic is not None else [])
    for key, own in owners.items():
        for m in everything:
            m.zero_grad(set_to_none=True)
        loss(td)[key].backward()
        own_params = {id(p) for m in own for p in m.parameters()}
        for m in own:
            assert _grads_nonzero(m), f"{key} does not reach {type(m).__name__}"
        for m in everything:
            for p in m.parameters():
                if id(p) not in own_params:
                    assert p.grad is None or p.grad.abs().max() == 0, f"{key} leaks into {type(m).__name__}"


def test_ratio_modes_match_their_definitions():
    torch.manual_seed(0)
    task, safe = TaskActorNet(), SafetyActorNet(width=16)
    drs = make_drs_actor(task, safe)
    critic, _ = make_critics()
    td = make_batch(drs, dead_fraction=0.0)
    # at the collection parameters every ratio is 1: the objective is -mean(weight * advantage)
    for mode in ("paper", "hybrid"):  # (paper_is: below, its weights are not 1 here)
        out = DualPPOLoss(drs, critic, ratio_mode=mode)(td)
        alpha = td[Keys.alpha].squeeze(-1)
        torch.testing.assert_close(out["loss_objective_task"], -((1 - alpha) * td[ADV].squeeze(-1)).mean(), atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(out["loss_objective_safe"], -(alpha * td[SADV].squeeze(-1)).mean(), atol=1e-6, rtol=1e-5)
    _perturb(drs, 0.1)
    with torch.no_grad():
        d_new = drs.get_dist(td.select(*drs.in_keys))
        d_old = HybridMaskedCategorical(td[Keys.logits_task], td[Keys.logits_safe], td[Keys.alpha], td[Keys.action_mask])
    a, alpha = td[Keys.action], td[Keys.alpha].squeeze(-1)
    eps = 0.2

    def surrogate(log_ratio, adv):
        r = log_ratio.exp()
        return torch.minimum(r * adv, r.clamp(1 - eps, 1 + eps) * adv)

    adv_t, adv_s = td[ADV].squeeze(-1), td[SADV].squeeze(-1)
    out_h = DualPPOLoss(drs, critic, ratio_mode="hybrid")(td)
    r_h = d_new.log_prob(a) - td[Keys.action_log_prob]
    torch.testing.assert_close(out_h["loss_objective_task"], -((1 - alpha) * surrogate(r_h, adv_t)).mean(), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out_h["loss_objective_safe"], -(alpha * surrogate(r_h, adv_s)).mean(), atol=1e-5, rtol=1e-4)
    out_p = DualPPOLoss(drs, critic, ratio_mode="paper")(td)
    r_t = d_new.task_log_prob(a) - d_old.task_log_prob(a)
    r_s = d_new.safe_log_prob(a) - d_old.safe_log_prob(a)
    torch.testing.assert_close(out_p["loss_objective_task"], -((1 - alpha) * surrogate(r_t, adv_t)).mean(), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out_p["loss_objective_safe"], -(alpha * surrogate(r_s, adv_s)).mean(), atol=1e-5, rtol=1e-4)
    assert out_p["kl_approx_task"] != 0 and torch.isfinite(out_p["kl_approx"])
    # paper_is: the paper's surrogates, each weighted by min(1, p_head_old(a) / pi_old(a))
    out_i = DualPPOLoss(drs, critic, ratio_mode="paper_is")(td)
    c_t = (d_old.task_log_prob(a) - td[Keys.action_log_prob]).exp().clamp(max=1)
    c_s = (d_old.safe_log_prob(a) - td[Keys.action_log_prob]).exp().clamp(max=1)
    assert 0.05 < float(c_t.min()) < 0.999 and 0.05 < float(c_s.min()) < 0.999  # the weights act here
    torch.testing.assert_close(out_i["loss_objective_task"], -((1 - alpha) * c_t * surrogate(r_t, adv_t)).mean(), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out_i["loss_objective_safe"], -(alpha * c_s * surrogate(r_s, adv_s)).mean(), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out_i["is_weight_task"], c_t.mean(), atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(out_i["loss_entropy_task"], out_p["loss_entropy_task"])  # entropy: not weighted


def test_two_gae_streams_match_torchrl_gae():
    torch.manual_seed(0)
    drs = make_drs_actor(TaskActorNet(), SafetyActorNet(width=16))
    critic, _ = make_critics()
    td = make_batch(drs)
    del td[ADV], td[SADV], td[VT], td[SVT]
    loss = DualPPOLoss(drs, critic, gamma=0.9, lmbda=0.8)
    loss.estimate_advantages(td)
    for value_key, reward_key, adv_key, tgt_key in (
        (Keys.state_value, Keys.reward, ADV, VT),
        (Keys.safety_state_value, Keys.safety_reward, SADV, SVT),
    ):
        gae = GAE(gamma=0.9, lmbda=0.8, value_network=None)
        gae.set_keys(value=value_key, reward=reward_key, done=Keys.done, terminated=Keys.terminated,
                     advantage="adv_ref", value_target="tgt_ref")
        ref = gae(td.clone())
        torch.testing.assert_close(td[adv_key], ref["adv_ref"])
        torch.testing.assert_close(td[tgt_key], ref["tgt_ref"])
    assert not torch.allclose(td[ADV], td[SADV])
    # values are V_task / V_safe of the critic, at t and t+1
    with torch.no_grad():
        v = critic(td["next"].clone())
    torch.testing.assert_close(td["next", Keys.safety_state_value], v[Keys.safety_state_value])
    # forward computes the advantages when they are missing, and rerunning is idempotent
    td2 = td.clone()
    del td2[ADV], td2[SADV]
    torch.testing.assert_close(loss(td2)["loss_objective_task"], loss(td)["loss_objective_task"])
    loss.make_value_estimator(gamma=0.5)
    loss.estimate_advantages(td2)
    assert not torch.allclose(td2[ADV], td[ADV])


def test_normalize_advantage_and_set_keys():
    torch.manual_seed(0)
    drs = make_drs_actor(TaskActorNet(), SafetyActorNet(width=16))
    critic, _ = make_critics()
    td = make_batch(drs, dead_fraction=0.0)
    td[ADV] = td[ADV] * 10 + 3
    base = DualPPOLoss(drs, critic, normalize_advantage=True)(td)
    td2 = td.clone()
    td2[ADV] = (td[ADV] - 3) / 10 * 0.5 + 100  # an affine map: the same standardised advantages
    torch.testing.assert_close(DualPPOLoss(drs, critic, normalize_advantage=True)(td2)["loss_objective_task"],
                               base["loss_objective_task"], atol=1e-5, rtol=1e-5)
    loss = DualPPOLoss(drs, critic)
    td3 = td.clone()
    td3["my_w"] = torch.ones(16)
    td3.rename_key_(Keys.mask, ("agents", "alive"))
    loss.set_keys(priority_weight="my_w", mask=("agents", "alive"))
    torch.testing.assert_close(loss(td3)["loss_objective_task"], DualPPOLoss(drs, critic)(td)["loss_objective_task"])
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(bogus="x")


def test_bad_inputs_raise_clear_errors():
    drs = make_drs_actor(TaskActorNet(), SafetyActorNet(width=16))
    critic, _ = make_critics()
    with pytest.raises(ValueError, match="ratio_mode"):
        DualPPOLoss(drs, critic, ratio_mode="ppo")
    with pytest.raises(ValueError, match="clip_epsilon"):
        DualPPOLoss(drs, critic, clip_epsilon=1.5)
    td = make_batch(drs)
    loss = DualPPOLoss(drs, critic)
    bad = td.clone()
    bad[Keys.priority_weight] = torch.ones(16, 3)
    with pytest.raises(ValueError, match="priority weights"):
        loss(bad)
    bad = td.clone()
    del bad[Keys.logits_safe]
    with pytest.raises(KeyError, match="logits_safe"):
        loss(bad)
    bad = td.clone()
    alive = bad[Keys.mask].nonzero()[0]
    bad[Keys.action_mask][alive[0], alive[1], bad[Keys.action][alive[0], alive[1]]] = False
    with pytest.raises(ValueError, match="forbids"):
        loss(bad)
    with pytest.raises(KeyError, match="critics wrote no"):
        DualPPOLoss(drs, make_value_module())(td)
    with pytest.raises(TypeError, match="HybridMaskedCategorical"):
        DualPPOLoss(make_task_actor(), critic)(td)


@pytest.mark.parametrize("shared_trunk", [True, False])
def test_the_loss_runs_on_its_own_parameters_without_or_with_a_swap(shared_trunk):
    """The loss skips ``to_module`` where the modules hold their functional parameters: the same outputs and
    gradients as with the swap, and the swap comes back when the parameters are replaced or another is in force."""
    torch.manual_seed(0)
    drs = make_drs_actor(TaskActorNet(), SafetyActorNet(width=16))
    critic, safety_critic = make_critics(shared_trunk=shared_trunk)
    td = make_batch(drs)
    loss = DualPPOLoss(drs, critic, safety_critic, entropy_coeff=0.01)
    names = ["actor_network", "critic_network"] + ([] if shared_trunk else ["safety_critic_network"])

    def run(**kw):
        loss.zero_grad(set_to_none=True)
        out = loss(td)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        return out.detach(), [p.grad.clone() for p in loss.parameters()]

    swapped = []
    for name in names:  # the reference: the library's to_module around every call
        held = loss._held[name]
        held.context = lambda params, module, held=held: (swapped.append(1), params.to_module(module))[1]
    ref_out, ref_grads = run()
    assert len(swapped) == len(names)
    for name in names:
        del loss._held[name].context  # back to the class's method
    out, grads = run()
    assert all(loss._held[name].held for name in names)
    assert (out == ref_out).all() and all(torch.equal(a, b) for a, b in zip(grads, ref_grads))
    loss.estimate_advantages(td.clone())  # the no_grad critics skip it too, detach or not
    assert all(loss._held[name].held for name in names)

    # another set of parameters in force on the module: the loss swaps its own in
    other = loss.actor_network_params.detach().clone().zero_()
    with other.to_module(loss.actor_network):
        out_other, _ = run()
        assert not loss._held["actor_network"].held
    assert (out_other == ref_out).all()
    # one of the loss's parameters replaced (not in place): the module no longer holds it, the loss swaps it in
    params = loss.actor_network_params
    key = next(iter(params.keys(True, True)))
    params.set(key, torch.nn.Parameter(params.get(key).detach() + 0.5))
    new_out, _ = run()
    assert not loss._held["actor_network"].held
    assert not (new_out == ref_out).all()
    fresh = make_drs_actor(TaskActorNet(), SafetyActorNet(width=16))  # the replaced tensors, run by hand
    with params.detach().to_module(fresh):
        expected = fresh.get_dist(td.select(*fresh.in_keys, strict=False)).logits
    with loss._functional("actor_network"):
        got = loss.actor_network.get_dist(td.select(*loss.actor_network.in_keys, strict=False)).logits
    assert torch.equal(expected, got.detach())
