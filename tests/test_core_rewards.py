"""The reward definition: task terms, and a safety reward that pays for avoiding, never for approaching."""

import numpy as np
import pytest

from drs_torchrl.envs import rewards as R
from drs_torchrl.envs.actions import ACTION_TABLE
from drs_torchrl.envs.core import MASCSSimulation


def _task(**kw):
    base = dict(collided=np.array([False]), speed=np.array([10.0]), v_des=10.0, front_gap=np.array([np.inf]),
                lon_accel=np.zeros(1), lat_accel=np.zeros(1))
    base.update(kw)
    return float(R.task_reward(**base)[0])


def test_task_reward_terms():
    assert _task() == pytest.approx(R.W_VEL)  # at the desired speed, free road, no acceleration
    assert _task(collided=np.array([True])) == -R.C0
    assert _task(speed=np.array([5.0])) == pytest.approx(R.W_VEL * 0.5)
    # following distance: 0 beyond D_MAX, a penalty growing as the gap shrinks, capped
    assert _task(front_gap=np.array([60.0])) == pytest.approx(R.W_VEL)
    near = [_task(front_gap=np.array([d])) for d in (40.0, 10.0, 2.0, 0.1)]
    assert all(a > b for a, b in zip(near, near[1:]))
    assert near[-1] == pytest.approx(R.W_VEL - R.W_DIST * R.R_DIST_MAX)
    # comfort: harsher braking and lateral acceleration cost more
    assert _task(lon_accel=np.array([-4.0])) < _task(lon_accel=np.array([-1.0])) < _task()
    assert _task(lat_accel=np.array([3.0])) < _task(lat_accel=np.array([1.0]))


def test_avoidance_reward_sign():
    gap, closing = np.array([8.0]), np.array([6.0])
    away = R.avoid_reward(gap, closing, obstacle_lat=np.array([0.6]), steer=np.array([-0.1]))  # obstacle left, steer right
    toward = R.avoid_reward(gap, closing, obstacle_lat=np.array([0.6]), steer=np.array([0.1]))
    ahead = R.avoid_reward(gap, closing, obstacle_lat=np.array([0.0]), steer=np.array([0.1]))
    straight = R.avoid_reward(gap, closing, obstacle_lat=np.array([0.6]), steer=np.array([0.0]))
    assert away[0] > 0 > toward[0] and ahead[0] > 0 and straight[0] == 0
    # no reward for steering when not closing in, or when nothing is ahead
    assert R.avoid_reward(gap, np.array([-2.0]), np.array([0.6]), np.array([-0.1]))[0] == 0
    assert R.avoid_reward(np.array([np.inf]), closing, np.array([0.6]), np.array([-0.1]))[0] == 0
    # closer and faster approaches weigh more (exp(-d/lambda) * closing speed)
    assert R.avoid_reward(np.array([4.0]), closing, np.array([0.6]), np.array([-0.1]))[0] > away[0]
    assert away[0] == pytest.approx(np.exp(-8.0 / R.LAMBDA) * 6.0 * min(0.1 / R.DELTA0, 1.0))


def test_braking_reward_sign():
    gap, ttc = np.array([5.0]), np.array([1.5])
    brake = R.brake_reward(gap, ttc, accel=np.array([-4.0]))
    assert brake[0] == pytest.approx(np.exp(-0.5) / (1.5 + R.EPS))
    assert R.brake_reward(gap, ttc, np.array([3.0]))[0] == 0  # accelerating at the obstacle earns nothing
    assert R.brake_reward(gap, np.array([np.inf]), np.array([-4.0]))[0] == 0
    assert R.brake_reward(gap, np.array([R.TTC_HORIZON + 1]), np.array([-4.0]))[0] == 0
    assert R.brake_reward(gap, np.array([0.5]), np.array([-4.0]))[0] > brake[0]  # more urgent, more reward
    with pytest.raises(ValueError, match="unknown safety reward kind"):
        R.safety_reward(np.zeros(1), "dodge", gap=gap)


def test_safety_reward_in_the_env_pays_for_evasion():
    """LVEB: just behind the braking lead, steering away earns a safety bonus on top of the task reward."""
    steer_left = int(np.flatnonzero(ACTION_TABLE[:, 1] > 0)[-1])
    steer_right = int(np.flatnonzero(ACTION_TABLE[:, 1] < 0)[-1])
    sim = MASCSSimulation("lveb", n_av=1, horizon=60, lead_gap=(12.0, 12.0), brake_time=(0.5, 0.5))
    try:
        for seed in range(4):
            obs = sim.reset(seed=seed)
            for _ in range(12):  # until the lead is braking and the gap is closing
                obs = sim.step(np.zeros(1, dtype=np.int64)).obs
            a = steer_left if obs["action_mask"][0, steer_left] else steer_right
            r = sim.step(np.array([a]))
            assert r.safety_reward[0] > r.reward[0]
            r = sim.step(np.array([0]))
            assert r.safety_reward[0] == pytest.approx(r.reward[0])  # no steering, no avoidance bonus
    finally:
        sim.close()


def test_braking_reward_in_the_env():
    """IJ: braking while the group is crossing ahead earns the braking bonus; holding earns none."""
    sim = MASCSSimulation("ij", n_av=1, horizon=110)
    try:
        obs = sim.reset(seed=2)
        bonus = []
        for _ in range(110):
            r = sim.step(np.array([0]))
            assert r.safety_reward[0] == pytest.approx(r.reward[0])  # no braking, no bonus
            if sim._variant["state"]["t0"] is not None and sim.time_to_arrival(4.2) < 2.5:
                break
        for _ in range(20):
            r = sim.step(np.array([10]) if r.obs["action_mask"][0, 10] else np.array([0]))
            bonus.append(r.safety_reward[0] - r.reward[0])
            if not sim.alive.any():
                break
        assert max(bonus) > 0.3 and min(bonus) >= 0
    finally:
        sim.close()


def test_avoid_plus_brake_safety_reward_pays_braking_at_the_lead():
    """``safety_reward="avoid+brake"`` (beyond the paper) pays braking towards a braking lead in LVEB, where the
    paper's avoidance term pays only steering; the default keeps the scenario's kind."""
    from drs_torchrl.envs.actions import ACTION_TABLE
    from drs_torchrl.envs.core import MASCSSimulation

    brake = int(np.flatnonzero((ACTION_TABLE[:, 0] == -4.0) & (ACTION_TABLE[:, 1] == 0.0))[0])
    extra = {}
    for kind in (None, "avoid+brake"):
        sim = MASCSSimulation("lveb", n_av=2, safety_reward=kind, brake_time=(1.0, 1.0), decision_interval=5)
        try:
            assert sim.safety_kind == (kind or "avoid")
            obs, total = sim.reset(seed=3), 0.0
            for k in range(12):
                act = np.where(obs["action_mask"][:, brake], brake, 0) if k >= 2 else np.zeros(2, dtype=np.int64)
                res = sim.step(act)
                obs, total = res.obs, total + float((res.safety_reward - res.reward).sum())
            extra[kind] = total
        finally:
            sim.close()
    assert extra[None] == 0.0  # straight braking earns no avoidance reward
    assert extra["avoid+brake"] > 1.0
    with pytest.raises(ValueError, match="safety_reward"):
        MASCSSimulation("lveb", safety_reward="swerve")


def test_brake_a0_ranks_the_hardest_brake_above_a_gentler_one_in_the_env():
    """``brake_a0`` (issue 31): with the default A0 = 4 the braking term pays -4 m/s^2 as much as -5 (and comfort
    then prefers -4); with ``brake_a0=5`` (the hardest legal brake) a -4 step earns 4/5 of a -5 step's term."""
    bonuses = {}
    for a0 in (R.A0, 5.0):
        sim = MASCSSimulation("ij", n_av=1, horizon=110, brake_a0=a0)
        try:
            sim.reset(seed=2)
            for _ in range(110):
                r = sim.step(np.array([0]))
                if sim._variant["state"]["t0"] is not None and sim.time_to_arrival(4.2) < 2.5:
                    break
            steps = []
            for k in range(20):
                action = 9 if k % 2 == 0 else 10  # -4, then -5 m/s^2 (ACTION_TABLE), where legal
                r = sim.step(np.array([action]) if r.obs["action_mask"][0, action] else np.array([0]))
                steps.append((action, r.safety_reward[0] - r.reward[0]))
                if not sim.alive.any():
                    break
            bonuses[a0] = steps
        finally:
            sim.close()
    assert ACTION_TABLE[9][0] == -4.0 and ACTION_TABLE[10][0] == -5.0
    fired = [(a, b4, b5) for (a, b4), (_, b5) in zip(bonuses[R.A0], bonuses[5.0]) if b4 > 1e-3]
    assert {a for a, _, _ in fired} == {9, 10}, "the braking term must fire on both brakes"
    for action, b4, b5 in fired:
        # -4 earns 4/5 of the term instead of a saturated -4/4; -5 saturates both
        assert b5 == pytest.approx(0.8 * b4 if action == 9 else b4, rel=1e-4)
    with pytest.raises(ValueError, match=r"brake_a0=0 is invalid.*e.g. 5"):
        MASCSSimulation("ij", n_av=1, brake_a0=0)
