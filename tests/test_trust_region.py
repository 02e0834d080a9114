"""The PPO updates' trust region (issue 31, item 1b): the KL early stop of ``optim.target_kl`` (Stable-Baselines3's
``target_kl``) on a real DualPPOLoss and the recipe config that carries it."""

import pytest
import torch

from drs_torchrl.modules import make_critics, make_drs_actor
from drs_torchrl.objectives import DualPPOLoss, MaskedClipPPOLoss
from drs_torchrl.training import optimise_epochs
from drs_torchrl.training.config import to_schema

from test_dual_ppo import make_batch


def _loss_and_batch(ratio_mode):
    torch.manual_seed(0)
    actor, (critic, _) = make_drs_actor(), make_critics()
    batch = make_batch(actor, T=32, alpha=0.5, seed=3)
    loss = DualPPOLoss(actor, critic, ratio_mode=ratio_mode, normalize_advantage=True)
    with torch.no_grad():
        loss.estimate_advantages(batch)
    return loss, batch, [batch[i::4] for i in range(4)]


def _kl(loss, batch):
    with torch.no_grad():
        out = loss(batch)
    return {k: float(out[k]) for k in loss.kl_keys}


@pytest.mark.parametrize("ratio_mode", ["paper", "hybrid"])
def test_target_kl_ends_the_update_before_the_policy_leaves_the_trust_region(ratio_mode):
    # an aggressive update (lr 1e-2, 20 epochs) that leaves the trust region without the early stop
    loss, batch, minibatches = _loss_and_batch(ratio_mode)
    free = optimise_epochs(loss, minibatches, torch.optim.Adam(loss.parameters(), lr=1e-2), epochs=20,
                           max_grad_norm=1.0)
    assert "loss/kl_stop" not in free
    kl = _kl(loss, batch)
    assert max(kl.values()) > 0.3, kl  # far outside: what the early stop is for

    target = 0.02
    loss, batch, minibatches = _loss_and_batch(ratio_mode)
    logs = optimise_epochs(loss, minibatches, torch.optim.Adam(loss.parameters(), lr=1e-2), epochs=20,
                           max_grad_norm=1.0, target_kl=target, kl_keys=loss.kl_keys)
    assert logs["loss/kl_stop"] == 1.0
    assert 1 <= logs["loss/kl_stop_steps"] < 80  # it stopped inside the 20 x 4 planned steps, after taking some
    # every applied step started inside 1.5 x target (the logged means are over the applied steps)
    for key in loss.kl_keys:
        assert logs[f"loss/{key}"] <= 1.5 * target
    # and the policy it leaves is near the trust region: one step past the last check at most
    assert max(_kl(loss, batch).values()) < 0.3


def test_kl_keys_follow_the_ratio_the_loss_clips():
    actor, (critic, _) = make_drs_actor(), make_critics()
    assert DualPPOLoss(actor, critic, ratio_mode="paper").kl_keys == ("kl_k3_task", "kl_k3_safe")
    assert DualPPOLoss(actor, critic, ratio_mode="hybrid").kl_keys == ("kl_k3",)
    assert MaskedClipPPOLoss.kl_keys == ("kl_k3",)


def test_bad_target_kl_is_refused_by_name():
    loss, _, minibatches = _loss_and_batch("paper")
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    with pytest.raises(ValueError, match=r"target_kl=-0.1 is invalid.*positive number"):
        optimise_epochs(loss, minibatches, opt, epochs=1, max_grad_norm=1.0, target_kl=-0.1)
    with pytest.raises(KeyError, match=r"none of the KL diagnostics \('kl_nope',\)"):
        optimise_epochs(loss, minibatches, opt, epochs=1, max_grad_norm=1.0, target_kl=0.05, kl_keys=("kl_nope",))
    for algorithm in ("drs_ppo", "cppo", "ppo_lag"):
        assert to_schema({"algorithm": algorithm, "optim": {"target_kl": 0.05}}).optim.target_kl == 0.05
        with pytest.raises(ValueError, match=r"optim.target_kl=0.0 is invalid.*optim.target_kl=0.05"):
            to_schema({"algorithm": algorithm, "optim": {"target_kl": 0}})


def _update(schedule):
    from drs_torchrl.training.updates import DualPPOUpdate

    torch.manual_seed(0)
    actor, (critic, _) = make_drs_actor(), make_critics()
    loss = DualPPOLoss(actor, critic, normalize_advantage=True)
    cfg = {"collector": {"frames_per_batch": 32}, "loss": {"reward_scale": 1.0}, "projection": {"enabled": False},
           "sampler": {}, "optim": {"lr": 1e-3, "lr_schedule": schedule, "epochs": 1, "minibatch_size": 8,
                                    "max_grad_norm": 1.0}}
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    modules = {"task_actor": actor.module[0].module[0], "safety_actor": actor.module[0].module[1]}
    return DualPPOUpdate(cfg, loss, optim, modules), loss, actor


def _batch(actor, seed):
    batch = make_batch(actor, T=32, seed=seed)
    batch["agents", "risk"] = torch.rand(32, 2, 1, generator=torch.Generator().manual_seed(seed))
    return batch


def _params(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()]).clone()


def test_linear_lr_schedule_decays_to_zero_over_the_run():
    update, loss, actor = _update("linear")
    for progress, lr in ((0.0, 1e-3), (0.5, 5e-4)):
        logs = update(_batch(actor, 1), progress=progress)
        assert logs["loss/lr"] == pytest.approx(lr) and update.optim.param_groups[0]["lr"] == pytest.approx(lr)
    before = _params(actor)
    logs = update(_batch(actor, 2), progress=1.0)  # the last iteration's share done: lr 0
    assert logs["loss/lr"] == 0.0 and torch.equal(_params(actor), before)

    update, loss, actor = _update("constant")
    before = _params(actor)
    assert update(_batch(actor, 2), progress=0.9)["loss/lr"] == pytest.approx(1e-3)
    assert not torch.equal(_params(actor), before)
    with pytest.raises(ValueError, match=r"optim.lr_schedule='cosine' is invalid.*\('constant', 'linear'\)"):
        to_schema({"algorithm": "drs_ppo", "optim": {"lr_schedule": "cosine"}})
