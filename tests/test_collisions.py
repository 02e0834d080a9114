"""Our oriented-box collision test: unit cases, a cross-check with SUMO's getCollisions, crash vs near miss, off-road."""

import numpy as np
import pytest

from drs_torchrl.contract import Kin, NodeKind
from drs_torchrl.envs import rewards as R
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.geometry import box_corners, boxes_overlap, points_in_boxes, segments_hit_boxes


def _segments_cross(p, q, r, s):
    d = lambda a, b, c: (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
    return (d(p, q, r) * d(p, q, s) <= 0) & (d(r, s, p) * d(r, s, q) <= 0)


def test_box_overlap_matches_polygon_intersection():
    """SAT against an independent test: convex polygons meet iff an edge pair crosses or one holds the other."""
    rng = np.random.default_rng(0)
    n = 3000
    b1 = [rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.3, 5, n), rng.uniform(0.3, 2.5, n)]
    b2 = [rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.3, 5, n), rng.uniform(0.3, 2.5, n)]
    got = boxes_overlap(*b1, *b2)
    c1, c2 = box_corners(*b1), box_corners(*b2)
    cross = np.zeros(n, dtype=bool)
    for i in range(4):
        for j in range(4):
            cross |= _segments_cross(c1[:, i], c1[:, (i + 1) % 4], c2[:, j], c2[:, (j + 1) % 4])
    inside = points_in_boxes(c1[:, 0, 0], c1[:, 0, 1], *b2) | points_in_boxes(c2[:, 0, 0], c2[:, 0, 1], *b1)
    want = cross | inside
    assert 0.2 < want.mean() < 0.8
    np.testing.assert_array_equal(got, want)


def test_box_overlap_broadcasts_all_pairs():
    x = np.array([0.0, 4.4, 10.0, 0.0])
    y = np.array([0.0, 0.0, 0.0, 1.9])
    h = np.zeros(4)
    l, w = np.full(4, 4.5), np.full(4, 1.8)
    m = boxes_overlap(x[:, None], y[:, None], h[:, None], l[:, None], w[:, None], x[None], y[None], h[None], l[None], w[None])
    assert m.shape == (4, 4) and (m == m.T).all()
    assert m[0, 1] and not m[0, 2] and not m[0, 3] and not m[1, 2]


def test_line_of_sight():
    # a 4.5 x 1.8 parked car at x=10 hides a point right behind it, not one beside it
    assert segments_hit_boxes(0.0, 0.0, 15.0, 0.0, 10.0, 0.0, 0.0, 4.5, 1.8)
    assert not segments_hit_boxes(0.0, 0.0, 15.0, 3.0, 10.0, 0.0, 0.0, 4.5, 1.8)
    assert not segments_hit_boxes(0.0, 0.0, 5.0, 0.0, 10.0, 0.0, 0.0, 4.5, 1.8)  # stops before the box


def _lveb_brake_run(brake_step):
    """av_0 holds until ``brake_step``, then brakes at 5 m/s^2; returns (collision step or None, min gap, sumo steps)."""
    sim = MASCSSimulation("lveb", n_av=1, horizon=90, lead_gap=(10.0, 10.0), brake_time=(1.0, 1.0),
                          brake_decel=(9.0, 9.0), av_speed=(14.0, 14.0))
    try:
        sim.reset(seed=0)
        hit, min_gap, sumo = None, np.inf, []
        for t in range(90):
            a = 10 if sim.t >= brake_step and sim._av[0, 3] > 0 else 0
            r = sim.step(np.array([a]))
            if any({c.collider, c.victim} == {"av_0", "lead"} for c in sim.api.simulation.getCollisions()):
                sumo.append(sim.t)
            if r.info["collided"][0]:
                assert r.info["collided_with"][0] == NodeKind.BV
                hit = sim.t
                break
            ids, w = sim.world_kinematics()
            lead = w[ids.index("lead")]
            min_gap = min(min_gap, lead[Kin.X] - w[0, Kin.X] - 0.5 * (lead[Kin.LENGTH] + w[0, Kin.LENGTH]))
        return hit, min_gap, sumo
    finally:
        sim.close()


def test_crash_detected_on_the_right_step_and_near_miss_not():
    # find the latest braking onset that still avoids the crash
    outcomes = {k: _lveb_brake_run(k) for k in range(8, 20)}
    safe = [k for k, o in outcomes.items() if o[0] is None]
    crash = [k for k, o in outcomes.items() if o[0] is not None]
    assert safe and crash
    k = max(safe)
    _, gap, sumo = outcomes[k]
    assert 0.0 < gap < 1.5 and not sumo  # a near miss: within 1.5 m, no collision from us or SUMO
    hit, gap_before, sumo = outcomes[k + 1]
    assert hit is not None and gap_before > 0.0  # boxes apart one step before the detected step
    assert sumo == [hit]  # SUMO reports the very same step


def test_off_road_ends_the_av():
    sim = MASCSSimulation("lveb", n_av=1, horizon=200, constraints=(), brake_time=(100.0, 100.0))
    try:
        sim.reset(seed=4)
        lane = int(sim.av_lane_index(sim._av[0, 1]))
        steer = 22 if lane < 2 else 16  # full lock towards the nearer road edge
        for _ in range(200):
            r = sim.step(np.array([steer]))
            if r.terminated[0]:
                break
        assert r.info["off_road"][0] and not r.info["collided"][0] and r.terminated[0]
        assert r.reward[0] == pytest.approx(-R.C_KIT)  # off-road costs the whole penalty
        assert not sim.on_road(sim._av[0, 0], sim._av[0, 1])
        assert "av_0" not in sim.api.vehicle.getIDList()
        assert r.obs["action_mask"][0].tolist() == [True] + [False] * 22
    finally:
        sim.close()


def test_pedestrian_crash_agrees_with_sumo_and_braking_near_miss_is_clean():
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_scenarios import brake_policy

    sim = MASCSSimulation("ij", n_av=2, horizon=110)
    try:
        crashed, extra = 0, 0
        for seed in range(6):
            sim.reset(seed=seed)
            ours, sumo = set(), set()
            for _ in range(110):
                r = sim.step(np.zeros(2, dtype=np.int64))
                sumo_now = {c.collider for c in sim.api.simulation.getCollisions()
                            if c.type == "crossing" and c.collider.startswith("av_")}
                sumo |= {(sim.t, a) for a in sumo_now}
                for i in np.flatnonzero(r.info["collided"]):
                    assert r.info["collided_with"][i] == NodeKind.PED
                    ours.add((sim.t, sim.agents[i]))
                    if sim.agents[i] not in sumo_now:
                        # a contact SUMO does not report must be grazing: the box shrunk by 0.2 m a side misses
                        ids, w = sim.world_kinematics()
                        ped = w[w[:, Kin.KIND] == NodeKind.PED]
                        x, y, h = sim._av[i, :3]
                        graze = boxes_overlap(x, y, h, sim._av_len[i] - 0.4, sim._av_wid[i] - 0.4, ped[:, Kin.X],
                                              ped[:, Kin.Y], ped[:, Kin.HEADING], ped[:, Kin.LENGTH], ped[:, Kin.WIDTH])
                        assert not graze.any()
                if not sim.alive.any():
                    break
            # every collision SUMO reports is ours on the same step (ours may add grazing contacts, checked above)
            assert sumo <= ours, f"seed {seed}: ours {sorted(ours)} vs SUMO {sorted(sumo)}"
            extra += len(ours - sumo)
            crashed += bool(sumo)
        assert crashed >= 4 and extra <= 2
        # braking in time: no collision from either detector, although the AV gets close to the group
        closest = np.inf
        for seed in range(1, 4):
            obs = sim.reset(seed=seed)
            for _ in range(110):
                r = sim.step(brake_policy(obs))
                obs = r.obs
                assert not r.info["collided"].any()
                assert not [c for c in sim.api.simulation.getCollisions() if c.collider.startswith("av_")]
                ids, w = sim.world_kinematics()
                ped = w[:, Kin.KIND] == NodeKind.PED
                av = w[:, Kin.KIND] == NodeKind.AV
                if ped.any() and av.any():
                    d = np.hypot(w[av, None, Kin.X] - w[None, ped, Kin.X], w[av, None, Kin.Y] - w[None, ped, Kin.Y])
                    closest = min(closest, d.min())
                if not sim.alive.any():
                    break
        assert closest < 10.0  # centre distance: the AV stops a few metres short of the group
    finally:
        sim.close()


def test_line_of_sight_matches_dense_sampling():
    rng = np.random.default_rng(1)
    n = 3000
    a, b = rng.uniform(-5, 5, (n, 2)), rng.uniform(-5, 5, (n, 2))
    box = [rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-3, 3, n), rng.uniform(0.5, 4, n), rng.uniform(0.5, 3, n)]
    got = segments_hit_boxes(a[:, 0], a[:, 1], b[:, 0], b[:, 1], *box)
    t = np.linspace(0, 1, 2001)[:, None]
    want = points_in_boxes(a[:, 0] + t * (b[:, 0] - a[:, 0]), a[:, 1] + t * (b[:, 1] - a[:, 1]), *box).any(0)
    assert 0.1 < want.mean() < 0.9
    np.testing.assert_array_equal(got, want)
    # segments parallel to a box side: through it, beside it, and crossing it
    assert segments_hit_boxes(0.0, 0.5, 10.0, 0.5, 5.0, 0.0, 0.0, 2.0, 2.0)
    assert not segments_hit_boxes(0.0, 1.5, 10.0, 1.5, 5.0, 0.0, 0.0, 2.0, 2.0)
    assert segments_hit_boxes(5.0, -5.0, 5.0, 5.0, 5.0, 0.0, 0.0, 2.0, 2.0)
