"""What the core adds beyond the paper to make the problem learnable: acceleration and lane-offset node features,
the lateral-safety constraint (f), and the decision interval (action repeat). Real SUMO, short episodes."""

import numpy as np
import pytest

from drs_torchrl.contract import INFO_FIELDS, Kin, NodeFeat, NodeKind
from drs_torchrl.envs.actions import ACTION_TABLE, HOLD, STEER_ACTIONS
from drs_torchrl.envs.core import LANE_CHANGE_COOLDOWN, PAPER_CONSTRAINTS, MASCSSimulation, _nearest_legal

LEFT = [a for a in STEER_ACTIONS if ACTION_TABLE[a, 1] > 0]
RIGHT = [a for a in STEER_ACTIONS if ACTION_TABLE[a, 1] < 0]


def test_acceleration_feature_shows_the_lead_braking():
    sim = MASCSSimulation("lveb", n_av=1, horizon=40, brake_time=(1.0, 1.0), brake_decel=(8.0, 8.0), lead_gap=(40.0, 40.0))
    try:
        obs = sim.reset(seed=0)
        seen = []
        for _ in range(20):
            obs = sim.step(np.array([HOLD])).obs
            ids, world = sim.world_kinematics()
            lead_row = ids.index("lead")
            # the lead is the first BV node of the view; its feature is its acceleration / 10 m/s^2 (clipped)
            k = obs["kinematics"][0]
            j = int(np.flatnonzero((np.abs(k[:, Kin.X] - world[lead_row, Kin.X]) < 1e-3) & (k[:, Kin.KIND] == NodeKind.BV))[0])
            seen.append(obs["nodes"][0, j, NodeFeat.ACCEL])
            np.testing.assert_allclose(obs["nodes"][0, j, NodeFeat.ACCEL], np.clip(world[lead_row, Kin.ACCEL] / 10, -1, 1), atol=1e-6)
        assert max(abs(x) for x in seen[:8]) < 0.2  # cruising before t = 1 s
        assert min(seen[12:]) < -0.7  # braking at 8 m/s^2 afterwards
        assert np.all(np.abs(obs["nodes"][0, 0, NodeFeat.LANE_OFFSET]) <= 0.5 + 1e-6)
    finally:
        sim.close()


def test_lane_offset_feature_follows_the_steering():
    sim = MASCSSimulation("lveb", n_av=1, horizon=40, brake_time=(100.0, 100.0))
    try:
        obs = sim.reset(seed=1)
        assert abs(obs["nodes"][0, 0, NodeFeat.LANE_OFFSET]) < 0.05
        for _ in range(3):
            legal_left = [a for a in LEFT if obs["action_mask"][0, a]]
            legal_right = [a for a in RIGHT if obs["action_mask"][0, a]]
            a = max(legal_left) if legal_left else max(legal_right)
            obs = sim.step(np.array([a])).obs
        for _ in range(5):  # hold where the mask lets it (it asks to straighten first when the edge is near)
            obs = sim.step(np.array([int(_nearest_legal(np.array([HOLD]), obs["action_mask"])[0])])).obs
        off = obs["nodes"][0, 0, NodeFeat.LANE_OFFSET]
        lane_c = sim.lane_y[sim.av_lane_index(sim._av[0, 1])]
        np.testing.assert_allclose(off, (sim._av[0, 1] - lane_c) / sim.lane_width, atol=1e-5)
        assert abs(off) > 0.01
    finally:
        sim.close()


def _side_by_side(constraints):
    # av_1 in an adjacent lane, level with av_0 (side_dx 0): nothing from the scenario happens for 10 s
    return MASCSSimulation("lveb", n_av=2, horizon=30, constraints=constraints, side_dx=(0.0, 0.0),
                           brake_time=(100.0, 100.0))


def test_lateral_constraint_forbids_steering_towards_a_vehicle_beside():
    for constraints, expect_masked in ((("a", "b", "c", "d", "f"), True), (PAPER_CONSTRAINTS, False)):
        sim = _side_by_side(constraints)
        try:
            obs = sim.reset(seed=0)
            y0, y1 = sim._av[0, 1], sim._av[1, 1]
            towards = LEFT if y1 > y0 else RIGHT  # av_0 -> av_1
            away = RIGHT if y1 > y0 else LEFT
            mask = obs["action_mask"][0]
            if expect_masked:
                assert not mask[towards].any(), "constraint (f) must forbid steering towards the AV beside"
                assert mask[HOLD] and mask[6:11].any()
            else:
                assert mask[towards].any(), "without (f) steering towards the AV beside is legal (the paper's masks)"
            # the other side is masked exactly when a vehicle is beside there too (here a BV 1 m ahead, left-front)
            side = sim._side_occupancy(np.arange(2))[0]
            away_side = int(away is LEFT)
            assert side[1 - away_side]
            if expect_masked:
                assert mask[away].any() != side[away_side]
        finally:
            sim.close()


def test_lateral_constraint_keeps_random_play_free_of_side_swipes():
    rng = np.random.default_rng(0)
    sim = MASCSSimulation("lveb", n_av=2, horizon=150, brake_time=(100.0, 100.0))
    side_swipes = 0
    try:
        for seed in range(6):
            obs = sim.reset(seed=seed)
            while sim.alive.any() and sim.t < sim.horizon:
                a = np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]])
                r = sim.step(a)
                obs = r.obs
                side_swipes += int((r.info["collided"] & (r.info["collided_with"] == NodeKind.AV)).sum())
    finally:
        sim.close()
    assert side_swipes == 0


def test_lane_change_cooldown_is_the_authors_5s():
    assert LANE_CHANGE_COOLDOWN == 5.0


def test_nearest_legal_action():
    mask = np.zeros((3, 23), dtype=bool)
    mask[0, [0, 6, 7]] = True  # accelerate +5 illegal -> hold (nearest in acceleration)
    mask[1, :] = True  # legal stays
    mask[2, [0, 17]] = True  # steer left 0.15 illegal -> hold (nearest), not the right turn
    out = _nearest_legal(np.array([5, 9, 16]), mask)
    assert out.tolist() == [0, 9, 0]
    assert _nearest_legal(np.array([10]), np.zeros((1, 23), dtype=bool)).tolist() == [10]  # finished AV


def test_decision_interval_sums_the_substeps():
    seeds, k = (0, 4), 5
    for seed in seeds:
        a = MASCSSimulation("lveb", n_av=2, horizon=60)
        try:
            ref, obs = [], a.reset(seed=seed)
            while a.alive.any() and a.t < a.horizon:  # brake at 3 m/s^2 (hold once stopped): standstill at ~4.5 s
                ref.append(a.step(_nearest_legal(np.full(2, 8), obs["action_mask"])))
                obs = ref[-1].obs
        finally:
            a.close()
        b = MASCSSimulation("lveb", n_av=2, horizon=60, decision_interval=k)
        try:
            assert b.dt == pytest.approx(0.5)
            obs = b.reset(seed=seed)
            out = []
            while b.alive.any() and b.t < b.horizon:
                out.append(b.step(_nearest_legal(np.full(2, 8), obs["action_mask"])))
                obs = out[-1].obs
        finally:
            b.close()
        assert b.t == a.t
        assert len(out) == -(-len(ref) // k)
        for d, res in enumerate(out):
            chunk = ref[d * k : (d + 1) * k]
            assert tuple(res.info) == INFO_FIELDS
            # braking at standstill is illegal: inside the repeat the sub-steps fall back to hold, like the reference
            np.testing.assert_allclose(res.reward, sum(c.reward for c in chunk), rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(res.safety_reward, sum(c.safety_reward for c in chunk), rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(res.info["speed"], np.mean([c.info["speed"] for c in chunk], 0), rtol=1e-5)
            for flag in ("collided", "off_road", "arrived"):
                assert (res.info[flag] == np.any([c.info[flag] for c in chunk], 0)).all()
        np.testing.assert_array_equal(out[-1].terminated | out[-1].truncated, ref[-1].terminated | ref[-1].truncated)


def test_decision_interval_collision_ends_the_av_mid_repeat():
    # keep speed into the braking lead: the crash happens inside a repeated decision and is reported once
    sim = MASCSSimulation("lveb", n_av=1, horizon=200, decision_interval=7, brake_time=(1.0, 1.0), lead_gap=(10.0, 10.0),
                          crash_penalty="flat")
    try:
        sim.reset(seed=2)
        res = None
        while sim.alive.any() and sim.t < sim.horizon:
            res = sim.step(np.array([HOLD]))
        assert res.info["collided"][0] and res.terminated[0]
        assert res.info["collided_with"][0] == NodeKind.BV and res.info["collided_ahead"][0]
        assert res.reward[0] < -90  # the -100 penalty plus what came before it inside the decision
    finally:
        sim.close()


def test_bad_decision_interval():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="decision_interval"):
            MASCSSimulation("lveb", n_av=1, decision_interval=bad)


@pytest.mark.parametrize("reward", ["paper", "kit"])
def test_severity_crash_penalty_scales_with_the_impact_speed(reward):
    from drs_torchrl.envs.rewards import C0, C_KIT, KIT_SEVERITY_FLOOR, SEVERITY_FLOOR, collision_severity

    c, floor = (C0, SEVERITY_FLOOR) if reward == "paper" else (C_KIT, KIT_SEVERITY_FLOOR)
    out = {}
    for brake in (HOLD, 7):  # keep speed, or brake at 2 m/s^2: the same crash, at a lower impact speed
        for kind in ("flat", "severity"):
            sim = MASCSSimulation("lveb", n_av=1, horizon=200, brake_time=(1.0, 1.0), lead_gap=(10.0, 10.0),
                                  brake_decel=(10.0, 10.0), crash_penalty=kind, reward=reward)
            try:
                sim.reset(seed=2)
                t, res = 0, None
                while sim.alive.any() and sim.t < sim.horizon:
                    res = sim.step(np.array([HOLD if t < 10 else brake]))
                    t += 1
                ids, w = sim.world_kinematics()
                lead_v = float(w[ids.index("lead"), Kin.SPEED])
                out[brake, kind] = (float(res.reward[0]), bool(res.info["collided"][0]), float(sim._av[0, 3]), lead_v)
            finally:
                sim.close()
    for brake in (HOLD, 7):
        r_flat, hit, v_av, v_lead = out[brake, "flat"]
        r_sev = out[brake, "severity"][0]
        assert hit and r_flat == -c
        assert r_sev == pytest.approx(-c * float(collision_severity(abs(v_av - v_lead), floor)), rel=1e-4)
    assert out[7, "severity"][0] > out[HOLD, "severity"][0]  # braking before the unavoidable crash pays


def test_bad_crash_penalty():
    with pytest.raises(ValueError, match="crash_penalty"):
        MASCSSimulation("lveb", n_av=1, crash_penalty="soft")
