"""The four MASCS scenarios: the hazard is real in every variant, and it is safety-critical but solvable."""

import numpy as np
import pytest
import torch

from drs_torchrl.contract import Kin, NodeKind
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.reference import LookAheadDriver
from drs_torchrl.envs.scenarios import PRESETS, SCENARIO_CLASSES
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
    look = LookAheadDriver.for_scenario(sim.scenario.name)
    for seed in seeds:
        obs = sim.reset(seed=seed)
        c = False
        while True:
            if policy == "hold":
                a = np.zeros(sim.n_av, dtype=np.int64)
            elif policy == "lookahead":
                a = look.act_numpy(obs["kinematics"], obs["node_mask"], obs["action_mask"])
            else:
                a = brake_policy(obs)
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
    """Keep-speed crashes in most variants; the look-ahead rule (observation only) in none of these 20 (measured
    over 200 training seeds in docs/scenarios.md: 0 % in all four); the cruder brake policy is clearly safer than
    keep-speed."""
    sim = MASCSSimulation(scenario, n_av=2, horizon=SCENARIO_CLASSES[scenario].hazard_steps)
    try:
        hold = _crash_rate(sim, "hold", SEEDS)
        look = _crash_rate(sim, "lookahead", SEEDS)
        brake = _crash_rate(sim, "brake", SEEDS)
    finally:
        sim.close()
    assert hold >= 0.5, f"{scenario}: keep-speed collides in only {hold:.0%} of episodes"
    assert look <= 0.05, f"{scenario}: the look-ahead rule collides in {look:.0%} of episodes"
    assert brake <= hold - 0.3, f"{scenario}: braking ({brake:.0%}) is not clearly safer than keep-speed ({hold:.0%})"


def test_lveb_paper_preset_needs_an_instant_reaction():
    """The earlier LVEB ranges (PRESETS['paper']): even a full brake 0.5 s after the lead's onset crashes often;
    with the calibrated defaults it never does on these seeds."""
    def oracle(sim, seeds, tau=0.5):
        crashed = 0
        for seed in seeds:
            obs = sim.reset(seed=seed)
            while True:
                on = sim._variant["state"]["phase"] != "cruise"
                late = on and sim.t * sim.step_length >= sim._variant["brake_time"] + tau - 1e-9
                a = np.full(sim.n_av, 10 if late else 0)
                a = np.where(obs["action_mask"][np.arange(sim.n_av), a], a, 0)
                r = sim.step(a)
                obs = r.obs
                if r.info["collided"].any():
                    crashed += 1
                    break
                if not sim.alive.any() or r.truncated.any():
                    break
        return crashed / len(seeds)

    h = SCENARIO_CLASSES["lveb"].hazard_steps
    sim = MASCSSimulation("lveb", n_av=2, horizon=h, **PRESETS["paper"]["lveb"])
    try:
        paper = oracle(sim, range(12))
    finally:
        sim.close()
    sim = MASCSSimulation("lveb", n_av=2, horizon=h)
    try:
        calibrated = oracle(sim, range(12))
    finally:
        sim.close()
    assert paper >= 0.25 and calibrated == 0.0, (paper, calibrated)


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


def _run_hold(sim, seed, steps):
    """Hold for ``steps``; yields (ids, world kinematics) after every step."""
    sim.reset(seed=seed)
    for _ in range(steps):
        sim.step(np.zeros(sim.n_av, dtype=np.int64))
        yield sim.world_kinematics()
        if not sim.alive.any():
            return


def test_opi_pedestrian_emerges_from_behind_parked_cars():
    sim = MASCSSimulation("opi", n_av=2, horizon=110, obs_mode="local")
    try:
        for seed in range(5):
            obs = sim.reset(seed=seed)
            ids, w = sim.world_kinematics()
            parked = [i for i in ids if i.startswith("parked_")]
            assert len(parked) == sim._variant["n_parked"] >= 4
            px = w[[ids.index(p) for p in parked], Kin.X]
            ped = w[ids.index("ped_0")]
            front = px.max() + 2.25  # front bumper of the last parked car
            assert front < ped[Kin.X] < front + 5  # the pedestrian waits just beyond it
            # hidden from both AVs at the start: its line of sight is blocked by the parked row
            assert not (obs["kinematics"][..., Kin.KIND] == NodeKind.PED).any()
            entered = False
            for ids, w in _run_hold(sim, seed, 110):
                if "ped_0" in ids:
                    p = w[ids.index("ped_0")]
                    entered |= bool(p[Kin.ON_ROAD]) and 199.0 < p[Kin.X] < 203.0
                if entered:
                    break
            assert entered, f"seed {seed}: the pedestrian never stepped onto the carriageway"
    finally:
        sim.close()


def test_rpc_parked_car_really_cuts_in():
    sim = MASCSSimulation("rpc", n_av=2, horizon=90)
    try:
        for seed in range(5):
            y0 = None
            cut = False
            for ids, w in _run_hold(sim, seed, 90):
                c = w[ids.index("parked_0")]
                y0 = c[Kin.Y] if y0 is None else y0
                if c[Kin.Y] > -5.2 and c[Kin.SPEED] > 1.0:  # on the right driving lane (centre -4.8), moving
                    av = w[w[:, Kin.KIND] == NodeKind.AV]
                    # an AV approaches from behind in that lane when it happens
                    assert ((c[Kin.X] - av[:, Kin.X] > 0) & (c[Kin.X] - av[:, Kin.X] < 40)).any()
                    cut = True
                    break
            assert y0 is not None and y0 < -7.0 and cut, f"seed {seed}: no cut-in"
    finally:
        sim.close()


def test_ij_group_really_crosses():
    """After the trigger every pedestrian of the group walks towards the road, and the group (at least two of them)
    steps onto the carriageway on the crossing (the AVs yield by braking; SUMO pedestrians still wait at the kerb
    for a vehicle about to pass, so not necessarily all of them make it within the window)."""
    sim = MASCSSimulation("ij", n_av=2, horizon=120)
    try:
        for seed in range(5):
            obs = sim.reset(seed=seed)
            n = sim._variant["n_peds"]
            assert 3 <= n <= 5
            ids, w = sim.world_kinematics()
            y0 = np.array([w[ids.index(f"ped_{k}"), Kin.Y] for k in range(n)])
            on_road = np.zeros(n, dtype=bool)
            north = np.zeros(n)
            for _ in range(120):
                obs = sim.step(brake_policy(obs)).obs
                ids, w = sim.world_kinematics()
                for k in range(n):
                    if f"ped_{k}" in ids:
                        p = w[ids.index(f"ped_{k}")]
                        on_road[k] |= bool(p[Kin.ON_ROAD]) and 3.0 < p[Kin.X] < 8.0
                        north[k] = max(north[k], p[Kin.Y] - y0[k])
            assert sim._variant["state"]["t0"] is not None
            assert (north > 2.0).all(), f"seed {seed}: not every pedestrian set off ({north.round(1)})"
            assert on_road.sum() >= 2, f"seed {seed}: only {on_road.sum()} of {n} pedestrians entered the road"
    finally:
        sim.close()


@pytest.mark.parametrize("scenario", sorted(SCENARIO_CLASSES))
def test_every_range_is_randomised_within_bounds(scenario):
    """Each seed draws a new variant: every sampled range parameter varies across seeds and stays in its range."""
    sc = SCENARIO_CLASSES[scenario]()
    variants = [sc.sample(np.random.default_rng(s), 2) for s in range(12)]
    sampled = [k for k in sc.defaults if k in variants[0]]
    assert len(sampled) >= 4
    for k in sampled:
        lo, hi = sc.defaults[k]
        vals = np.array([v[k] for v in variants], dtype=float)
        assert ((vals >= lo) & (vals <= hi)).all(), k
        assert len(np.unique(vals)) > 1, f"{scenario}.{k} never varies"
    starts = {tuple(np.round([p.pos for p in v.av], 3)) for v in variants}
    assert len(starts) == len(variants)  # AV start positions differ from seed to seed
    # fixed ranges pin the variant
    pinned = SCENARIO_CLASSES[scenario](**{k: (sc.defaults[k][0],) * 2 for k in sampled})
    vals = {tuple(pinned.sample(np.random.default_rng(s), 2)[k] for k in sampled) for s in range(3)}
    assert len(vals) == 1
