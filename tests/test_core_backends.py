"""Backends: socket TraCI runs several simulations in one process and matches libsumo exactly; local observations."""

import numpy as np
import pytest

from drs_torchrl.contract import Kin, NodeKind
from drs_torchrl.envs.core import MASCSSimulation


def _trajectory(sim, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs = sim.reset(seed=seed)
    out = [obs["kinematics"].copy()]
    rewards = []
    for _ in range(steps):
        a = np.array([rng.choice(np.flatnonzero(m)) for m in obs["action_mask"]])
        r = sim.step(a)
        obs = r.obs
        out.append(obs["kinematics"].copy())
        rewards.append((r.reward, r.safety_reward))
        if not sim.alive.any():
            break
    return out, rewards


@pytest.mark.parametrize("scenario", ["lveb", "ij"])
def test_traci_matches_libsumo(scenario):
    lib = MASCSSimulation(scenario, n_av=2, horizon=40)
    try:
        a, ra = _trajectory(lib, 21, 40)
    finally:
        lib.close()
    tra = MASCSSimulation(scenario, n_av=2, horizon=40, backend="traci")
    try:
        b, rb = _trajectory(tra, 21, 40)
    finally:
        tra.close()
    assert len(a) == len(b) > 10
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(ra, rb):
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[1], y[1])


def test_two_traci_simulations_side_by_side():
    s1 = MASCSSimulation("lveb", n_av=2, horizon=20, backend="traci")
    s2 = MASCSSimulation("rpc", n_av=1, horizon=20, backend="traci")
    try:
        o1, o2 = s1.reset(seed=1), s2.reset(seed=2)
        for _ in range(10):
            r1 = s1.step(np.zeros(2, dtype=np.int64))
            r2 = s2.step(np.zeros(1, dtype=np.int64))
        # each runs its own scenario: different nets, independent clocks and participants
        assert s1.api.simulation.getTime() == pytest.approx(1.1) and s2.api.simulation.getTime() == pytest.approx(1.1)
        assert "lead" in s1.api.vehicle.getIDList() and "lead" not in s2.api.vehicle.getIDList()
        assert r1.reward.shape == (2,) and r2.reward.shape == (1,)
        # and a libsumo simulation may run beside them
        lib = MASCSSimulation("lveb", n_av=2, horizon=5)
        try:
            lib.reset(seed=1)
            lib.step(np.zeros(2, dtype=np.int64))
        finally:
            lib.close()
    finally:
        s1.close()
        s2.close()


def test_local_mode_hides_occluded_pedestrian_that_fused_may_show():
    """In OPI the pedestrian behind the parked row is in no AV's local view; local views differ per AV."""
    loc = MASCSSimulation("opi", n_av=2, horizon=110, obs_mode="local")
    try:
        obs = loc.reset(seed=3)
        ids, w = loc.world_kinematics()
        ped = ids.index("ped_0")
        d = np.hypot(w[ped, Kin.X] - w[:2, Kin.X], w[ped, Kin.Y] - w[:2, Kin.Y])
        hidden_steps = seen_steps = 0
        for _ in range(110):
            r = loc.step(np.zeros(2, dtype=np.int64))
            obs = r.obs
            ids, w = loc.world_kinematics()
            if "ped_0" not in ids or not loc.alive[0]:
                break
            p = w[ids.index("ped_0")]
            dist0 = np.hypot(p[Kin.X] - w[0, Kin.X], p[Kin.Y] - w[0, Kin.Y])
            in_view = (obs["kinematics"][0, :, Kin.KIND] == NodeKind.PED).any()
            if dist0 < 50 and not in_view:
                hidden_steps += 1  # within sensing range, yet occluded
            seen_steps += in_view
        assert hidden_steps > 5 and seen_steps > 0
        # local views hold only what is within range of that AV
        k, m = obs["kinematics"], obs["node_mask"]
        for i in np.flatnonzero(loc.alive):
            rel = np.hypot(k[i, m[i], Kin.X] - k[i, 0, Kin.X], k[i, m[i], Kin.Y] - k[i, 0, Kin.Y])
            assert (rel <= 50.0 + 1e-3).all()
    finally:
        loc.close()
