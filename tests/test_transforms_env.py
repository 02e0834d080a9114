"""DCZRiskAnnotator and AlphaScheduler on the real MASCS environments (libsumo): specs, hazards, workers, replay."""

import functools

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from drs_torchrl.contract import EVENT_NAMES, N_ACTIONS, Keys
from drs_torchrl.envs import SCENARIOS, EnvFactory, MaskedRandomPolicy, make_env
from drs_torchrl.envs.scenarios import SCENARIO_CLASSES
from drs_torchrl.transforms import AlphaScheduler, DCZRiskAnnotator

W0 = 0.1
#: the hazard event each scenario is built around
HAZARD_EVENT = {"lveb": "lead_braking", "opi": "ped_on_road", "rpc": "cut_in", "ij": "ped_on_road"}


def _transforms():
    return [DCZRiskAnnotator(ttc_mask_threshold=1.2), AlphaScheduler(alpha0=0.8, tau_risk=0.5)]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_check_env_specs_and_random_rollout(scenario):
    env = make_env(scenario, n_av=2, seed=0, horizon=30, transforms=_transforms())
    try:
        check_env_specs(env)
        spec = env.observation_spec
        assert spec[Keys.risk].shape == (2, 1) and spec[Keys.events].shape == (2, len(EVENT_NAMES))
        td = env.rollout(30, MaskedRandomPolicy(seed=1), break_when_any_done=False)
    finally:
        env.close()
    nxt = td["next"]
    risk, alpha = nxt[Keys.risk], nxt[Keys.alpha]
    assert torch.isfinite(risk).all() and (risk >= W0 - 1e-6).all() and (risk <= 1.0).all()
    torch.testing.assert_close(alpha, torch.where(risk >= 0.5, 0.8, 0.2))
    assert nxt[Keys.events].dtype == torch.bool
    assert nxt[Keys.action_mask].any(-1).all()  # constraint (e) never leaves an agent without a legal action


def test_four_avs_work():
    env = make_env("lveb", n_av=4, seed=0, horizon=10, transforms=_transforms())
    try:
        check_env_specs(env)
        td = env.rollout(10, MaskedRandomPolicy(seed=0))
    finally:
        env.close()
    assert td["next", *Keys.risk].shape[-2:] == (4, 1)


def _hold_episode(env, seed, horizon, n_av=2):
    """Every AV keeps its speed (action 0, the hazard plays out); per-step risk/events and the first collision."""
    td = env.reset(seed=seed)
    risks, events, collision = [td[Keys.risk][:, 0].clone()], [td[Keys.events].clone()], None
    for t in range(horizon):
        td[Keys.action] = torch.zeros(n_av, dtype=torch.long)
        td = env.step(td)
        nxt = td["next"]
        risks.append(nxt[Keys.risk][:, 0].clone())
        events.append(nxt[Keys.events].clone())
        collided = nxt[(*Keys.info, "collided")]
        if collision is None and collided.any():
            collision = (t + 1, int(collided.float().argmax()))
            break
        if nxt["done"].all():
            break
        td = step_mdp(td)
    return torch.stack(risks), torch.stack(events), collision


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_risk_is_high_before_the_hazard_and_at_the_floor_in_free_driving(scenario):
    horizon = SCENARIO_CLASSES[scenario].hazard_steps
    env = make_env(scenario, n_av=2, horizon=horizon, transforms=[DCZRiskAnnotator()])
    crashes = 0
    try:
        for seed in range(5):
            risk, events, collision = _hold_episode(env, seed, horizon)
            assert torch.isfinite(risk).all() and (risk >= W0 - 1e-6).all() and (risk <= 1).all()
            at_reset = risk[0].tolist()
            assert at_reset == pytest.approx([W0, W0]), f"{scenario} seed {seed}: risk {at_reset} at reset"
            if collision is None:
                continue
            crashes += 1
            t_c, av = collision
            warn = (risk[:, av] >= 0.5).nonzero()
            assert len(warn), f"{scenario} seed {seed}: AV {av} crashed at step {t_c} without any risk warning"
            lead_time = (t_c - int(warn[0])) * 0.1
            assert lead_time >= 1.0, f"{scenario} seed {seed}: risk rose only {lead_time:.1f} s before the crash"
            k = EVENT_NAMES.index(HAZARD_EVENT[scenario])
            assert events[:t_c, av, k].any(), f"{scenario} seed {seed}: no {HAZARD_EVENT[scenario]} event"
            # free driving before the hazard: the risk sits at the floor until shortly before the warning
            calm = risk[: max(int(warn[0]) - 10, 1), av]
            assert (calm <= W0 + 1e-6).float().mean() >= 0.8, f"{scenario} seed {seed}: risk above the floor early"

    finally:
        env.close()
    assert crashes >= 2, f"{scenario}: the keep-speed AV crashed in only {crashes} of 5 episodes"


def test_lveb_free_driving_stays_at_the_floor():
    # the lead never brakes within the episode: plain car following at a common speed
    env = make_env("lveb", n_av=2, horizon=60, brake_time=(100.0, 100.0), transforms=[DCZRiskAnnotator()])
    try:
        for seed in range(3):
            risk, events, collision = _hold_episode(env, seed, 60)
            assert collision is None
            assert (risk <= W0 + 1e-6).float().mean() >= 0.95, risk.max(0)
            assert not events[..., EVENT_NAMES.index("lead_braking")].any()
    finally:
        env.close()


def test_parallel_env_workers_and_offline_forward_on_a_replay_batch():
    factory = EnvFactory("lveb", n_av=2, horizon=40, transform_factories=(
        functools.partial(DCZRiskAnnotator, ttc_mask_threshold=1.2), AlphaScheduler))
    env = ParallelEnv(2, factory, mp_start_method="spawn")
    try:
        env.set_seed(3)
        td = env.rollout(25, MaskedRandomPolicy(seed=0), break_when_any_done=False)
    finally:
        env.close()
    nxt = td["next"]
    assert nxt[Keys.risk].shape == (2, 25, 2, 1) and nxt[Keys.alpha].shape == (2, 25, 2, 1)
    assert (nxt[Keys.risk] > W0).any(), "no interaction at all in 2 x 25 random steps"
    # offline: a replay-buffer sample recomputed by forward equals what the workers wrote online
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(nxt.reshape(-1).exclude(Keys.alpha))
    batch = rb.sample(16)
    online = batch.select(Keys.risk, Keys.ttc, Keys.pet, Keys.events).clone()
    offline = AlphaScheduler()(DCZRiskAnnotator()(batch.exclude(Keys.risk, Keys.ttc, Keys.pet, Keys.events)))
    for key in (Keys.risk, Keys.ttc, Keys.pet, Keys.events):
        torch.testing.assert_close(offline[key], online[key])
    torch.testing.assert_close(offline[Keys.alpha], torch.where(offline[Keys.risk] >= 0.5, 0.8, 0.2))
    assert batch[Keys.action_mask].shape[-1] == N_ACTIONS


def test_constraint_e_as_its_own_transform_gives_the_same_rollout():
    from drs_torchrl.transforms import LowTTCActionMask

    runs = []
    for transforms in ([DCZRiskAnnotator(ttc_mask_threshold=1.2)], [DCZRiskAnnotator(), LowTTCActionMask(1.2)]):
        env = make_env("lveb", n_av=2, seed=0, horizon=60, transforms=transforms)
        try:
            runs.append(env.rollout(60, MaskedRandomPolicy(seed=1), break_when_any_done=False))
        finally:
            env.close()
    a, b = runs
    assert not a[Keys.action_mask].all()  # constraint (e) fired in this episode
    for key in (Keys.action_mask, Keys.action, Keys.risk, ("next", *Keys.action_mask), ("next", *Keys.reward)):
        assert torch.equal(a[key], b[key]), key
