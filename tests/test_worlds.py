"""Many worlds in one SUMO simulation (``envs/worlds.py``): the one-world case plays the single-world episodes bit for
bit, the worlds of a tiled net stay apart and step in lockstep, finished worlds idle, bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from drs_torchrl.contract import INFO_FIELDS
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.worlds import TiledSimulation

_OBS_KEYS = ("nodes", "adjacency", "node_mask", "kinematics", "action_mask")


@pytest.fixture(scope="module")
def tiles(tmp_path_factory):
    """The tiled nets of these tests, built once in a temporary cache (not the user's)."""
    return tmp_path_factory.mktemp("tiles")


def _legal(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    return np.array([rng.choice(np.flatnonzero(row)) for row in mask], dtype=np.int64)


def _record(obs, res=None) -> list[np.ndarray]:
    out = [obs[k].copy() for k in _OBS_KEYS]
    if res is not None:
        out += [res.reward, res.safety_reward, res.terminated, res.truncated, *(res.info[f] for f in INFO_FIELDS)]
    return out


@pytest.mark.parametrize("scenario,n_av,interval,seed", [("lveb", 2, 5, 3), ("ij", 2, 1, 1), ("rpc", 3, 5, 9)])
def test_one_tiled_world_plays_the_single_world_episode(scenario, n_av, interval, seed, tiles):
    """K = 1 on the tiled net (ids prefixed, every call through WorldAPI) gives the same observations, rewards,
    flags and info as MASCSSimulation on the scenario's own net, step for step: the translation of ids and
    coordinates loses nothing."""
    runs = []
    for tiled in (False, True):
        rng = np.random.default_rng(0)
        if tiled:
            sim = TiledSimulation(scenario, n_av=n_av, num_worlds=1, decision_interval=interval, tile_cache=tiles)
            world = sim.worlds[0]
            trace = [_record(sim.reset(seeds=[seed])[0])]
            while sim.active[0] and len(trace) < 40:
                res = sim.step(_legal(rng, world._mask)[None])[0]
                trace.append(_record(res.obs, res))
        else:
            sim = world = MASCSSimulation(scenario, n_av=n_av, decision_interval=interval)
            trace = [_record(sim.reset(seed=seed))]
            while sim.alive.any() and sim.t < sim.horizon and len(trace) < 40:
                res = sim.step(_legal(rng, world._mask))
                trace.append(_record(res.obs, res))
        sim.close()
        runs.append(trace)
    single, tiled = runs
    assert len(single) == len(tiled) > 10
    for t, (a, b) in enumerate(zip(single, tiled)):
        for i, (x, y) in enumerate(zip(a, b)):
            assert np.array_equal(x, y), f"decision {t}, field {i} differs between the tiled and the single world"


def test_worlds_stay_apart_step_in_lockstep_and_idle_when_done(tiles):
    K = 3
    sim = TiledSimulation("lveb", n_av=2, num_worlds=K, decision_interval=5, horizon=60, tile_cache=tiles)
    assert (sim.step_length, sim.dt) == (0.1, 0.5)  # what the recipes' discount reads (env_step_length)
    obs = sim.reset(seeds=[10, 11, 12])
    assert len(obs) == K and all(o["action_mask"].shape == (2, 23) for o in obs)
    # each world drew its own seed's variant, as the single-world core draws it
    drawn = [repr(w.scenario.sample(np.random.default_rng(s), 2)) for w, s in zip(sim.worlds, (10, 11, 12))]
    assert [repr(w.variant) for w in sim.worlds] == drawn and len(set(drawn)) == K
    rng = np.random.default_rng(0)
    api, tiles = sim.backend.api, sim.tiles
    decisions, idled = 0, []
    while sim.active.any():
        before = sim.active.copy()
        act = np.zeros((K, 2), dtype=np.int64)
        for k in np.flatnonzero(before):
            act[k] = _legal(rng, sim.worlds[k]._mask)
        res = sim.step(act)
        decisions += 1
        assert [r is None for r in res] == list(~before), "idle worlds return None, active worlds a result"
        # every vehicle and pedestrian of the simulation lies in the copy of the world its id names
        for domain in (api.vehicle, api.person):
            for full in domain.getIDList():
                x, y = domain.getPosition(full)
                assert tiles.world_of(x, y) == int(full.split("_", 1)[0][1:]), (full, x, y)
        for k in np.flatnonzero(sim.active):  # the masks of one stacked call are each world's own
            assert sim.worlds[k]._decision.mask is not None
            assert np.array_equal(sim.worlds[k]._mask, sim.worlds[k]._action_mask())
        ts = {sim.worlds[k].t for k in np.flatnonzero(before)}
        assert len(ts) == 1, f"the active worlds are out of step: {ts}"
        idled += [k for k in np.flatnonzero(before & ~sim.active)]
    assert sorted(idled) == list(range(K)) and decisions <= 60 // 5
    with pytest.raises(RuntimeError, match="every world's episode is over"):
        sim.step(np.zeros((K, 2), dtype=np.int64))
    # a new reset of all worlds starts them together again, at t = 0
    sim.reset(seeds=[20, 21, 22])
    assert sim.active.all() and {w.t for w in sim.worlds} == {0}
    sim.close()


def test_bad_input_is_refused_with_the_fix(tiles):
    with pytest.raises(ValueError, match="num_worlds must be an integer >= 1.*got 0"):
        TiledSimulation("lveb", num_worlds=0)
    with pytest.raises(ValueError, match="drop net_file="):
        TiledSimulation("lveb", num_worlds=2, net_file="x.net.xml")
    sim = TiledSimulation("lveb", n_av=2, num_worlds=2, tile_cache=tiles)
    with pytest.raises(RuntimeError, match="call reset"):
        sim.step(np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(ValueError, match="needs 2 non-negative integer seeds"):
        sim.reset(seeds=[0])
    sim.reset(seeds=[0, 1])
    with pytest.raises(ValueError, match=r"shape \(2, 2\) \(worlds, AVs\)"):
        sim.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(RuntimeError, match="reset by its host"):
        sim.worlds[1].reset(seed=3)
    with pytest.raises(RuntimeError, match="does not step alone"):
        sim.worlds[0].api.simulationStep()
    sim.close()


@pytest.mark.parametrize("scenario,n_av", [("lveb", 2), ("ij", 3)])
def test_stacked_collisions_and_neighbours_are_each_worlds_own(scenario, n_av, tiles):
    """The collisions and neighbour features of all worlds in one call on their stacked rows equal each world's own
    (both modes of the features), at every decision of random legal play until contacts happened."""
    from drs_torchrl.envs.observation import neighbour_features
    from drs_torchrl.envs.world import detect_collisions
    from drs_torchrl.envs.worlds import _Stack

    K = 4
    sim = TiledSimulation(scenario, n_av=n_av, num_worlds=K, decision_interval=5, tile_cache=tiles)
    rng = np.random.default_rng(3)
    contacts = checks = 0
    for it in range(3):
        sim.reset(seeds=[100 + it * K + k for k in range(K)])
        while sim.active.any():
            act = np.zeros((K, n_av), dtype=np.int64)
            for k in np.flatnonzero(sim.active):
                act[k] = _legal(rng, sim.worlds[k]._mask)
            res = sim.step(act)
            contacts += sum(int(r.info["collided"].sum()) for r in res if r is not None)
            worlds = [w.world for w in sim.worlds]
            stack = _Stack(worlds)
            for w, col in zip(worlds, stack.collisions(n_av)):
                own = detect_collisions(w, n_av)
                for name in ("collided", "collided_with", "collided_ahead", "impact_speed"):
                    assert np.array_equal(getattr(own, name), getattr(col, name)), name
            lw = sim.worlds[0].lane_width
            for full in (True, False):
                for w, nb in zip(worlds, stack.neighbours(lw, full)):
                    own = neighbour_features(w.w, lw) if full else neighbour_features(w.w, lw, w.n_live, slots=False)
                    assert (own.features is None) == (nb.features is None)
                    assert own.features is None or np.array_equal(own.features, nb.features)
                    assert np.array_equal(own.front_gap, nb.front_gap)
                    assert all(np.array_equal(own.obstacle[k], nb.obstacle[k]) for k in own.obstacle)
                    checks += 1
    sim.close()
    assert checks > 50 and contacts > 0


def test_the_batched_worlds_play_what_each_world_computes_alone(tiles, monkeypatch):
    """The same K=3 episodes (seeds, actions) with the worlds' kinematics, collisions, neighbour features, rewards
    and masks computed in one call on their stacked rows, and with each world computing its own: identical
    results."""
    from drs_torchrl.envs import worlds as W
    from drs_torchrl.envs.observation import neighbour_features
    from drs_torchrl.envs.world import detect_collisions

    def play():
        K = 3
        sim = TiledSimulation("rpc", n_av=3, num_worlds=K, decision_interval=5, horizon=100, tile_cache=tiles)
        rng = np.random.default_rng(5)
        trace = [_record(o) for o in sim.reset(seeds=[40, 41, 42])]
        while sim.active.any():
            act = np.zeros((K, 3), dtype=np.int64)
            for k in np.flatnonzero(sim.active):
                act[k] = _legal(rng, sim.worlds[k]._mask)
            trace += [_record(r.obs, r) for r in sim.step(act) if r is not None]
        sim.close()
        return trace

    batched = play()
    monkeypatch.setattr(W._Stack, "collisions", lambda self, n_av: [detect_collisions(w, n_av) for w in self._worlds])
    monkeypatch.setattr(W._Stack, "neighbours", lambda self, lane_width, full: [
        neighbour_features(w.w, lane_width) if full else neighbour_features(w.w, lane_width, w.n_live, slots=False)
        for w in self._worlds])
    monkeypatch.setattr(W.TiledSimulation, "_rewards", staticmethod(lambda worlds, sensed, cols, nbs: [None] * len(worlds)))
    monkeypatch.setattr(W.TiledSimulation, "_fill_masks", lambda self, worlds: None)
    monkeypatch.setattr(W.TiledSimulation, "_kinematics", staticmethod(
        lambda worlds, acts: [w._kinematics(a) for w, a in zip(worlds, acts)]))
    alone = play()
    assert len(batched) == len(alone) > 20
    for t, (a, b) in enumerate(zip(batched, alone)):
        assert all(np.array_equal(x, y) for x, y in zip(a, b)), f"record {t} differs"


def test_evaluation_envs_are_one_world_whatever_training_used(tiles, monkeypatch):
    """collector.num_worlds shapes the training env only: the evaluation env of the same config is the one-world
    MASCSEnv on the scenario's own net (the fixed evaluation seeds play the same episodes whatever K trained)."""
    from drs_torchrl.envs import MASCSEnv, MASCSTiledEnv
    from drs_torchrl.training import make_env_factory

    monkeypatch.setenv("DRS_TORCHRL_TILE_CACHE", str(tiles))
    cfg = {"env": {"horizon": 40, "decision_interval": 5},
           "collector": {"num_worlds": 4, "frames_per_batch": 32, "num_workers": 1}}
    train, evaluate = make_env_factory(cfg, "drs_ppo", training=True)(), make_env_factory(cfg, "drs_ppo")()
    assert isinstance(train.base_env, MASCSTiledEnv) and train.batch_size == (4,)
    assert isinstance(evaluate.base_env, MASCSEnv) and evaluate.batch_size == ()
    train.close()
    evaluate.close()
