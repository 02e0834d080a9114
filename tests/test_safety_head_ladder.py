"""Safety-head ladder: DRS-PPO's safety head learns to brake at high risk on its own, and its controls do not.

The task is :class:`~drs_torchrl.envs.BrakeOrCrashEnv` with ``reward_mode="safety_only"``: the task reward is 0 at
every step, the safety reward pays 1 for each step of the hardest brake (-5 m/s^2) while the AV's obstacle is present
(on the random driver's states the DCZ risk is >= 0.5 exactly there) and charges a crash. So only the safety stream
(safety reward -> safety GAE -> safety surrogate -> safety head) can teach the hardest legal brake.

Each case trains the recipe's DRS-PPO parts - the networks and :class:`~drs_torchrl.objectives.DualPPOLoss` of
``recipes/config/drs_ppo.yaml`` (``AlgorithmSpec``, ``make_drs_actor``), its
:class:`~drs_torchrl.training.updates.DualPPOUpdate` (reward scale, both GAEs, the risk-prioritised minibatches, the
projection), a TorchRL ``Collector`` - on the toy's budget, then measures the **safety head's own arg-max**
(``("agents", "logits_safe")`` under the action mask, not the mixed policy) on a fixed set of high-risk states
(risk >= ``tau_risk``, visited by a masked random driver on the evaluation episodes).

Positive cases (from chance to the hardest legal brake in > 90 % of those states, and a mean probability of it
above twice chance): alpha forced to 1 (the hybrid is the safety head), and the recipe's own alpha schedule
(:class:`~drs_torchrl.transforms.AlphaScheduler` with the yaml's ``alpha`` section). Negative controls (must stay
below both), under the recipe's schedule, each through the loss's public parts: the safety advantage pointed at the
task advantage (``set_keys``), the safety objective detached (a forward hook), the safety reward permuted across the
batch's alive agent-steps before the GAEs. Measured numbers, seeds and the command are
in ``docs/learner.md`` ("Safety-head ladder"); ``benchmarks/safety_head_ladder.py`` runs the seed sweep.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite
from torchrl.envs import Compose, Transform, TransformedEnv

from drs_torchrl.contract import Keys
from drs_torchrl.envs import BrakeOrCrashEnv, MaskedRandomPolicy
from drs_torchrl.envs.actions import ACTION_TABLE
from drs_torchrl.training import get_algorithm, seed_everything
from drs_torchrl.training.updates import DualPPOUpdate, make_optimizer
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
N_AGENTS, N_ENVS, STEPS = 2, 128, 8  # 1024 frames per iteration
ITERATIONS, EPOCHS, MINIBATCH, LR = 8, 5, 1024, 3e-3
EVAL_SEED, EVAL_ENVS, EVAL_STEPS = 123, 32, 100
ENV_KWARGS = {"reward_mode": "safety_only"}
HARDEST_BRAKE = int(ACTION_TABLE[:, 0].argmin())  # -5 m/s^2, no steering
BRAKES = torch.as_tensor((ACTION_TABLE[:, 0] < 0) & (ACTION_TABLE[:, 1] == 0))
THRESHOLD = 0.9  # share of the high-risk states whose safety arg-max is the hardest brake
#: and the safety head's mean probability of it, in multiples of chance (1 / number of legal actions): a head that
#: stays near uniform (the detached control) has an arg-max that is a coin flip shared by all states (it reached
#: 99.7 % of them at one iteration on seed 2), so the arg-max share alone does not tell it from a learned head
DECISIVE = 2.0
#: the suite's seed. In the 5-seed sweep (benchmarks/safety_head_ladder.py, docs/learner.md) the positive cases pass
#: on every seed (the slowest, seed 1, from iteration 5 of 8), the detached and shuffled controls fail on every seed,
#: the task-advantage control on 4 of 5 (seed 3 learns from the zero-reward task advantage: docs); seed 0 is one of
#: the majority in every case
SEEDS = (0,)


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class ConstantAlpha(Transform):
    """Writes ``alpha = value`` for every agent (shaped like the risk): forces the hybrid onto one head."""

    def __init__(self, value: float = 1.0, *, risk_key=Keys.risk, alpha_key=Keys.alpha) -> None:
        super().__init__(in_keys=[risk_key], out_keys=[alpha_key])
        self.value, self.risk_key, self.alpha_key = float(value), risk_key, alpha_key

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set(self.alpha_key, torch.full_like(tensordict.get(self.risk_key), self.value))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        risk = observation_spec[self.risk_key]
        observation_spec[self.alpha_key] = Bounded(self.value, self.value, shape=risk.shape, dtype=risk.dtype,
                                                   device=risk.device)
        return observation_spec


@functools.lru_cache(maxsize=None)
def recipe_config(seed: int, overrides: tuple[str, ...] = ()):
    """``recipes/config/drs_ppo.yaml`` composed by Hydra with the toy's budget: 128 envs x 8 steps per batch, GCN
    32-32 / MLP 64, Adam 3e-3, 5 epochs of one 1024-item (risk-prioritised) minibatch, gamma 0.99 per step, raw
    rewards. Everything else (alpha schedule, ratio mode, head weights, sampler, projection) is the recipe's own."""
    from hydra import compose, initialize_config_dir

    budget = [f"seed={seed}", "model.gcn_hidden=[32,32]", "model.mlp_hidden=[64]", "loss.gamma=0.99",
              "loss.gamma_per_second=null", "loss.reward_scale=1.0", f"optim.lr={LR}", f"optim.epochs={EPOCHS}",
              f"optim.minibatch_size={MINIBATCH}", f"collector.frames_per_batch={N_ENVS * STEPS}"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="drs_ppo", overrides=[*budget, *overrides])


def make_env(cfg, alpha: str, n_envs: int, seed: int) -> TransformedEnv:
    """The safety-only toy with the DCZ risk and ``alpha="one"`` (:class:`ConstantAlpha`) or ``"recipe"``
    (:class:`AlphaScheduler` with ``cfg.alpha``, the yaml's schedule)."""
    schedule = ConstantAlpha(1.0) if alpha == "one" else AlphaScheduler(**cfg.alpha)
    env = BrakeOrCrashEnv(n_envs=n_envs, n_agents=N_AGENTS, seed=seed, **ENV_KWARGS)
    return TransformedEnv(env, Compose(DCZRiskAnnotator(), schedule))


def make_collector(cfg, alpha: str, actor, *, seed: int, iterations: int) -> Collector:
    """TorchRL's ``Collector`` on the training env (``N_ENVS`` x ``STEPS`` frames per batch, no reset between
    batches), sampling from ``actor``."""
    frames = N_ENVS * STEPS
    return Collector(make_env(cfg, alpha, N_ENVS, seed), actor, frames_per_batch=frames,
                     total_frames=frames * iterations, auto_register_policy_transforms=False)


_STATES: dict[float, TensorDictBase] = {}


def high_risk_states(cfg) -> TensorDictBase:
    """The alive agent-steps with risk >= ``cfg.alpha.tau_risk`` (and a legal brake) that a masked random driver visits
    on the evaluation episodes: the fixed states on which the safety head is scored before and after training (built
    once; the safety head does not read alpha, so one set serves both alpha cases)."""
    tau = float(cfg.alpha.tau_risk)
    if tau not in _STATES:
        env = make_env(cfg, "recipe", EVAL_ENVS, EVAL_SEED)
        env.set_seed(EVAL_SEED)
        td = env.rollout(EVAL_STEPS, MaskedRandomPolicy(seed=EVAL_SEED), break_when_any_done=False)
        group = td.exclude("next").get("agents").reshape(-1)  # [E * T * A]
        keep = group.get("mask") & (group.get("risk").squeeze(-1) >= tau) & group.get("action_mask")[:, HARDEST_BRAKE]
        rows = group[keep]
        _STATES[tau] = TensorDict({"agents": rows.unsqueeze(-1)}, batch_size=rows.batch_size)  # [n] x 1 agent
    return _STATES[tau]


@torch.no_grad()
def safety_head_shares(actor, states: TensorDictBase) -> dict[str, float]:
    """On ``states``: the share of the safety head's masked arg-max that is the hardest brake / any brake, and the
    chance levels (mean share of legal actions that are the hardest brake / a brake)."""
    out = actor(states.clone())
    mask = out.get(Keys.action_mask)
    logits = out.get(Keys.logits_safe).masked_fill(~mask, float("-inf"))
    greedy = logits.argmax(-1)
    n_legal = mask.sum(-1).float()
    probs = torch.softmax(logits, -1)
    return {"hardest": float((greedy == HARDEST_BRAKE).float().mean()),
            "p_hardest": float(probs[..., HARDEST_BRAKE].mean()),
            "brake": float(BRAKES[greedy].float().mean()),
            "chance_hardest": float((1.0 / n_legal).mean()),
            "chance_brake": float(((mask & BRAKES).sum(-1) / n_legal).mean())}


# ---------------------------------------------------------------- negative controls (public parts of the loss)
SCRATCH_SAFETY_ADVANTAGE = ("agents", "safety_gae_unused")


def use_task_advantage(loss):
    """The safety surrogate reads the task advantage: ``set_keys(safety_advantage=<task advantage key>)``; the
    safety GAE (whose output key ``set_keys`` also moved there) writes to a scratch key instead, so it does not
    overwrite the task advantage."""
    loss.set_keys(safety_advantage=loss.tensor_keys.advantage)
    loss.safety_value_estimator.set_keys(advantage=SCRATCH_SAFETY_ADVANTAGE)
    return loss


def detach_safety_objective(loss):
    """A forward hook that detaches ``loss_objective_safe``: no gradient from the safety objective reaches the
    safety head (its entropy bonus and both critics train as before)."""

    def hook(module, args, out):
        out.set("loss_objective_safe", out.get("loss_objective_safe").detach())
        return out

    loss.register_forward_hook(hook)
    return loss


def shuffle_safety_reward(batch: TensorDictBase, generator: torch.Generator) -> TensorDictBase:
    """Permutes the batch's safety reward over its alive agent-steps (before the GAEs): same rewards, no link to the
    state or action that earned them."""
    key = ("next", *Keys.safety_reward)
    reward, alive = batch.get(key), batch.get(Keys.mask)
    live = reward[alive]
    reward = reward.clone()
    reward[alive] = live[torch.randperm(live.shape[0], generator=generator)]
    return batch.set(key, reward)


#: controls applied to the built loss / to every collected batch before the update
LOSS_CONTROLS = {"task_advantage": use_task_advantage, "detached": detach_safety_objective}
BATCH_CONTROLS = {"shuffled": shuffle_safety_reward}
CONTROLS = ("none", *LOSS_CONTROLS, *BATCH_CONTROLS)


def train(alpha: str, control: str = "none", *, seed: int = 0, iterations: int = ITERATIONS,
          hook=None) -> dict[str, object]:
    """Trains DRS-PPO on the safety-only toy and scores its safety head on the high-risk states before and after.

    ``alpha``: ``"one"`` or ``"recipe"`` (:func:`make_env`); ``control``: one of :data:`CONTROLS`; ``hook(out, batch,
    loss, actor)`` runs after every update. Returns ``init`` / ``final`` (:func:`safety_head_shares`), ``n_states``, ``logs`` (per-iteration update
    averages) and ``seconds``."""
    if control not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}, got {control!r}")
    start = time.perf_counter()
    cfg = recipe_config(seed)
    seed_everything(seed)
    spec = get_algorithm("drs_ppo")
    actor, modules = spec.build_policy(cfg)
    loss = spec.build_loss(cfg, actor, modules)
    if control in LOSS_CONTROLS:
        loss = LOSS_CONTROLS[control](loss)
    update = DualPPOUpdate(cfg, loss, make_optimizer(cfg, loss), modules)
    states = high_risk_states(cfg)
    init = safety_head_shares(actor, states)
    collector = make_collector(cfg, alpha, actor, seed=seed, iterations=iterations)
    generator = torch.Generator().manual_seed(seed)
    logs = []
    try:
        for batch in collector:
            if control in BATCH_CONTROLS:
                BATCH_CONTROLS[control](batch, generator)
            out = update(batch)
            if hook is not None:
                hook(out, batch, loss, actor)
            logs.append(out)
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    final = safety_head_shares(actor, states)
    return {"init": init, "final": final, "n_states": states.shape[0], "logs": logs,
            "seconds": time.perf_counter() - start}


def learned(result: dict) -> tuple[bool, bool]:
    """(arg-max criterion, probability criterion) of a :func:`train` result's final safety head."""
    final = result["final"]
    return final["hardest"] > THRESHOLD, final["p_hardest"] > DECISIVE * final["chance_hardest"]


def summary(result: dict) -> str:
    i, f = result["init"], result["final"]
    return (f"hardest-brake arg-max {100 * i['hardest']:.1f} % -> {100 * f['hardest']:.1f} % of {result['n_states']} "
            f"high-risk states (chance {100 * i['chance_hardest']:.1f} %), p_safe(hardest) {i['p_hardest']:.3f} -> "
            f"{f['p_hardest']:.3f}, any brake {100 * i['brake']:.1f} % -> {100 * f['brake']:.1f} % (chance "
            f"{100 * i['chance_brake']:.1f} %), {result['seconds']:.1f} s")


# ---------------------------------------------------------------- tests
def test_safety_only_mode_pays_only_the_hardest_brake_at_the_obstacle():
    env = BrakeOrCrashEnv(n_envs=32, n_agents=N_AGENTS, seed=EVAL_SEED, **ENV_KWARGS)
    td = env.rollout(100, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    reward, safety = td["next", "agents", "reward"].squeeze(-1), td["next", "agents", "safety_reward"].squeeze(-1)
    alive, action = td["agents", "mask"], td["agents", "action"]
    at_obstacle = td["agents", "observation", "node_mask"][..., N_AGENTS] & alive  # own obstacle present at t
    crashed = td["next", "agents", "info", "collided"]
    assert reward.abs().max() == 0.0  # no task signal at all
    paid = at_obstacle & (action == HARDEST_BRAKE)
    assert paid.any() and (at_obstacle & (action != HARDEST_BRAKE)).any()
    assert torch.all(safety[paid & ~crashed] == env.brake_reward)
    assert torch.all(safety[~paid & ~crashed] == 0.0)  # any other action, anywhere: nothing
    assert crashed.any() and torch.all(safety[crashed] < 0.0)  # a crash costs (the oracle never crashes: doctest)
    with pytest.raises(ValueError, match="reward_mode must be one of"):
        BrakeOrCrashEnv(reward_mode="safety")


def test_the_controls_do_what_they_say():
    """On one collected batch: the safety surrogate reads the task advantage (and the safety GAE still runs, into a
    scratch key); the detached safety objective carries no gradient while the safety entropy still does; the
    shuffled safety reward is a permutation of the alive entries, dead rows untouched."""
    cfg = recipe_config(0)
    seed_everything(0)
    spec = get_algorithm("drs_ppo")
    actor, modules = spec.build_policy(cfg)
    collector = make_collector(cfg, "recipe", actor, seed=0, iterations=1)
    batch = next(iter(collector))
    collector.shutdown()

    loss = use_task_advantage(spec.build_loss(cfg, actor, modules))
    keys = loss.tensor_keys
    assert keys.safety_advantage == keys.advantage
    td = loss.estimate_advantages(batch.clone())
    intact = spec.build_loss(cfg, actor, modules)
    ref = intact.estimate_advantages(batch.clone())
    assert torch.equal(td[keys.advantage], ref[intact.tensor_keys.advantage])  # the task GAE, not overwritten
    assert torch.equal(td[SCRATCH_SAFETY_ADVANTAGE], ref[intact.tensor_keys.safety_advantage])
    assert not torch.allclose(td[keys.advantage], td[SCRATCH_SAFETY_ADVANTAGE])

    loss = detach_safety_objective(spec.build_loss(cfg, actor, modules))
    out = loss(ref)
    assert float(out["loss_objective_safe"]) != 0.0 and not out["loss_objective_safe"].requires_grad
    assert out["loss_entropy_safe"].requires_grad and out["loss_objective_task"].requires_grad

    key, alive = ("next", *Keys.safety_reward), batch[Keys.mask]
    before = batch[key].clone()
    after = shuffle_safety_reward(batch, torch.Generator().manual_seed(0))[key]
    assert torch.equal(after[~alive], before[~alive])
    assert torch.equal(after[alive].sort(0).values, before[alive].sort(0).values)
    assert not torch.equal(after[alive], before[alive])


@pytest.mark.parametrize("alpha", ["one", "recipe"])
@pytest.mark.parametrize("seed", SEEDS)
def test_the_safety_head_learns_the_hardest_brake_on_its_own(alpha, seed):
    """From chance to the hardest legal brake at > 90 % of the high-risk states, alpha forced to 1 and under the
    recipe's schedule; only the safety reward can teach it (the task reward is 0)."""
    result = train(alpha, seed=seed)
    print(f"\n{alpha} seed {seed}: {summary(result)}")
    init = result["init"]
    assert init["hardest"] < THRESHOLD, summary(result)  # it starts below the criterion ...
    assert abs(init["p_hardest"] - init["chance_hardest"]) < 0.03, summary(result)  # ... at chance
    assert learned(result) == (True, True), summary(result)
    assert result["logs"][-1]["loss/proj_scale_safe"] == pytest.approx(1.0)  # the projection did not hold it


@pytest.mark.parametrize("control", ["task_advantage", "detached", "shuffled"])
@pytest.mark.parametrize("seed", SEEDS)
def test_the_negative_controls_do_not_learn_it(control, seed):
    """Under the recipe's alpha schedule and the same budget, each broken safety stream stays below the criterion."""
    result = train("recipe", control, seed=seed)
    print(f"\n{control} seed {seed}: {summary(result)}")
    assert learned(result) == (False, False), summary(result)
