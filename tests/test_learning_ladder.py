"""Learning ladder: the recipes' own learners must solve a small vectorised task with the real key contract.

The task (:class:`~drs_torchrl.envs.BrakeOrCrashEnv`, 2 AVs, no SUMO) needs ~30 steps of hard braking before an
obstacle that appears at a random step; AVs finish at different times, so every batch holds finished agents' rows.
Each case runs the recipe's machinery on it - TorchRL ``Collector``, the recipe's networks (``build_policy``), its
loss, minibatches and ``optimise_epochs`` - for a fixed, seeded budget, then scores the greedy policy on 100 fixed
evaluation episodes (200 AV-episodes). The plumbing checks run on one collected batch of the ``LVEB_LIKE`` variant
(raw LVEB-scale rewards, goals 20-120 m: 16-30 % dead rows): per-AV GAE against a reference, and dead rows kept out of the advantage
statistics, every loss term and the logged entropy (the old CPPO path fails this). Measured numbers, the seed sweep
and why the success of the old path does not differ are in ``docs/learner.md`` ("Learning ladder").
"""

import functools
from pathlib import Path

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import Compose, TransformedEnv
from torchrl.objectives import ClipPPOLoss

from drs_torchrl.contract import Keys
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


def make_env(algorithm, n_envs, seed, env_kwargs=None):
    """The toy env with the recipes' transforms: DCZ risk for every algorithm, alpha for DRS-PPO."""
    transforms = [DCZRiskAnnotator()]
    if algorithm == "drs_ppo":
        transforms.append(AlphaScheduler(alpha0=0.8, tau_risk=0.5))
    env = BrakeOrCrashEnv(n_envs=n_envs, n_agents=2, seed=seed, **(env_kwargs or {}))
    return TransformedEnv(env, Compose(*transforms))


CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
RECIPE = {"drs_ppo": "drs_ppo", "cppo": "ppo"}


def recipe_config(algorithm, iterations, *, seed=0, gamma=GAMMA, overrides=()):
    """The recipe's own config (``recipes/config/<recipe>.yaml`` composed by Hydra) with the ladder's budget: the
    toy's 30-step credit horizon needs a per-step gamma of 0.99, its 2048-frame batches larger minibatches."""
    from hydra import compose, initialize_config_dir

    budget = [f"seed={seed}", "model.gcn_hidden=[32,32]", "model.mlp_hidden=[64]", f"loss.gamma={gamma}",
              "loss.gamma_per_second=null", "loss.reward_scale=1.0", f"loss.lmbda={LMBDA}", f"optim.lr={LR}",
              f"optim.epochs={EPOCHS}", f"optim.minibatch_size={MINIBATCH}",
              f"collector.frames_per_batch={N_ENVS * STEPS}", f"collector.total_frames={N_ENVS * STEPS * iterations}",
              "collector.reset_at_each_iter=false", "logger.backend=none", "progress=false", "eval.episodes=0",
              "checkpoint.interval=100000"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name=RECIPE[algorithm], overrides=[*budget, *overrides])


def break_safety_stream(loss):
    """Negative control: the safety advantage is overwritten by the task advantage after both GAEs."""
    estimate = loss.estimate_advantages

    def patched(td):
        out = estimate(td)
        td.set(loss.tensor_keys.safety_advantage, td.get(loss.tensor_keys.advantage).clone())
        return out

    loss.estimate_advantages = patched
    return loss


def train(algorithm, iterations, *, seed=0, env_kwargs=None, gamma=GAMMA, hook=None, overrides=(), run_dir=None,
          patch_loss=None):
    """Trains as recipes/drs_ppo.py and recipes/ppo.py do, on the toy: the recipe's composed config, ``Run``, the
    ``AlgorithmSpec``'s networks and loss, and the recipe's update (:mod:`drs_torchrl.training.updates`).
    ``overrides``: Hydra overrides of the recipe config (e.g. ``loss.ratio_mode=hybrid``); ``patch_loss``: applied to
    the built loss (the negative controls). Returns (actor, logs)."""
    import tempfile

    from drs_torchrl.training import Run
    from drs_torchrl.training.updates import DualPPOUpdate, PPOUpdate, make_optimizer

    cfg = recipe_config(algorithm, iterations, seed=seed, gamma=gamma, overrides=overrides)
    run = Run.start(cfg, recipe=RECIPE[algorithm], run_dir=run_dir or tempfile.mkdtemp(prefix="ladder_"))
    actor, modules = run.algorithm.build_policy(cfg)
    loss = run.algorithm.build_loss(cfg, actor, modules)
    if patch_loss is not None:
        loss = patch_loss(loss)
    optim = make_optimizer(cfg, loss)
    update = DualPPOUpdate(cfg, loss, optim, modules) if algorithm == "drs_ppo" else PPOUpdate(cfg, loss, optim)
    factory = functools.partial(make_env, algorithm, N_ENVS, seed, env_kwargs)
    collector = run.make_collector(factory, actor, {"loss": loss, "optim": optim})
    logs = []
    for it, batch in run.batches():
        out = update(batch)
        out["dead_share"] = 1.0 - float(batch["agents", "mask"].float().mean())
        if hook is not None:
            hook(out, batch, loss, actor)
        logs.append(out)
        collector.update_policy_weights_()
        run.end_iteration({})
    run.finish(actor)
    return actor, logs


def score(algorithm, actor, env_kwargs=None):
    return evaluate_episodes(make_env(algorithm, 100, EVAL_SEED, env_kwargs), actor, seed=EVAL_SEED)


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


def solved(algorithm, iterations, seeds, **kwargs):
    """Per seed: (greedy success share on the 100 evaluation episodes >= 0.95, result, last log)."""
    out = {}
    for seed in seeds:
        actor, logs = train(algorithm, iterations, seed=seed, **kwargs)
        result = score(algorithm, actor)
        out[seed] = (result["success"] >= 0.95, result, logs[-1])
    return out


#: seeds of the rate tests in the suite, one each (the suite's time budget); benchmarks/ladder_rates.py runs 5 (CPPO 5 / 5,
#: DRS-PPO 5 / 5 at 55 iterations in both ratio modes; docs/learner.md has the table)
CPPO_SEEDS, DRS_SEEDS = (0,), (0,)
#: DRS-PPO's ladder budget: CPPO's (at the earlier 25 iterations DRS-PPO solved 2 of 5 seeds, the rest still crashing
#: or standing still: a budget shortfall, not a broken learner)
DRS_ITERATIONS = 55


def test_drs_ppo_solves_the_ladder_at_a_rate():
    """The recipe's DRS-PPO (its yaml: Algorithm 1's per-head ratios and weights, the projection from the initial
    norms) solves the ladder on every suite seed; the projection never crushes the safety head. (The on-policy
    ``ratio_mode=hybrid``, ``head_weights=none`` solves it too: benchmarks/ladder_rates.py.)"""
    runs = solved("drs_ppo", DRS_ITERATIONS, DRS_SEEDS)
    assert all(ok for ok, _, _ in runs.values()), {s: r for s, (_, r, _) in runs.items()}
    for _, _, last in runs.values():  # the bounds at 2.4 / 2.65 x the initial norms leave the safety head room
        assert last["loss/proj_scale_safe"] >= 0.95, last["loss/proj_scale_safe"]


def test_the_projection_crushing_the_safety_head_breaks_drs_ppo():
    """Negative control: the paper preset's fixed C = 12 holds the safety head in a ball of 0.27 C = 3.24 from the
    first step; the hybrid policy that hands it control under risk then fails the ladder (measured at 25 iterations:
    seeds 0 / 1 / 2 solve 0 / 8 / 15.5 %, against 100 / 0 / 15 % with the recipe's projection)."""
    runs = solved("drs_ppo", 25, DRS_SEEDS[:1], overrides=[f"projection.max_norm={DEFAULT_MAX_NORM}"])
    (ok, result, last), = runs.values()
    assert not ok, result
    assert last["loss/proj_norm_safe"] == pytest.approx(0.27 * DEFAULT_MAX_NORM, rel=0.02)


def test_the_recipe_update_logs_how_often_each_ball_acts_and_warns_when_one_is_pinned():
    """The recipe's DualPPOUpdate logs the share of each iteration's optimiser steps in which each ball acted
    (``loss/proj_active_*``) and warns once per actor whose ball acted at every step of
    ``projection.warn_pinned_iterations`` iterations in a row. A fixed C = 2 (task norm ~8.6 at init, safety 0.54
    against ~3.5) holds both actors at every step; the recipe's bounds leave both alone at the start. (The paper's
    C = 12 on this toy: the safety ball acts in 10 of 12, 12 of 12, then 6 of 12 steps of the first 3 iterations.)"""
    pinned = ["projection.max_norm=2.0", "projection.safety_ratio=0.27", "projection.warn_pinned_iterations=2"]
    with __import__("warnings").catch_warnings(record=True) as caught:
        __import__("warnings").simplefilter("always")
        _, logs = train("drs_ppo", 3, overrides=pinned)
    assert [(log["loss/proj_active_task"], log["loss/proj_active_safe"]) for log in logs] == [(1.0, 1.0)] * 3
    pins = [str(w.message) for w in caught if "norm projection" in str(w.message)]
    assert len(pins) == 2 and all(w.category is RuntimeWarning for w in caught if "norm projection" in str(w.message))
    assert "of the task actor acted in every optimiser step of 2 iterations in a row" in pins[0]
    assert "of the safety actor acted in every optimiser step of 2 iterations in a row" in pins[1]
    with __import__("warnings").catch_warnings(record=True) as caught:
        __import__("warnings").simplefilter("always")
        _, logs = train("drs_ppo", 2, overrides=["projection.warn_pinned_iterations=1"])
    assert not [w for w in caught if "norm projection" in str(w.message)]
    assert [(log["loss/proj_active_task"], log["loss/proj_active_safe"]) for log in logs] == [(0.0, 0.0)] * 2


def test_cppo_solves_the_ladder_at_a_rate_and_logs_live_diagnostics():
    runs = solved("cppo", 55, CPPO_SEEDS)
    assert all(ok for ok, _, _ in runs.values()), {s: r for s, (_, r, _) in runs.items()}
    last = runs[CPPO_SEEDS[0]][2]
    for name in ("entropy", "explained_variance", "kl_approx", "clip_fraction"):
        assert f"loss/{name}" in last, sorted(last)


# ---------------------------------------------------------------- plumbing checks (one collected batch, no training)
LVEB_LIKE = {"speed_reward": 4.0, "crash_penalty": 100.0, "arrival_bonus": 0.0, "road_length": (20.0, 120.0)}


def collect(algorithm, *, env_kwargs=None, seed=0, batches=3, **cppo_kwargs):
    """The ``batches``-th batch an untrained recipe policy collects, with the loss that would train on it."""
    torch.manual_seed(seed)
    actor, modules = build_policy(algorithm, MODEL)
    ppo = dict(clip_epsilon=0.2, entropy_coeff=0.003, critic_coeff=0.5, loss_critic_type="smooth_l1",
               normalize_advantage=True, gamma=GAMMA, lmbda=LMBDA)
    if algorithm == "drs_ppo":
        loss = DualPPOLoss(actor, modules["critic"], modules.get("safety_critic"), ratio_mode="paper", **ppo)
        loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    else:
        loss = make_cppo_loss(actor, modules["critic"], **ppo, **cppo_kwargs)
    collector = Collector(make_env(algorithm, N_ENVS, seed, env_kwargs), actor, frames_per_batch=N_ENVS * STEPS,
                          total_frames=N_ENVS * STEPS * batches)
    for batch in collector:
        pass
    collector.shutdown()
    with torch.no_grad():
        if algorithm == "drs_ppo":
            loss.estimate_advantages(batch)
        else:
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
    return batch, loss


def reference_gae(batch, reward_key, value_key, *, cut=True):
    """GAE per (env, AV) along time, cut at that AV's own done (bootstrap unless terminated); ``[E, T, A]``.
    ``cut=False`` ignores done and terminated: the leak across episodes the check must detect."""
    r = batch["next", *reward_key].squeeze(-1)
    v, v_next = batch[value_key].squeeze(-1), batch["next", *value_key].squeeze(-1)
    def flag(key):  # per-AV [E, T, A, 1] or env-level [E, T, 1] -> [E, T, A]
        x = batch["next", *key]
        x = x.squeeze(-1) if x.shape[:-1] == r.shape else x
        return x.expand_as(r).float()

    done, term = flag(Keys.done) * cut, flag(Keys.terminated) * cut
    adv, last = torch.zeros_like(r), torch.zeros_like(r[:, 0])
    for t in reversed(range(r.shape[1])):
        delta = r[:, t] + GAMMA * (1 - term[:, t]) * v_next[:, t] - v[:, t]
        last = delta + GAMMA * LMBDA * (1 - done[:, t]) * last
        adv[:, t] = last
    return adv


@pytest.mark.parametrize("algorithm", ["cppo", "drs_ppo"])
def test_gae_stays_inside_each_agents_episode(algorithm):
    batch, loss = collect(algorithm, env_kwargs=LVEB_LIKE)
    assert batch.batch_size == (N_ENVS, STEPS) and (~batch["agents", "mask"]).any()
    keys = loss.tensor_keys
    streams = [(Keys.reward, keys.value, keys.advantage)]
    if algorithm == "drs_ppo":
        streams.append((Keys.safety_reward, keys.safety_value, keys.safety_advantage))
    live = batch["agents", "mask"]
    for reward_key, value_key, adv_key in streams:
        adv = batch[adv_key].squeeze(-1)
        assert torch.allclose(adv, reference_gae(batch, reward_key, value_key), atol=1e-3)
        # the check has teeth: a GAE not cut at the episode ends would give other advantages on live rows
        leak = reference_gae(batch, reward_key, value_key, cut=False)
        assert (leak - adv)[live].abs().max() > 10.0


def _perturb_dead_rows(td, loss, by=1000.0):
    """A copy of ``td`` whose finished agents' advantages and value targets are shifted by ``by``."""
    td = td.clone()
    dead = ~td["agents", "mask"]
    for key in (loss.tensor_keys.advantage, loss.tensor_keys.value_target):
        x = td[key]
        td[key] = torch.where(dead.unsqueeze(-1), x + by, x)
    return td


def test_finished_agents_rows_stay_out_of_the_cppo_loss():
    """Dead rows must reach neither the advantage statistics nor a loss term nor the logged entropy. The old CPPO
    path (stock ``ClipPPOLoss``: advantage standardised over dead rows too) and a missing loss mask fail it."""
    seen = {}
    for name, kwargs in {"fixed": {}, "stock": {"loss_class": ClipPPOLoss}, "no_mask": {}}.items():
        batch, loss = collect("cppo", env_kwargs=LVEB_LIKE, **kwargs)
        if name == "no_mask":
            loss.loss_mask_key = None
        td = batch.reshape(-1)
        out, out_perturbed = loss(td), loss(_perturb_dead_rows(td, loss))
        seen[name] = {k: (float(out[k]), float(out_perturbed[k])) for k in ("loss_objective", "loss_critic")}
        seen[name]["entropy"] = float(out["entropy"])
        live = td["agents", "mask"]
        adv = loss._maybe_normalize_advantage(td[loss.tensor_keys.advantage], td, update_norm=False).squeeze(-1)
        seen[name]["adv_live"] = (float(adv[live].mean()), float(adv[live].std(correction=0)))
        seen[name]["dead_share"] = 1.0 - float(live.float().mean())
    fixed, stock, no_mask = seen["fixed"], seen["stock"], seen["no_mask"]
    assert 0.1 < fixed["dead_share"] < 0.5, seen
    for k in ("loss_objective", "loss_critic"):  # the fixed loss ignores whatever the dead rows hold
        assert fixed[k][0] == pytest.approx(fixed[k][1], abs=1e-6), seen
    assert fixed["adv_live"][0] == pytest.approx(0.0, abs=1e-4) and fixed["adv_live"][1] == pytest.approx(1.0, abs=1e-3)
    # stock ClipPPOLoss: the dead rows move the live advantages' statistics, hence the policy loss; its logged
    # entropy averages the dead rows in as zeros
    assert abs(stock["loss_objective"][1] - stock["loss_objective"][0]) > 0.1, seen
    assert abs(stock["adv_live"][0]) > 0.01 or abs(stock["adv_live"][1] - 1.0) > 0.02, seen
    assert stock["entropy"] == pytest.approx((1 - stock["dead_share"]) * fixed["entropy"], rel=1e-3), seen
    # no loss mask: the critic regresses the dead rows' (meaningless) targets
    assert abs(no_mask["loss_critic"][1] - no_mask["loss_critic"][0]) > 1.0, seen
