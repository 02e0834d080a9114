"""Reference drivers on the real env: the scripted look-ahead rule and SUMO's own driver model."""

import numpy as np
import pytest
import torch

from drs_torchrl.contract import Keys
from drs_torchrl.envs import make_env
from drs_torchrl.envs.core import MASCSSimulation, eval_seeds
from drs_torchrl.envs.reference import HoldPolicy, LookAheadDriver
from drs_torchrl.envs.scenarios import SCENARIO_CLASSES
from drs_torchrl.evaluation import evaluate_policy

N_SEEDS = 6
#: mean AV speed floors (m/s), about 80 % of what each driver measured on these seeds and horizons (scripted
#: 10.8 / 9.35, sumo 12.1 / 9.55 m/s on LVEB / OPI)
FLOOR = {("scripted", "lveb"): 9.0, ("scripted", "opi"): 7.5, ("sumo", "lveb"): 10.0, ("sumo", "opi"): 8.0}


@pytest.mark.parametrize("scenario", ["lveb", "opi"])
@pytest.mark.parametrize("driver", ["scripted", "sumo"])
def test_reference_driver_is_safe_and_brisk(driver, scenario):
    h = SCENARIO_CLASSES[scenario].hazard_steps + 40
    env = make_env(scenario, n_av=2, horizon=h, **({"av_driver": "sumo"} if driver == "sumo" else {}))
    try:
        policy = LookAheadDriver.for_scenario(scenario) if driver == "scripted" else HoldPolicy()
        res = evaluate_policy(env, policy, episodes=N_SEEDS, progress=False)
    finally:
        env.close()
    assert res.summary["cr"] == 0.0, f"{driver} collides on {scenario}: {res.episodes['cr'].tolist()}"
    assert res.summary["off_road"] == 0.0
    assert res.summary["as"] >= FLOOR[driver, scenario], res.summary


def test_scripted_rule_respects_the_mask_and_batches():
    drv = LookAheadDriver.for_scenario("lveb")
    env = make_env("lveb", n_av=2, horizon=30)
    try:
        td = env.reset(seed=eval_seeds("lveb", 1)[0])
        td = drv(td)
        a = td[Keys.action]
        assert a.shape == (2,) and a.dtype == torch.int64
        assert td[Keys.action_mask].gather(-1, a[:, None]).all()
        # a mask allowing only hard braking and hold: the rule never picks an illegal action
        mask = torch.zeros(3, 2, 23, dtype=torch.bool)
        mask[..., [0, 10]] = True
        batch = td.expand(3).clone()
        batch.set(Keys.action_mask, mask)
        out = drv(batch)[Keys.action]
        assert out.shape == (3, 2) and set(out.flatten().tolist()) <= {0, 10}
    finally:
        env.close()


def test_sumo_driver_really_moves_the_avs():
    """Under av_driver='sumo' the hold action changes nothing: SUMO slows av_0 down behind the braking lead (the
    bicycle model would keep its speed), within the AV's braking limit, and the AVs' poses come from SUMO."""
    sim = MASCSSimulation("lveb", n_av=2, horizon=80, av_driver="sumo")
    try:
        for seed in range(3):
            sim.reset(seed=seed)
            v0 = sim._av[0, 3]
            speeds, acc = [], []
            for _ in range(80):
                r = sim.step(np.zeros(2, dtype=np.int64))
                speeds.append(r.info["speed"][0])
                acc.append(r.info["lon_accel"][0])
                if not sim.alive[0]:
                    break
                fx, fy = sim.api.vehicle.getPosition("av_0")
                x, y, psi = sim._av[0, :3]  # box centre = SUMO's front bumper - half a length along the heading
                assert fx - 0.5 * sim._av_len[0] * np.cos(psi) == pytest.approx(x, abs=1e-6)
                assert fy - 0.5 * sim._av_len[0] * np.sin(psi) == pytest.approx(y, abs=1e-6)
            assert not r.info["collided"].any()
            assert min(speeds) < v0 - 3.0, f"seed {seed}: av_0 never slowed down ({min(speeds):.1f} vs {v0:.1f})"
            assert min(acc) >= -5.0 - 1e-3, f"seed {seed}: SUMO braked harder than the AV may ({min(acc):.2f})"
    finally:
        sim.close()
    # the bicycle model with the same hold actions keeps the speed
    sim2_speeds = []
    sim = MASCSSimulation("lveb", n_av=2, horizon=80)
    try:
        sim.reset(seed=0)
        v0 = sim._av[0, 3]
        for _ in range(20):
            sim2_speeds.append(sim.step(np.zeros(2, dtype=np.int64)).info["speed"][0])
        assert np.allclose(sim2_speeds, v0)
    finally:
        sim.close()


def test_av_driver_is_validated():
    with pytest.raises(ValueError, match="av_driver"):
        MASCSSimulation("lveb", n_av=2, av_driver="human")
