"""The DRS actor and DualPPOLoss on a real MASCS rollout (libsumo, TorchRL Collector, prioritized replay)."""

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, PrioritizedSampler, TensorDictReplayBuffer

from drs_torchrl.contract import Keys
from drs_torchrl.modules import HybridMaskedCategorical, TaskActorNet, build_safety_actor_net, make_critics, make_drs_actor
from drs_torchrl.objectives import DualPPOLoss, ParameterNormProjection

envs = pytest.importorskip("drs_torchrl.envs")
transforms = pytest.importorskip("drs_torchrl.transforms")

FRAMES = 48


@pytest.fixture(scope="module")
def rollout():
    torch.manual_seed(0)
    env = envs.make_env("lveb", n_av=2, seed=0, horizon=40,
                        transforms=[transforms.DCZRiskAnnotator(), transforms.AlphaScheduler()])
    task = TaskActorNet()
    safe = build_safety_actor_net(task)
    actor = make_drs_actor(task, safe)
    collector = Collector(env, actor, frames_per_batch=FRAMES, total_frames=FRAMES,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    env.close()
    state = {k: v.clone() for k, v in actor.state_dict().items()}
    return batch, actor, task, safe, state


@pytest.mark.parametrize("ratio_mode", ["paper", "hybrid"])
def test_actor_and_loss_on_a_real_rollout(rollout, ratio_mode):
    batch, actor, task, safe, state = rollout
    actor.load_state_dict(state)  # the collection parameters (an earlier test may have projected them)
    batch = batch.clone()
    alive = batch[Keys.mask]
    assert batch[Keys.action].shape == alive.shape == (FRAMES, 2)
    assert alive.any()
    # the actor's outputs are consistent with the hybrid of the stored heads, and legal
    d = HybridMaskedCategorical(batch[Keys.logits_task], batch[Keys.logits_safe], batch[Keys.alpha], batch[Keys.action_mask])
    torch.testing.assert_close(batch[Keys.action_log_prob], d.log_prob(batch[Keys.action]))
    legal = batch[Keys.action_mask].gather(-1, batch[Keys.action][..., None]).squeeze(-1)
    assert legal[alive].all()
    assert ((batch[Keys.alpha] >= 0) & (batch[Keys.alpha] <= 1)).all()

    critic, _ = make_critics()
    loss = DualPPOLoss(actor, critic, ratio_mode=ratio_mode)
    loss.estimate_advantages(batch)
    for key in (("agents", "advantage"), ("agents", "safety_advantage"), ("agents", "value_target")):
        assert batch[key].shape == (FRAMES, 2, 1) and torch.isfinite(batch[key]).all()

    # whole rollout: at the collection parameters every ratio is 1
    out = loss(batch)
    a = alive.float()
    alpha = batch[Keys.alpha].squeeze(-1)
    expected = -((1 - alpha) * batch["agents", "advantage"].squeeze(-1) * a).sum() / a.sum()
    torch.testing.assert_close(out["loss_objective_task"], expected, atol=1e-5, rtol=1e-5)
    assert abs(float(out["kl_approx"])) < 1e-5

    # a risk-prioritised minibatch from TorchRL's prioritized replay, with its IS weights
    batch["priority"] = batch[Keys.risk].squeeze(-1).amax(-1)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(FRAMES), sampler=PrioritizedSampler(FRAMES, alpha=1.0, beta=1.0),
                                priority_key="priority", batch_size=16)
    rb.extend(batch)
    mb = rb.sample()
    assert Keys.priority_weight in mb.keys()
    out = loss(mb)
    total = sum(out[k] for k in loss.out_keys)
    assert torch.isfinite(total)
    for m in (task, safe, critic):
        m.zero_grad(set_to_none=True)
    total.backward()
    for m in (task, safe, critic):
        grads = [p.grad for p in m.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)
        assert any(g.abs().max() > 0 for g in grads)
    logs = ParameterNormProjection(task, safe)()
    assert logs["scale_safe"] <= 1.0
