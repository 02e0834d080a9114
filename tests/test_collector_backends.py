"""Collector backends: config options, refusals, a short DRS-PPO training on a local Ray instance against the local
multi-process collector, and the learner on CUDA when a GPU is present."""

from pathlib import Path

import pytest
import torch

from drs_torchrl.training import (
    build_policy, make_env_factory, optimise_epochs, scale_rewards_, seed_iteration,
)
from drs_torchrl.training.collector import make_collector

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"


def _cfg(*overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="drs_ppo", overrides=list(overrides))


def _collector_kwargs(cfg):
    """What ``Run.make_collector`` passes to ``make_collector`` from ``cfg.collector``."""
    from drs_torchrl.training.builders import collector_kwargs

    return collector_kwargs(cfg)


def test_recipe_config_reaches_make_collector():
    cfg = _cfg("collector.num_workers=2", "collector.backend=ray", "collector.ray_num_cpus=2")
    assert _collector_kwargs(cfg) == {"num_workers": 2, "reset_at_each_iter": True, "backend": "ray",
                                      "ray_address": None, "ray_num_cpus": 2, "worker_timeout_s": 300}
    assert _collector_kwargs(_cfg())["backend"] == "local"  # the default


def test_in_process_collector_skips_trajectory_ids_unless_asked():
    """track_traj_ids=False by default in process (16 % of collection CPU, benchmarks/collector_options.py): the same
    data without ("collector", "traj_ids"); asked for, they are back."""
    cfg = _cfg("env.horizon=10", "collector.num_worlds=1", "collector.num_workers=1")
    factory = make_env_factory(cfg, "drs_ppo", training=True)
    actor, _ = build_policy("drs_ppo", cfg)
    batches = {}
    for track in (False, True):
        col = make_collector(factory, actor, frames_per_batch=10, total_frames=10, num_workers=1,
                             **({"track_traj_ids": True} if track else {}))
        try:
            seed_iteration(col, 0, 0)
            torch.manual_seed(0)
            batches[track] = next(iter(col))
        finally:
            col.shutdown()
    leaves = {k: set(b.keys(True, True)) for k, b in batches.items()}
    assert leaves[True] - leaves[False] == {("collector", "traj_ids")} and leaves[False] <= leaves[True]
    assert all(torch.equal(batches[False][k], batches[True][k]) for k in leaves[False])


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="collector.backend"):
        make_collector(None, None, frames_per_batch=10, total_frames=10, backend="dask")


def _short_drs_ppo_run(cfg, backend: str, iterations: int = 2):
    """Two DRS-PPO iterations (collect, both GAEs, risk-prioritised minibatches, DualPPOLoss, Adam) with 2 workers."""
    from drs_torchrl.data import RiskRolloutMinibatcher
    from drs_torchrl.objectives import DualPPOLoss

    torch.manual_seed(0)
    factory = make_env_factory(cfg, "drs_ppo", training=True)
    actor, modules = build_policy("drs_ppo", cfg)
    loss = DualPPOLoss(actor, modules["critic"], modules.get("safety_critic"), gamma=0.9, lmbda=0.95)
    loss.make_value_estimator(gamma=0.9, lmbda=0.95)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    batches = RiskRolloutMinibatcher(16)
    fpb = int(cfg.collector.frames_per_batch)
    collector = make_collector(factory, actor, frames_per_batch=fpb, total_frames=iterations * fpb,
                               **{**_collector_kwargs(cfg), "backend": backend})
    out = []
    try:
        data = iter(collector)
        for it in range(iterations):
            seed_iteration(collector, int(cfg.seed), it)
            batch = next(data)
            raw = batch.clone()
            scale_rewards_(batch, 0.01)
            with torch.no_grad():
                loss.estimate_advantages(batch)
            batches.set_rollout(batch)
            losses = optimise_epochs(loss, batches, optim, epochs=1, max_grad_norm=1.0)
            collector.update_policy_weights_()
            out.append((raw, losses))
    finally:
        collector.shutdown()
    return out


def test_ray_weight_sync_timeout_is_settable():
    """Pins the TorchRL internal that ``collector.ray_setup_timeout`` sets (a fixed 60 s once failed the Ray test
    below under load): the module constant RayWeightSyncScheme builds its gloo group with."""
    from datetime import timedelta

    from torchrl.weight_update import _ray

    from drs_torchrl.training.collector import RAY_SETUP_TIMEOUT, set_ray_weight_sync_timeout

    assert isinstance(_ray._DIST_TIMEOUT, timedelta)
    old = set_ray_weight_sync_timeout(RAY_SETUP_TIMEOUT)
    try:
        assert _ray._DIST_TIMEOUT == timedelta(seconds=300)
        with pytest.raises(ValueError, match=r"ray_setup_timeout must be a finite number of seconds > 0, got 0"):
            set_ray_weight_sync_timeout(0)
    finally:
        set_ray_weight_sync_timeout(old)


@pytest.mark.timeout(480)
def test_ray_collector_trains_like_the_local_collector():
    """Same seeds, same workers: the Ray actors collect the same batches (bit for bit) and the learner takes the same
    steps as with the local multi-process collector, so the second batch (after a weight update) matches too."""
    pytest.importorskip("ray")
    cfg = _cfg("collector.num_workers=2", "collector.num_worlds=1", "collector.frames_per_batch=20", "env.train_horizon=20",
               "collector.ray_num_cpus=2")
    local = _short_drs_ppo_run(cfg, "local")
    ray_run = _short_drs_ppo_run(cfg, "ray")
    for (a, la), (b, lb) in zip(local, ray_run):
        assert a.batch_size == b.batch_size == torch.Size([2, 10])
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in (("agents", "observation", "kinematics"), ("agents", "action"), ("next", "agents", "reward"),
                    ("next", "agents", "safety_reward"), ("agents", "risk"), ("next", "done")):
            assert torch.equal(a[key], b[key]), key
        assert la.keys() == lb.keys()
        for k in la:
            assert la[k] == pytest.approx(lb[k], rel=1e-5, abs=1e-7), k


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_learner_on_cuda_matches_cpu():
    """The learner's device=cuda path: both GAEs and DualPPOLoss fwd+bwd on the GPU give the CPU's numbers."""
    from drs_torchrl.envs import MaskedRandomPolicy
    from drs_torchrl.objectives import DualPPOLoss

    cfg = _cfg("env.train_horizon=20")
    env = make_env_factory(cfg, "drs_ppo", training=True)()
    try:
        env.set_seed(0)
        batch = env.rollout(20, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    finally:
        env.close()
    torch.manual_seed(0)
    actor, modules = build_policy("drs_ppo", cfg)
    with torch.no_grad():
        batch = actor(batch)  # head logits and log-probs of the collecting policy (the loss's "old" policy)
    results = {}
    for device in ("cpu", "cuda"):
        loss = DualPPOLoss(actor, modules["critic"], modules.get("safety_critic"), gamma=0.9, lmbda=0.95).to(device)
        loss.make_value_estimator(gamma=0.9, lmbda=0.95)
        td = batch.clone().to(device)
        loss.estimate_advantages(td)
        out = loss(td)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        loss.zero_grad()
        total.backward()
        grads = torch.cat([p.grad.flatten().cpu() for p in loss.parameters() if p.grad is not None])
        results[device] = (total.detach().cpu(), grads, td["agents", "advantage"].cpu())
        loss.cpu()
    (lc, gc, ac), (lg, gg, ag) = results["cpu"], results["cuda"]
    assert torch.allclose(lc, lg, atol=1e-4) and torch.allclose(gc, gg, atol=1e-3) and torch.allclose(ac, ag, atol=1e-4)
