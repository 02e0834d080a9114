"""MASCSSimulation: observation layout, masks, determinism, finished AVs, backends and bad input (real SUMO)."""

import numpy as np
import pytest

from drs_torchrl.contract import INFO_FIELDS, KIN_FEATURES, N_ACTIONS, NODE_FEATURES, Kin, NodeKind
from drs_torchrl.envs.actions import ACTION_TABLE
from drs_torchrl.envs.backends import LibsumoBusyError
from drs_torchrl.envs.core import EVAL_SEEDS, ROAD_LOOKAHEAD, SCENARIOS, MASCSSimulation, eval_seeds, train_seed
from drs_torchrl.geometry import boxes_overlap


@pytest.fixture
def lveb():
    sim = MASCSSimulation("lveb", n_av=2, horizon=60)
    yield sim
    sim.close()


def _random_legal(rng, mask):
    return np.array([rng.choice(np.flatnonzero(m)) for m in mask], dtype=np.int64)


def _rollout(sim, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs = sim.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        r = sim.step(_random_legal(rng, obs["action_mask"]))
        obs = r.obs
        out.append((r.obs, r.reward, r.safety_reward, r.terminated, r.truncated))
        if not sim.alive.any() or r.truncated.any():
            break
    return out


def test_observation_layout(lveb):
    obs = lveb.reset(seed=3)
    A, N = 2, lveb.max_nodes
    assert obs["nodes"].shape == (A, N, NODE_FEATURES) and obs["nodes"].dtype == np.float32
    assert obs["adjacency"].shape == (A, N, N) and obs["adjacency"].dtype == np.float32
    assert obs["node_mask"].shape == (A, N) and obs["node_mask"].dtype == bool
    assert obs["kinematics"].shape == (A, N, KIN_FEATURES)
    assert obs["action_mask"].shape == (A, N_ACTIONS) and obs["action_mask"][:, 0].all()
    ids, world = lveb.world_kinematics()
    for i in range(A):
        k, m = obs["kinematics"][i], obs["node_mask"][i]
        # node 0 is the viewing AV itself
        np.testing.assert_allclose(k[0, : Kin.KIND + 1], world[i, : Kin.KIND + 1], atol=1e-4)
        assert obs["nodes"][i, 0, 0] == 0 and obs["nodes"][i, 0, 1] == 0 and obs["nodes"][i, 0, 7] == 1
        # real nodes first, kinds ordered AV, BV, ped, then zero padding
        n = int(m.sum())
        assert m[:n].all() and not m[n:].any()
        kinds = k[:n, Kin.KIND]
        assert (np.diff(kinds) >= 0).all() and kinds[0] == NodeKind.AV
        assert not obs["nodes"][i, n:].any() and not obs["kinematics"][i, n:].any()
        adj = obs["adjacency"][i]
        assert set(np.unique(adj)) <= {0.0, 1.0}
        np.testing.assert_array_equal(adj, adj.T)
        assert not np.diag(adj).any() and not adj[n:].any()
        # every real node is linked to something; the AVs are linked to each other (V2V)
        assert adj[:n].sum(1).min() >= 1 and adj[0, 1] == 1
        assert np.abs(obs["nodes"][i]).max() <= 1.0 + 1e-6
    # fused: both AVs see the same participant set
    assert obs["node_mask"][0].sum() == obs["node_mask"][1].sum() == len(ids)


def test_determinism_and_seed_sensitivity(lveb):
    a = _rollout(lveb, seed=11, steps=25)
    b = _rollout(lveb, seed=11, steps=25)
    c = _rollout(lveb, seed=12, steps=25)
    assert len(a) == len(b)
    for x, y in zip(a[1:], b[1:]):
        for k in x[0]:
            np.testing.assert_array_equal(x[0][k], y[0][k])
        for u, v in zip(x[1:], y[1:]):
            np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a[0]["kinematics"], c[0]["kinematics"])


def test_step_outputs(lveb):
    obs = lveb.reset(seed=5)
    r = lveb.step(np.zeros(2, dtype=np.int64))
    assert tuple(r.info) == INFO_FIELDS
    assert r.reward.dtype == np.float32 and r.reward.shape == (2,)
    assert r.info["collided_with"].dtype == np.int64
    np.testing.assert_allclose(r.info["speed"], lveb._variant["av_speed"], atol=1e-3)
    # hold keeps speed and heading: no acceleration
    np.testing.assert_allclose(r.info["lon_accel"], 0.0, atol=1e-6)
    r = lveb.step(np.array([1, 6]))  # +1 and -1 m/s^2
    np.testing.assert_allclose(r.info["lon_accel"], [1.0, -1.0], atol=1e-5)


def test_action_table():
    assert ACTION_TABLE.shape == (N_ACTIONS, 2)
    assert (ACTION_TABLE[0] == 0).all()
    acc, steer = ACTION_TABLE[:, 0], ACTION_TABLE[:, 1]
    assert ((acc == 0) | (steer == 0)).all()  # steering only at zero acceleration
    assert len(np.unique(acc)) == 11 and len(np.unique(steer)) == 13


def test_masked_and_out_of_range_actions_raise():
    sim = MASCSSimulation("lveb", n_av=2, horizon=20, av_speed=(0.0, 0.0))
    try:
        obs = sim.reset(seed=0)
        m = obs["action_mask"]
        # at standstill braking would mean reversing: constraint (b) masks every braking action
        assert not m[:, 6:11].any() and m[:, 1:6].all()
        with pytest.raises(ValueError, match="action 10 of av_0 is masked"):
            sim.step(np.array([10, 0]))
        with pytest.raises(ValueError, match="action 23 of av_1 is outside 0..22"):
            sim.step(np.array([0, 23]))
        with pytest.raises(ValueError, match="outside"):
            sim.step(np.array([-1, 0]))
        with pytest.raises(ValueError, match="shape"):
            sim.step(np.zeros(3, dtype=np.int64))
        sim.step(np.array([1, 0]))  # legal actions still work after the errors
    finally:
        sim.close()


def test_masks_never_allow_what_they_forbid(lveb):
    """Under random legal play the box never leaves the road, speed never goes negative, heading stays bounded."""
    rng = np.random.default_rng(0)
    obs = lveb.reset(seed=2)
    for _ in range(60):
        r = lveb.step(_random_legal(rng, obs["action_mask"]))
        obs = r.obs
        assert not r.info["off_road"].any()
        assert (r.info["speed"] >= 0).all()
        live = np.flatnonzero(lveb.alive)
        assert (np.abs(lveb._av[live, 2]) <= np.radians(30) + 1e-6).all()
        if not lveb.alive.any() or r.truncated.any():
            break


def test_finished_av_leaves_every_view():
    sim = MASCSSimulation("lveb", n_av=2, horizon=120, lead_gap=(10.0, 10.0), brake_time=(1.0, 1.0), crash_penalty="flat",
                          reward="paper")
    try:
        obs = sim.reset(seed=0)
        for _ in range(120):
            r = sim.step(np.zeros(2, dtype=np.int64))
            if r.terminated[0]:
                break
        assert r.terminated[0] and r.info["collided"][0] and r.info["collided_with"][0] == NodeKind.BV
        assert r.reward[0] == pytest.approx(-100.0)
        assert "av_0" not in sim.api.vehicle.getIDList()
        o = r.obs
        assert not o["nodes"][0].any() and not o["node_mask"][0].any() and not o["kinematics"][0].any()
        assert o["action_mask"][0].tolist() == [True] + [False] * 22
        n = int(o["node_mask"][1].sum())
        assert (o["kinematics"][1, :n, Kin.KIND] == NodeKind.AV).sum() == 1
        r2 = sim.step(np.array([5, 0]))  # the finished AV's entry is ignored
        assert r2.terminated[0] and r2.reward[0] == 0 and not r2.info["collided"][0]
    finally:
        sim.close()


def test_horizon_truncates():
    sim = MASCSSimulation("lveb", n_av=1, horizon=5, brake_time=(100.0, 100.0))
    try:
        sim.reset(seed=1)
        for t in range(5):
            r = sim.step(np.zeros(1, dtype=np.int64))
            assert r.truncated[0] == (t == 4) and not r.terminated[0]
        with pytest.raises(RuntimeError, match="reset"):
            sim.step(np.zeros(1, dtype=np.int64))
    finally:
        sim.close()


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("n_av", [1, 3, 4])
def test_one_three_and_four_avs(scenario, n_av):
    sim = MASCSSimulation(scenario, n_av=n_av, horizon=10)
    try:
        for seed in (7, 8):
            obs = sim.reset(seed=seed)
            assert obs["node_mask"].shape[0] == n_av and obs["node_mask"][:, 0].all()
            ids, w = sim.world_kinematics()
            assert ids[:n_av] == list(sim.agents) and (w[:n_av, Kin.KIND] == NodeKind.AV).all()
            # every participant starts on its own spot: no two boxes overlap; the AVs are on the road
            assert sim.on_road(w[:n_av, Kin.X], w[:n_av, Kin.Y]).all()
            b = [w[:, c] for c in (Kin.X, Kin.Y, Kin.HEADING, Kin.LENGTH, Kin.WIDTH)]
            ov = boxes_overlap(*(c[:, None] for c in b), *(c[None, :] for c in b))
            np.fill_diagonal(ov, False)
            assert not ov.any()
            r = sim.step(np.zeros(n_av, dtype=np.int64))
            assert r.reward.shape == (n_av,) and r.obs["nodes"].shape[0] == n_av
    finally:
        sim.close()


def test_second_live_libsumo_raises(lveb):
    lveb.reset(seed=0)
    other = MASCSSimulation("lveb", n_av=2)
    with pytest.raises(LibsumoBusyError, match="backend='traci'") as e:
        other.reset(seed=0)
    assert "process" in str(e.value)
    lveb.close()
    other.reset(seed=0)  # free again once the first one is closed
    other.close()


def test_bad_input():
    with pytest.raises(ValueError, match="unknown scenario 'foo'"):
        MASCSSimulation("foo")
    for n in (0, 5, 2.0):
        with pytest.raises(ValueError, match="n_av must be an integer in 1..4"):
            MASCSSimulation("lveb", n_av=n)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        MASCSSimulation("lveb", net_file="/nonexistent/lveb.net.xml")
    with pytest.raises(ValueError, match="unknown parameters"):
        MASCSSimulation("lveb", brake_dcel=(1, 2))
    with pytest.raises(ValueError, match="lo <= hi"):
        MASCSSimulation("lveb", brake_decel=(10.0, 8.0))
    with pytest.raises(ValueError, match="obs_mode"):
        MASCSSimulation("lveb", obs_mode="global")
    with pytest.raises(ValueError, match="backend"):
        MASCSSimulation("lveb", backend="sumo")
    with pytest.raises(ValueError, match="gui=True needs backend='traci'"):
        MASCSSimulation("lveb", gui=True)
    with pytest.raises(RuntimeError, match="reset"):
        MASCSSimulation("lveb").step(np.zeros(2, dtype=np.int64))


def test_eval_seeds_disjoint_from_training():
    assert SCENARIOS == ("lveb", "opi", "rpc", "ij")
    allv = [s for sc in SCENARIOS for s in EVAL_SEEDS[sc]]
    assert len(allv) == len(set(allv)) == 800
    assert eval_seeds("opi", 5) == EVAL_SEEDS["opi"][:5]
    assert all(train_seed(s) not in set(allv) for s in range(0, 3_000_000, 7919))


def test_mask_predicts_with_the_bicycle_model():
    """Constraint (a) sees exactly the pose bicycle_step gives: every legal action keeps every corner on the road, and
    from the state it leads to the backup manoeuvre, driven step by step with bicycle_step and the discrete actions
    (straighten with the steering level nearest the road direction, then brake hardest to a stop), keeps every corner
    on the road too; an action whose predicted box leaves the road is illegal. Random play, biased to steering."""
    from drs_torchrl.envs.actions import bicycle_step
    from drs_torchrl.geometry import box_corners

    sim = MASCSSimulation("lveb", n_av=1, horizon=50, constraints=("a",), brake_time=(100.0, 100.0))
    vmax, dt = sim.scenario.v_max, 0.1

    def on_road(x, y, psi):
        cor = box_corners(x, y, psi, sim._av_len[0], sim._av_wid[0])
        return sim.on_road(cor[..., 0], cor[..., 1]).all(-1)

    def backup_stays_on_road(x, y, psi, v):
        for _ in range(400):
            if v <= 1e-3 or x >= sim.scenario.goal_x:
                return True
            cand = bicycle_step(x, y, psi, v, ACTION_TABLE[:, 0], ACTION_TABLE[:, 1], dt, vmax)
            dev = np.where(ACTION_TABLE[:, 1] != 0, np.abs(cand[2]), np.inf)
            dev[np.sign(cand[2]) * np.sign(psi) < 0] = np.inf  # no turning past the road direction
            a = int(np.argmin(dev)) if dev.min() < abs(psi) - 1e-9 else 10  # else brake at -5
            x, y, psi, v = (float(c[a]) for c in cand)
            if not on_road(x, y, psi):
                return False
        return True

    try:
        rng = np.random.default_rng(3)
        obs = sim.reset(seed=9)
        for _ in range(50):
            x, y, psi, v = sim._av[0]
            xn, yn, pn, vn = bicycle_step(x, y, psi, v, ACTION_TABLE[:, 0], ACTION_TABLE[:, 1], dt, vmax)
            m = obs["action_mask"][0]
            on = on_road(xn, yn, pn)
            assert m.any() and not (m & ~on).any()
            for a in np.flatnonzero(m):
                assert backup_stays_on_road(xn[a], yn[a], pn[a], vn[a]), f"action {a} at {sim._av[0]}"
            w = np.where(m, np.where(ACTION_TABLE[:, 1] != 0, 4.0, 1.0), 0.0)
            obs = sim.step(np.array([rng.choice(23, p=w / w.sum())])).obs
            if not sim.alive.any():
                break
    finally:
        sim.close()


def test_small_max_nodes_keeps_the_nearest():
    sim = MASCSSimulation("lveb", n_av=2, max_nodes=4, horizon=5)
    try:
        obs = sim.reset(seed=2)
        assert obs["nodes"].shape == (2, 4, NODE_FEATURES) and obs["node_mask"].all()
        ids, w = sim.world_kinematics()
        for i in range(2):
            k = obs["kinematics"][i]
            d_kept = np.hypot(k[:, Kin.X] - k[0, Kin.X], k[:, Kin.Y] - k[0, Kin.Y])
            d_all = np.sort(np.hypot(w[:, Kin.X] - w[i, Kin.X], w[:, Kin.Y] - w[i, Kin.Y]))
            np.testing.assert_allclose(np.sort(d_kept), d_all[:4], atol=1e-3)
        with pytest.raises(ValueError, match="seed must be a non-negative integer"):
            sim.reset(seed=-1)
        with pytest.raises(ValueError, match="max_nodes=1 must be at least n_av=2"):
            MASCSSimulation("lveb", n_av=2, max_nodes=1)
    finally:
        sim.close()


def test_arrival_ends_the_av_without_penalty():
    sim = MASCSSimulation("lveb", n_av=2, horizon=100, av_x=(345.0, 345.0), lead_gap=(25.0, 25.0),
                          brake_time=(50.0, 50.0))
    try:
        sim.reset(seed=0)
        done_at = {}
        for _ in range(100):
            r = sim.step(np.zeros(2, dtype=np.int64))
            for i in np.flatnonzero(r.info["arrived"]):
                done_at[i] = sim.t
                assert r.terminated[i] and not r.info["collided"][i] and r.reward[i] > 0
                assert sim._av[i, 0] >= sim.scenario.goal_x
                assert sim.agents[i] not in sim.api.vehicle.getIDList()
            if not sim.alive.any():
                break
        assert sorted(done_at) == [0, 1] and not sim.alive.any()
    finally:
        sim.close()


_FUZZ = """
import json, sys
import numpy as np
from drs_torchrl.envs.core import MASCSSimulation
rng = np.random.default_rng(0)
out = {}
for sc in sys.argv[1:]:
    sim = MASCSSimulation(sc, n_av=2, horizon=150)
    off = steps = 0
    for seed in range(2):
        obs = sim.reset(seed=seed)
        while sim.alive.any() and sim.t < sim.horizon:
            r = sim.step(np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]]))
            obs, off, steps = r.obs, off + int(r.info["off_road"].sum()), steps + 1
    sim.close()
    out[sc] = [off, steps]
print(json.dumps(out))
"""


def test_random_legal_play_stays_on_road_and_never_crashes_sumo():
    """Random legal actions: the mask keeps every AV on the road (it also keeps a way back to the road direction),
    and AVs are never mapped onto pedestrian lanes (that segfaulted SUMO): run in a child process."""
    import json
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _FUZZ, "ij", "opi", "lveb"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    for sc, (off, steps) in out.items():
        assert off == 0 and steps > 100, (sc, off, steps)


def _box_off_extent(sim, i, x=None, y=None, psi=None):
    """Summed distance (m) of AV ``i``'s box corners to the drivable area (its current pose unless given)."""
    from drs_torchrl.geometry import box_corners

    s = sim._av[i]
    x, y, psi = (s[0] if x is None else x), (s[1] if y is None else y), (s[2] if psi is None else psi)
    cor = box_corners(np.asarray(x), np.asarray(y), np.asarray(psi), sim._av_len[i], sim._av_wid[i])
    return sim.off_road_distance(cor[..., 0], cor[..., 1]).sum(-1)


def _predicted_extent(sim, i):
    from drs_torchrl.envs.actions import bicycle_step

    x, y, psi, v = sim._av[i]
    xn, yn, pn, _ = bicycle_step(x, y, psi, v, ACTION_TABLE[:, 0], ACTION_TABLE[:, 1], 0.1, sim.scenario.v_max)
    return _box_off_extent(sim, i, xn, yn, pn)


def test_off_road_distance_matches_on_road():
    sim = MASCSSimulation("ij", n_av=1)
    try:
        rng = np.random.default_rng(0)
        px, py = rng.uniform(-40, 40, 20_000), rng.uniform(-20, 20, 20_000)
        d = sim.off_road_distance(px, py)
        np.testing.assert_array_equal(d == 0.0, sim.on_road(px, py))
        assert (d >= 0).all() and d.max() > 5.0
        # the east arm ends at y = +-6.4 m: a point 0.3 m past its edge is 0.3 m off
        np.testing.assert_allclose(sim.off_road_distance([20.0, 20.0], [-6.7, 6.7]), [0.3, 0.3], atol=1e-6)
    finally:
        sim.close()


def test_mask_a_brings_a_box_with_a_corner_off_back():
    """Unit level, issue 12: an AV whose box already has a corner off the drivable area (here 0.1 m past the right
    edge of IJ's east arm) gets only actions that reduce its off-road extent (before: only the straight actions,
    which keep the corner off for good); at standstill it may accelerate; some action is always legal, even far off
    the road; and in the junction, where the crossing road widens the drivable area, driving straight at the edge
    of what the exit arm allows is illegal (the look-ahead box)."""
    sim = MASCSSimulation("ij", n_av=1)
    try:
        sim.reset(seed=0)
        w = sim._av_wid[0]
        for psi, v in ((0.0, 10.0), (0.05, 10.0), (-0.05, 6.0), (0.0, 2.0)):
            sim._av[0] = (20.0, -6.4 - 0.1 + 0.5 * w, psi, v)
            e0 = _box_off_extent(sim, 0)
            assert e0 > 0.05
            m = sim._action_mask()[0]
            legal = np.flatnonzero(m)
            assert len(legal), (psi, v)
            assert (_predicted_extent(sim, 0)[legal] <= e0 + 0.02).all(), (psi, v, legal)  # (a turn back first swings the rear out)
            if psi <= 0:  # not the straight actions of the old fallback: it steers left, back onto the arm
                assert (ACTION_TABLE[legal, 1] > 0).all(), (psi, v, legal)
        sim._av[0] = (20.0, -6.4 - 0.1 + 0.5 * w, 0.0, 0.0)  # standstill: no pose change, accelerating is legal
        m = sim._action_mask()[0]
        assert m[1:6].all() and not m[6:11].any()
        rng = np.random.default_rng(1)
        for _ in range(300):  # some action is always legal, wherever the AV is
            sim._av[0] = (rng.uniform(-40, 60), rng.uniform(-15, 15), rng.uniform(-np.pi, np.pi), rng.uniform(0, 16))
            assert sim._action_mask()[0].any()
        # junction: the box fits between the crossing road's edges but sits 0.1 m past the exit arm's right edge;
        # going straight would carry a corner off the road 1..2 steps later, so only turns back are legal
        sim._av[0] = (-0.5, -6.4 - 0.1 + 0.5 * w, 0.0, 10.0)
        assert _box_off_extent(sim, 0) == 0.0
        m = sim._action_mask()[0]
        assert m.any() and not m[:11].any() and (ACTION_TABLE[m, 1] > 0).all()
    finally:
        sim.close()


#: issue 12, the recorded episode: IJ, 4 AVs, seed 136, random legal actions under the old mask (a), one letter per
#: action (a = 0 ... w = 22), one string per AV, steps 0..89. av_2 drifts across the junction to the left edge of
#: the westbound lanes; after step 89 its box has a corner off the road, the old mask left only {0..10} legal, and
#: at t=213 it left the road on a legal straight action.
_IJ136 = (
    "wdckjkuphpgngoahilkhuelrftkbempagjmdidmdqvamvleedmusekfvulmludtbjealmmlrklldfgkjfckfebhegw",
    "cctvdjconkvlokkllmnwteclajhcglhkkqlqdserctwfterrogmrodolhtvtttqqleftusjoftgbmdgaclgbgjagtp",
    "ohpopejwdrgdcqhqbrhbatarvcfiouqpgtidfvugcwiekgehbotpntvcmrtdecgrrkaehrckebadjejcgeiffmqkvt",
    "bilesdlogevqfgrjoiscevivwndbkvjogbqkcddjlclrchfgdgjaeldbelrlirlbrlirlrlirlerlarlbhrlrlhrle",
)


def test_recorded_ij_episode_stays_on_road():
    """Regression (issue 12): replay the recorded episode's actions (forced, past the mask) to where av_2 has a box
    corner off the road. The new mask forbids the step that put it there, and from that state random legal play
    brings the box back onto the road and never leaves it."""
    acts = np.array([[ord(c) - ord("a") for c in s] for s in _IJ136]).T  # [90, 4]
    sim = MASCSSimulation("ij", n_av=4)
    try:
        obs = sim.reset(seed=136)
        refused = 0
        for t, a in enumerate(acts):
            assert sim.alive.all()
            refused += int(not obs["action_mask"][2, a[2]])
            obs = sim._advance(a).obs  # forced: the old mask's choices
        assert refused >= 1  # the new mask refuses an action that led there
        e0 = _box_off_extent(sim, 2)
        assert e0 > 0.0 and sim.alive[2]
        m = obs["action_mask"][2]
        assert m.any() and not m[:11].all() and (_predicted_extent(sim, 2)[m] <= e0 + 0.02).all()
        rng = np.random.default_rng(0)
        back_at = None
        while sim.alive.any() and sim.t < sim.horizon:
            assert obs["action_mask"].any(1).all()
            r = sim.step(_random_legal(rng, obs["action_mask"]))
            obs = r.obs
            assert not r.info["off_road"].any(), sim.t
            if back_at is None and sim.alive[2] and _box_off_extent(sim, 2) == 0.0:
                back_at = sim.t
        assert back_at is not None and back_at <= 90 + 40, back_at  # measured: t=115
    finally:
        sim.close()


def test_rung_options_strip_the_background_traffic_and_the_steering():
    """``background_traffic=False`` keeps the AVs and the hazard's actors only (the same variant is drawn);
    ``action_set="longitudinal"`` leaves the 11 accelerations (the learnability ladder's lower rungs)."""
    from drs_torchrl.envs.actions import ACCEL_ACTIONS, STEER_ACTIONS

    full = MASCSSimulation("lveb", n_av=1, decision_interval=5)
    try:
        obs_full = full.reset(seed=900001)
        v_full = full.variant
    finally:
        full.close()
    bare = MASCSSimulation("lveb", n_av=1, decision_interval=5, background_traffic=False, action_set="longitudinal")
    try:
        obs = bare.reset(seed=900001)
        assert bare.variant.bvs == [] and bare.variant.lead == v_full.lead and bare.variant.av == v_full.av
        assert int(obs["node_mask"].sum()) == 2 < int(obs_full["node_mask"].sum())  # the AV and the lead
        for _ in range(6):
            assert not obs["action_mask"][:, STEER_ACTIONS].any() and obs["action_mask"][:, ACCEL_ACTIONS].any()
            obs = bare.step(np.array([0])).obs
    finally:
        bare.close()
    with pytest.raises(ValueError, match="action_set"):
        MASCSSimulation("lveb", n_av=1, action_set="lateral")
    with pytest.raises(ValueError, match="background_traffic"):
        MASCSSimulation("lveb", n_av=1, background_traffic="no")
