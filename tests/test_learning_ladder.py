"""Learning ladder: the recipes' own learners must solve a small vectorised task with the real key contract.

The task (:class:`~drs_torchrl.envs.BrakeOrCrashEnv`, 2 AVs, no SUMO) needs ~30 steps of hard braking before an
obstacle that appears at a random step; AVs finish at different times, so every batch holds finished agents' rows.
Each case runs the recipe's machinery on it - TorchRL ``Collector``, the recipe's networks (``build_policy``), its
loss, minibatches and ``optimise_epochs`` - for a fixed, seeded budget, then scores the greedy policy on 100 fixed
evaluation episodes (200 AV-episodes). Measured numbers and the comparison with the old CPPO advantage
normalisation are in ``docs/learner.md`` ("Learning ladder").
"""

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv

from drs_torchrl.data import RiskRolloutMinibatcher
from drs_torchrl.envs import BrakeOrCrashEnv, MaskedRandomPolicy
from drs_torchrl.envs.toy import evaluate_episodes
from drs_torchrl.objectives import DEFAULT_MAX_NORM, DualPPOLoss, ParameterNormProjection, make_cppo_loss
from drs_torchrl.training import build_policy, optimise_epochs
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

N_ENVS, STEPS, MINIBATCH, EPOCHS, LR = 64, 32, 512, 3, 3e-3  # 2048 frames per iteration
GAMMA, LMBDA = 0.99, 0.95  # a 30-step credit horizon needs gamma close to 1
MODEL = {"model": {"gcn_hidden": [32, 32], "mlp_hidden": [64], "safety_ratio": 0.27, "shared_critic": True}}
EVAL_SEED = 123


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_env(algorithm, n_envs, seed):
    """The toy env with the recipes' transforms: DCZ risk for every algorithm, alpha for DRS-PPO."""
    transforms = [DCZRiskAnnotator()]
    if algorithm == "drs_ppo":
        transforms.append(AlphaScheduler(alpha0=0.8, tau_risk=0.5))
    return TransformedEnv(BrakeOrCrashEnv(n_envs=n_envs, n_agents=2, seed=seed), Compose(*transforms))


def train(algorithm, iterations, *, seed=0, **cppo_kwargs):
    """Trains like recipes/drs_ppo.py or recipes/ppo.py (small settings, passed explicitly); returns (actor, logs)."""
    torch.manual_seed(seed)
    actor, modules = build_policy(algorithm, MODEL)
    ppo = dict(clip_epsilon=0.2, entropy_coeff=0.003, critic_coeff=0.5, loss_critic_type="smooth_l1",
               normalize_advantage=True, gamma=GAMMA, lmbda=LMBDA)
    projection = None
    if algorithm == "drs_ppo":
        loss = DualPPOLoss(actor, modules["critic"], modules.get("safety_critic"), ratio_mode="paper", **ppo)
        loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
        projection = ParameterNormProjection(modules["task_actor"], modules["safety_actor"],
                                             max_norm=DEFAULT_MAX_NORM, ratio=0.27)
        minibatches = RiskRolloutMinibatcher(MINIBATCH, kappa=1.0, beta=1.0, floor=1e-3,
                                             generator=torch.Generator().manual_seed(seed))
    else:
        loss = make_cppo_loss(actor, modules["critic"], **ppo, **cppo_kwargs)
        minibatches = TensorDictReplayBuffer(storage=LazyTensorStorage(N_ENVS * STEPS),
                                             sampler=SamplerWithoutReplacement(), batch_size=MINIBATCH)
    optim = torch.optim.Adam(loss.parameters(), lr=LR)
    collector = Collector(make_env(algorithm, N_ENVS, seed), actor, frames_per_batch=N_ENVS * STEPS,
                          total_frames=N_ENVS * STEPS * iterations)
    logs = []
    for batch in collector:
        with torch.no_grad():
            if algorithm == "drs_ppo":
                loss.estimate_advantages(batch)
                minibatches.set_rollout(batch)
            else:
                loss.value_estimator(batch, params=loss.critic_network_params,
                                     target_params=loss.target_critic_network_params)
                minibatches.empty()
                minibatches.extend(batch.reshape(-1))
        out = optimise_epochs(loss, minibatches, optim, epochs=EPOCHS, max_grad_norm=1.0, after_step=projection)
        out["dead_share"] = 1.0 - float(batch["agents", "mask"].float().mean())
        logs.append(out)
    collector.shutdown()
    return actor, logs


def score(algorithm, actor):
    return evaluate_episodes(make_env(algorithm, 100, EVAL_SEED), actor, seed=EVAL_SEED)


def test_oracle_solves_the_task_and_random_driving_fails():
    env = make_env("drs_ppo", 100, EVAL_SEED)
    oracle = evaluate_episodes(env, env.base_env.oracle_action, seed=EVAL_SEED)
    random = evaluate_episodes(env, MaskedRandomPolicy(seed=0), seed=EVAL_SEED)
    assert oracle == {"success": 1.0, "collision": 0.0, "arrived": 1.0}
    assert random["success"] < 0.2 and random["collision"] > 0.8, random
    td = env.rollout(100, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    assert (~td["agents", "mask"]).float().mean() > 0.05  # finished agents leave dead rows in the batch
    assert not td["agents", "action_mask"].all()  # the mask forbids actions (steering, braking at standstill, ...)
    assert td["agents", "risk"].max() > 0.5 and td["agents", "alpha"].max() == pytest.approx(0.8)


def test_drs_ppo_solves_the_ladder():
    actor, logs = train("drs_ppo", 25)
    result = score("drs_ppo", actor)
    assert result["success"] >= 0.95, (result, logs[-1])
    assert all(log["dead_share"] > 0.05 for log in logs[-5:])


def test_cppo_solves_the_ladder_and_logs_live_diagnostics():
    actor, logs = train("cppo", 55)
    result = score("cppo", actor)
    assert result["success"] >= 0.95, (result, logs[-1])
    last = logs[-1]
    for name in ("entropy", "explained_variance", "kl_approx", "clip_fraction"):
        assert f"loss/{name}" in last, sorted(last)
