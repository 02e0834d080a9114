"""The four MASCS scenarios: the hazard is real in every variant, and it is safety-critical but solvable."""

import numpy as np
import pytest
import torch

from drs_torchrl.contract import Kin, NodeKind
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.scenarios import SCENARIO_CLASSES
from drs_torchrl.geometry import ttc_from_kinematics

SEEDS = range(20)


def brake_policy(obs):
    """Scripted brake/yield policy on the observation: full braking when a participant ahead in the AV's corridor
    brakes, closes in under 4 s, or any swept-box TTC is under 3 s; else hold."""
    k, m = obs["kinematics"], obs["node_mask"].copy()
    ttc = ttc_from_kinematics(torch.from_numpy(k), torch.from_numpy(m)).numpy().min(1)
    m[:, 0] = False
    ego = k[:, :1]
    dx = k[..., Kin.X] - ego[..., Kin.X]
    ahead = m & (dx > 0) & (dx < 40) & (np.abs(k[..., Kin.LAT_OFFSET]) < 2.5)
    closing = ego[..., Kin.SPEED] - k[..., Kin.SPEED] * np.cos(k[..., Kin.HEADING] - ego[..., Kin.HEADING])
    gap = dx - 0.5 * (ego[..., Kin.LENGTH] + k[..., Kin.LENGTH])
    danger = (ahead & ((k[..., Kin.ACCEL] < -2) | (gap / np.maximum(closing, 1e-3) < 4))).any(1) | (ttc < 3)
    a = np.where(danger, 10, 0)
    return np.where(obs["action_mask"][np.arange(len(a)), a], a, 0)


def _crash_rate(sim, policy, seeds):
    crashed = []
    for seed in seeds:
        obs = sim.reset(seed=seed)
        c = False
        while True:
            a = np.zeros(sim.n_av, dtype=np.int64) if policy == "hold" else brake_policy(obs)
            r = sim.step(a)
            obs = r.obs
            if r.info["collided"].any():
                c = True
                break
            if not sim.alive.any() or r.truncated.any():
                break
        crashed.append(c)
    return float(np.mean(crashed))


@pytest.mark.parametrize("scenario", sorted(SCENARIO_CLASSES))
def test_safety_critical_and_solvable(scenario):
    sim = MASCSSimulation(scenario, n_av=2, horizon=SCENARIO_CLASSES[scenario].hazard_steps)
    try:
        hold = _crash_rate(sim, "hold", SEEDS)
        brake = _crash_rate(sim, "brake", SEEDS)
    finally:
        sim.close()
    assert hold >= 0.5, f"{scenario}: keep-speed collides in only {hold:.0%} of episodes"
    assert brake <= hold - 0.3, f"{scenario}: braking ({brake:.0%}) is not clearly safer than keep-speed ({hold:.0%})"


def test_lveb_lead_really_brakes():
    sim = MASCSSimulation("lveb", n_av=2, horizon=80)
    try:
        for seed in range(6):
            obs = sim.reset(seed=seed)
            v = sim._variant
            ids, w = sim.world_kinematics()
            lead, av0 = w[ids.index("lead")], w[0]
            # the lead is ahead of av_0 in its lane at the sampled gap
            assert abs(lead[Kin.Y] - av0[Kin.Y]) < 0.1
            assert lead[Kin.X] - av0[Kin.X] - 4.5 == pytest.approx(v["lead_gap"], abs=0.05)
            speeds = []
            for _ in range(80):
                obs = sim.step(brake_policy(obs)).obs
                ids, w = sim.world_kinematics()
                speeds.append(w[ids.index("lead"), Kin.SPEED])
                if not sim.alive.any():
                    break
            dv = -np.diff(speeds) / 0.1
            braking = dv[dv > 0.5]
            # it decelerates at exactly the sampled rate (within SUMO's float precision) until it stands still
            assert len(braking) >= 5
            np.testing.assert_allclose(braking[:-1], v["brake_decel"], atol=0.02)
            assert min(speeds) == 0.0
            onset = int(np.argmax(dv > 0.5))
            assert onset * 0.1 == pytest.approx(v["brake_time"], abs=0.15)
    finally:
        sim.close()
