"""Many worlds in one SUMO process, the prototype measurement of issue 27: SUMO's and Python's CPU time per
world-decision with K copies of a scenario in one libsumo simulation.

For each scenario and K, the K-world net of :func:`drs_torchrl.sumo_nets.tiles.tiled_net` is loaded in one libsumo
simulation with the env's command line (:func:`drs_torchrl.envs.driver.sumo_args`) and every world is populated
with the real scenario: its own ``sample`` (world ``w`` of episode ``e`` draws from seed ``base + e * K + w``),
``populate``, AV insertion and ``after_insert``, run through the scenario's own :class:`ScenarioAPI` on an adapter
(:class:`WorldSim`, a :class:`MASCSSimulation` per world that never starts SUMO itself) whose TraCI domains prefix
the ids with ``w<w>_`` and shift y by the world's offset. Then decisions of ``decision_interval=5`` simulation steps
run in lockstep. Each step:

1. per world, the Python of ``MASCSSimulation._advance`` before the move (bicycle step of the held action, on-road
   test); the action is ``HOLD`` (keep speed, straight), replaced by the nearest legal one as ``step`` /
   ``repeat_action`` would;
2. SUMO: ``move_avs`` (the env's ``moveToXY`` + ``setSpeed``) of every live AV of every world, with global ids and
   shifted y;
3. per world, the rest of ``_advance`` before the step (pose write-back, lanes, off-road removal) and the scenario's
   triggers (``control``);
4. SUMO: one ``simulationStep`` for all worlds, then one read of every vehicle and person of every world with the
   getters :class:`~drs_torchrl.envs.world.WorldReader` calls (``getIDList``, ``getPosition``, ``getAngle``,
   ``getSpeed``, ``getAcceleration``, ``getLaneIndex``; ``getLength`` / ``getWidth`` once per vehicle), bucketed by
   world;
5. per world, the Python of ``_advance`` after the step on that world's state: the real ``WorldReader.read`` (fed
   the values just read, no SUMO calls), ``detect_collisions``, ``neighbour_features``, the env's ``_rewards``
   (``task_reward``, ``safety_reward``, ``conflicts``), ``_decide`` (``action_mask`` on a ``MaskState``), at the
   decision's last sub-step ``_graph`` (``perception``, ``node_features``, ``graph_views``), and the repeat's sums.

So the per-world Python is today's env code, called on each tiled world (not a stand-in measured on world 0). Times
are ``time.process_time`` (CPU of this process; libsumo runs in it): **SUMO** = steps 2 and 4, **Python** = steps 1,
3 (without the triggers) and 5, **triggers** = ``control``. A world-decision is one decision of one world whose
episode is still running; a finished world idles (its background traffic still costs SUMO time) until every world
has finished or the horizon is reached, then all reset together: one ``libsumo.load`` of the K-world net plus the
populate, timed apart (**load**, **populate**).

Checks, outside the timed parts, after every simulation step: every vehicle (AVs included) and person in SUMO lies
in its own world's bounding box (nothing was mapped into another world) and on its own world's edges; every world's participants
departed at the same simulation time. ``--check`` first compares K=1 with a plain ``MASCSSimulation`` on the
untiled net (same seed, same held actions): world states, rewards and observations must agree.

Usage::

    nice python benchmarks/k_worlds.py                                   # lveb and ij, K = 1 4 16 64
    nice python benchmarks/k_worlds.py --scenarios lveb --ks 1 4 --check --env-ref --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

import libsumo

from drs_torchrl.contract import INFO_FIELDS, N_ACTIONS
from drs_torchrl.envs._util import wrap
from drs_torchrl.envs.actions import ACTION_TABLE, HOLD, bicycle_step
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.driver import configure_av, move_avs, sumo_args
from drs_torchrl.envs.masks import nearest_legal
from drs_torchrl.envs.observation import neighbour_features
from drs_torchrl.envs.stepping import StepResult
from drs_torchrl.envs.validation import check_legal_actions
from drs_torchrl.envs.world import AVState, centre_pose, detect_collisions
from drs_torchrl.sumo_nets.tiles import tiled_net

DI = 5  # simulation steps per decision
clock = time.process_time


# ---------------------------------------------------------------------------------------------------- the adapter
class _Ids:
    """One global ``getIDList`` per step, bucketed by world (what the per-world ``getIDList`` of the hooks reads)."""

    def __init__(self, dom):
        self.dom, self.buckets = dom, None

    def invalidate(self):
        self.buckets = None

    def of(self, w: int) -> list[str]:
        if self.buckets is None:
            b: dict[int, list[str]] = {}
            for gid in self.dom.getIDList():
                j = gid.index("_")
                b.setdefault(int(gid[1:j]), []).append(gid[j + 1:])
            self.buckets = b
        return self.buckets.get(w, [])


class _Domain:
    """A TraCI domain (vehicle / person) of one world: ids prefixed, y shifted; what the scenario hooks call."""

    def __init__(self, dom, ids: _Ids, w: int, prefix: str, dy: float):
        self._d, self._ids, self._w, self._p, self._dy = dom, ids, w, prefix, dy

    def getIDList(self):
        return self._ids.of(self._w)

    def getPosition(self, i):
        x, y = self._d.getPosition(self._p + i)
        return x, y - self._dy

    def add(self, vid, route, **kw):  # vehicle.add
        self._ids.invalidate()
        return self._d.add(self._p + vid, self._p + route, **kw)

    def remove(self, vid, *a):
        self._ids.invalidate()
        return self._d.remove(self._p + vid, *a)

    def __getattr__(self, name):
        f = getattr(self._d, name)
        p = self._p
        return lambda i, *a, **kw: f(p + i, *a, **kw)


class _PersonDomain(_Domain):
    def add(self, pid, edge, pos, **kw):
        self._ids.invalidate()
        return self._d.add(self._p + pid, self._p + edge, pos, **kw)

    def appendWalkingStage(self, pid, edges, arrival_pos, *a, **kw):
        return self._d.appendWalkingStage(self._p + pid, [self._p + e for e in edges], arrival_pos, *a, **kw)


class _WorldAPI:
    def __init__(self, vehicle, person):
        self.vehicle, self.person = vehicle, person

    def simulationStep(self):  # pragma: no cover - the worlds step together, never one alone
        raise RuntimeError("a world must not step the shared simulation")


class _Replay:
    """The getters :meth:`WorldReader.read` calls, answered from the values the shared read fetched (no SUMO)."""

    def __init__(self):
        self.ids, self.dims, self.pos, self.ang, self.spd, self.acc, self.lane = [], {}, {}, {}, {}, {}, {}

    def getIDList(self):
        return self.ids

    def getLength(self, i):
        return self.dims[i][0]

    def getWidth(self, i):
        return self.dims[i][1]

    def getPosition(self, i):
        return self.pos[i]

    def getAngle(self, i):
        return self.ang[i]

    def getSpeed(self, i):
        return self.spd[i]

    def getAcceleration(self, i):
        return self.acc[i]

    def getLaneIndex(self, i):
        return self.lane[i]


class WorldSim(MASCSSimulation):
    """One world of the tiled net: the env core with its SUMO face prefixed / shifted; it never starts SUMO."""

    def __init__(self, scenario, n_av, w, tn, vids: _Ids, pids: _Ids, road=None):
        super().__init__(scenario, n_av, decision_interval=DI)
        if road is not None:  # one drivable area (world-local coordinates) and its rasters for every world
            self.road = road
            self.lane_y, self.lane_width = road.lane_y, road.lane_width
            self.on_road, self.off_road_distance, self.av_lane_index = road.on_road, road.off_road_distance, road.lane_index
        self.w, self.prefix, self.dy = w, tn.prefix(w), tn.offsets[w][1]
        self.gids = tuple(self.prefix + a for a in self.agents)
        self._facade = _WorldAPI(_Domain(libsumo.vehicle, vids, w, self.prefix, self.dy),
                                 _PersonDomain(libsumo.person, pids, w, self.prefix, self.dy))
        self._read_api = self._facade
        self.rv, self.rp = _Replay(), _Replay()
        self._replay_api = _WorldAPI(self.rv, self.rp)
        self.running = False

    @property
    def api(self):
        return self._facade

    def _read_world(self):
        self.world = self.reader.read(self._read_api, self.agents, self.alive, self.avs, self.on_road)
        return self.world

    # -- the episode start of MASCSSimulation._start_episode, split around the one shared simulationStep
    def start_insert(self, seed: int) -> None:
        self._seed = int(seed)
        rng = np.random.default_rng(self._seed)
        sc, spec, ctx = self.scenario, self.spec, self.scenario_api
        self.t = 0
        self.alive = np.ones(self.n_av, dtype=bool)
        self.reader.reset()
        self.avs = AVState.empty(self.n_av)
        ctx.added.clear()
        self._variant = sc.sample(rng, self.n_av)
        sc.populate(ctx, self._variant)
        for av, p in zip(self.agents, self._variant.av):
            ctx.place(av, p, vtype=spec.av_vtype)

    def start_after_step(self) -> None:
        sc, ctx, avs = self.scenario, self.scenario_api, self.avs
        V = self.api.vehicle
        present = set(V.getIDList())
        missing = [a for a in ctx.added if a not in present]
        if missing:
            raise RuntimeError(f"world {self.w}: SUMO did not insert {missing} (seed {self._seed})")
        for i, av in enumerate(self.agents):
            configure_av(self.api, av, self.av_driver, sc.v_max, sc.v_des)
            avs.length[i], avs.width[i] = V.getLength(av), V.getWidth(av)
            avs.pose[i] = (*centre_pose(V, av, avs.length[i]), V.getSpeed(av))
        avs.lane = self.av_lane_index(avs.pose[:, 1])
        sc.after_insert(ctx, self._variant)
        self._read_api = self._facade
        self._read_world()
        self._read_api = self._replay_api
        self._observe()
        self.running = True

    # -- a decision: what step() and repeat_action do around _advance
    def begin_decision(self) -> None:
        act = nearest_legal(np.full(self.n_av, HOLD, dtype=np.int64), self._mask)
        check_legal_actions(act, self._mask, np.flatnonzero(self.alive), self.agents, N_ACTIONS)
        self.act, self.sub = act, 0
        A = self.n_av
        self.acc_task, self.acc_safe = np.zeros(A, dtype=np.float32), np.zeros(A, dtype=np.float32)
        self.info_sum = {n: np.zeros(A) for n in ("speed", "lat_accel", "lon_accel")}
        self.flags = {n: np.zeros(A, dtype=bool) for n in ("collided", "off_road", "arrived")}
        self.coll_with, self.coll_ahead, self.alive_steps = np.zeros(A, np.int64), np.zeros(A, bool), np.zeros(A)

    # -- MASCSSimulation._advance (av_driver "model"), split at the SUMO calls
    def advance_pre(self):
        if self.sub:
            self.act = nearest_legal(self.act, self._mask)
        self.alive0 = self.alive.copy()
        A, sc, avs, dt = self.n_av, self.scenario, self.avs, self.step_length
        act = self.act
        live = np.flatnonzero(self.alive)
        was_alive = self.alive.copy()
        acc, steer = np.where(was_alive, ACTION_TABLE[act].T, 0.0)
        s = avs.pose
        v0 = s[:, 3].copy()
        xn, yn, pn, vn = bicycle_step(s[:, 0], s[:, 1], s[:, 2], s[:, 3], acc, steer, dt, sc.v_max)
        lon_acc = (vn - v0) / dt
        yaw = wrap(pn - s[:, 2]) / dt
        lat_acc = 0.5 * (v0 + vn) * yaw
        off_road = np.zeros(A, dtype=bool)
        off_road[live] = ~self.on_road(xn[live], yn[live])
        on = live[~off_road[live]]
        self._st = (live, was_alive, acc, steer, xn, yn, pn, vn, lon_acc, yaw, lat_acc, off_road)
        return on, xn, yn + self.dy, pn, vn

    def advance_mid(self, failed) -> None:
        live, was_alive, acc, steer, xn, yn, pn, vn, lon_acc, yaw, lat_acc, off_road = self._st
        avs, s = self.avs, self.avs.pose
        off_road[failed] = True
        s[live] = np.stack((xn, yn, wrap(pn), vn), 1)[live]
        avs.accel[live], avs.yaw_rate[live] = lon_acc[live], yaw[live]
        avs.update_lanes(self.av_lane_index, self.step_length)
        for i in np.flatnonzero(off_road):
            self._remove_av(i)

    def control(self) -> None:
        self.scenario.control(self.scenario_api, self._variant)

    def advance_post(self, observe: bool, full: bool) -> StepResult:
        live, was_alive, acc, steer, xn, yn, pn, vn, lon_acc, yaw, lat_acc, off_road = self._st
        A, sc, s = self.n_av, self.scenario, self.avs.pose
        self.t += 1
        world = self._read_world()
        col = detect_collisions(world, A)
        arrived = self.alive & ~col.collided & (s[:, 0] >= sc.goal_x)
        nb = neighbour_features(world.w, self.lane_width) if observe or full else neighbour_features(
            world.w, self.lane_width, world.n_live, slots=False)
        task, safe = self._rewards(world, nb, col, off_road, lon_acc, lat_acc, acc, steer, live, was_alive)
        done = col.collided | arrived
        for i in np.flatnonzero(done):
            self._remove_av(i)
        if done.any():
            self._read_world()
            nb = None
        obs = self._observe(nb) if observe else self._decide(nb)
        speed, lat_a, lon_a = np.where(was_alive, np.stack((s[:, 3], lat_acc, lon_acc)), 0.0).astype(np.float32)
        info = {"speed": speed, "lat_accel": lat_a, "lon_accel": lon_a, "collided": col.collided,
                "collided_with": col.collided_with, "collided_ahead": col.collided_ahead, "off_road": off_road,
                "arrived": arrived}
        assert tuple(info) == INFO_FIELDS
        res = StepResult(obs, task, safe, ~self.alive, self.alive & (self.t >= self.horizon), info)
        # repeat_action's sums over the sub-steps
        self.acc_task += res.reward
        self.acc_safe += res.safety_reward
        self.alive_steps += self.alive0
        for n in self.info_sum:
            self.info_sum[n] += np.where(self.alive0, res.info[n], 0.0)
        for n in self.flags:
            self.flags[n] |= res.info[n]
        first = self.coll_with == 0
        self.coll_ahead = np.where(first, res.info["collided_ahead"], self.coll_ahead)
        self.coll_with = np.where(first, res.info["collided_with"], self.coll_with)
        self.sub += 1
        return res

    def over(self) -> bool:
        return not self.alive.any() or self.t >= self.horizon

    def end_decision(self):
        """The decision's observation (``step`` builds the graph views once, after the repeat)."""
        return self._graph()


# ---------------------------------------------------------------------------------------------------- the run
def shared_read(worlds, active_mask, check_tn=None) -> int:
    """Step 4's read: every vehicle and person of every running world with WorldReader's getters, bucketed by world
    into its replay. Returns the number of participants read."""
    V, P = libsumo.vehicle, libsumo.person
    for wd in worlds:
        if active_mask[wd.w]:
            wd.rv.ids, wd.rp.ids = [], []
    n = 0
    for gid in V.getIDList():
        j = gid.index("_")
        w = int(gid[1:j])
        if not active_mask[w]:
            continue
        wd = worlds[w]
        lid = gid[j + 1:]
        rv = wd.rv
        rv.ids.append(lid)
        if lid in wd.agents:  # the env holds the AVs' state itself
            continue
        n += 1
        rd = wd.reader
        if lid in rd.parked:
            if lid not in rd._parked_rows:
                rv.dims[lid] = (V.getLength(gid), V.getWidth(gid))
                x, y = V.getPosition(gid)
                rv.pos[lid], rv.ang[lid] = (x, y - wd.dy), V.getAngle(gid)
            continue
        if lid not in rd._dims:
            rv.dims[lid] = (V.getLength(gid), V.getWidth(gid))
        x, y = V.getPosition(gid)
        rv.pos[lid] = (x, y - wd.dy)
        rv.ang[lid], rv.spd[lid], rv.acc[lid], rv.lane[lid] = (V.getAngle(gid), V.getSpeed(gid),
                                                                V.getAcceleration(gid), V.getLaneIndex(gid))
    for gid in P.getIDList():
        j = gid.index("_")
        w = int(gid[1:j])
        if not active_mask[w]:
            continue
        wd = worlds[w]
        lid = gid[j + 1:]
        rp = wd.rp
        rp.ids.append(lid)
        n += 1
        x, y = P.getPosition(gid)
        rp.pos[lid], rp.ang[lid], rp.spd[lid] = (x, y - wd.dy), P.getAngle(gid), P.getSpeed(gid)
    return n


def check_worlds(tn, worlds) -> int:
    """Every participant in SUMO lies in its own world's box and, for vehicles, on its own world's edges. Returns
    the number of participants checked; raises on a stray one."""
    V, P = libsumo.vehicle, libsumo.person
    n = 0
    for dom, is_veh in ((V, True), (P, False)):
        for gid in dom.getIDList():
            w = int(gid[1:gid.index("_")])
            x, y = dom.getPosition(gid)
            # a margin of a car length: SUMO reports the front bumper, which may stand past a dead end's lane end
            if tn.world_of(x, y, margin=6.0) != w:
                raise AssertionError(f"{gid} of world {w} at ({x:.1f}, {y:.1f}) is outside its world's box "
                                     f"{tn.world_bounds(w)}")
            road = dom.getRoadID(gid)
            if not road.lstrip(":").startswith(tn.prefix(w)):
                raise AssertionError(f"{gid} of world {w} is on {road!r}, an edge of another world")
            n += 1
    return n


def start_all(tn, worlds, seeds, sumo_seed, vids, pids, first: bool):
    """Load (or start) SUMO with the K-world net and populate every world; ``(load s, populate s, wall load s)``."""
    args = sumo_args(tn.net_file, tn.additional_files, 0.1, sumo_seed, "model", False)
    w0, c0 = time.perf_counter(), clock()
    if first:
        libsumo.start(["sumo", *args])
    else:
        libsumo.load(args)
    c1, w1 = clock(), time.perf_counter()
    vids.invalidate()
    pids.invalidate()
    for wd, s in zip(worlds, seeds):
        wd.start_insert(s)
    libsumo.simulationStep()
    vids.invalidate()
    pids.invalidate()
    for wd in worlds:
        wd.start_after_step()
    c2 = clock()
    # every world's episode starts at the same simulation time
    deps = {round(libsumo.vehicle.getDeparture(g), 6) for g in libsumo.vehicle.getIDList()}
    if len(deps) != 1:
        raise AssertionError(f"the worlds' vehicles departed at different times: {sorted(deps)}")
    return c1 - c0, c2 - c1, w1 - w0, deps.pop()


def run_config(scenario: str, K: int, n_av: int, episodes: int, seed_base: int, check: bool, first: bool,
               max_decisions: int | None = None, trace: list | None = None):
    tn = tiled_net(scenario, K)
    vids, pids = _Ids(libsumo.vehicle), _Ids(libsumo.person)
    worlds = [WorldSim(scenario, n_av, 0, tn, vids, pids)]
    road = worlds[0].road
    # the mask's road raster is built once per Road (per process in the env): build it before anything is timed
    road.box_fits(0.0, 1.0, 0.0, 1.0, heading=worlds[0].scenario.road_heading)
    worlds += [WorldSim(scenario, n_av, w, tn, vids, pids, road=road) for w in range(1, K)]
    horizon = worlds[0].horizon
    T = dict(s_move=0.0, s_step=0.0, s_read=0.0, py=0.0, ctl=0.0)
    loads, pops, wall_loads = [], [], []
    wdec = steps = reads = checked = 0
    for e in range(episodes):
        seeds = [seed_base + e * K + w for w in range(K)]
        ld, pp, wl, dep = start_all(tn, worlds, seeds, seeds[0], vids, pids, first and e == 0)
        loads.append(ld), pops.append(pp), wall_loads.append(wl)
        n_dec = math.ceil(horizon / DI) if max_decisions is None else max_decisions
        for d in range(n_dec):
            act_w = [wd for wd in worlds if wd.running]
            if not act_w:
                break
            c = clock()
            for wd in act_w:
                wd.begin_decision()
            T["py"] += clock() - c
            wdec += len(act_w)
            in_dec = list(act_w)
            for sub in range(DI):
                if not in_dec:
                    break
                last = sub == DI - 1
                active = np.zeros(K, dtype=bool)
                active[[wd.w for wd in in_dec]] = True
                c0 = clock()
                moves = [wd.advance_pre() for wd in in_dec]
                c1 = clock()
                V, err = libsumo.vehicle, libsumo.TraCIException
                failed = [move_avs(V, wd.gids, on, xn, yn, pn, vn, wd.avs.length, err)
                          for wd, (on, xn, yn, pn, vn) in zip(in_dec, moves)]
                c2 = clock()
                for wd, f in zip(in_dec, failed):
                    wd.advance_mid(f)
                c3 = clock()
                for wd in in_dec:
                    wd.control()
                c4 = clock()
                libsumo.simulationStep()
                vids.invalidate()
                pids.invalidate()
                c5 = clock()
                reads += shared_read(worlds, active)
                c6 = clock()
                nxt = []
                for wd in in_dec:
                    wd.advance_post(observe=False, full=last)
                    if wd.over() or last:
                        wd.end_decision()
                        if wd.over():
                            wd.running = False
                    else:
                        nxt.append(wd)
                c7 = clock()
                steps += 1
                T["py"] += (c1 - c0) + (c3 - c2) + (c7 - c6)
                T["s_move"] += c2 - c1
                T["ctl"] += c4 - c3
                T["s_step"] += c5 - c4
                T["s_read"] += c6 - c5
                if trace is not None:
                    trace.append(worlds[0].world.w.copy())
                if check:  # after every simulation step, outside the timed parts
                    checked += check_worlds(tn, worlds)
                in_dec = nxt
            if trace is not None:
                trace.append(("decision", worlds[0].acc_task.copy(), worlds[0].acc_safe.copy()))
        for wd in worlds:
            wd.running = False
    per = {k: 1e3 * v / max(wdec, 1) for k, v in T.items()}
    sumo_ms = per["s_move"] + per["s_step"] + per["s_read"]
    return dict(scenario=scenario, K=K, n_av=n_av, episodes=episodes, world_decisions=wdec, steps=steps,
                live_share=wdec / (K * episodes * math.ceil(horizon / DI)),
                participants_read_per_step=reads / max(steps, 1),
                sumo_ms=sumo_ms, move_ms=per["s_move"], step_ms=per["s_step"], read_ms=per["s_read"],
                python_ms=per["py"], trigger_ms=per["ctl"], total_ms=sumo_ms + per["py"] + per["ctl"],
                load_s=float(np.mean(loads)), load_wall_s=float(np.mean(wall_loads)),
                populate_s=float(np.mean(pops)), checked=checked, depart=dep, net=str(tn.net_file))


def env_reference(scenario: str, n_av: int, episodes: int, seed_base: int, trace: list | None = None):
    """Today's env on the untiled net, one world: CPU ms per decision of ``MASCSSimulation.step`` (HOLD, nearest
    legal), resets not timed."""
    sim = MASCSSimulation(scenario, n_av, decision_interval=DI)
    t = 0.0
    n = 0
    try:
        for e in range(episodes):
            sim.reset(seed=seed_base + e)
            while sim.t < sim.horizon and sim.alive.any():
                act = nearest_legal(np.full(n_av, HOLD, dtype=np.int64), sim._mask)
                c = clock()
                res = sim.step(act)
                t += clock() - c
                n += 1
                if trace is not None:
                    trace.append(("decision", res.reward.copy(), res.safety_reward.copy()))
    finally:
        sim.close()
    return dict(scenario=scenario, decisions=n, env_ms=1e3 * t / max(n, 1))


def agreement(scenario: str, n_av: int, seed: int) -> dict:
    """K=1 on the tiled net against the plain env on the untiled net, one episode: the per-decision reward sums and
    the final world must be identical (same seed, same held actions)."""
    tr_env: list = []
    sim = MASCSSimulation(scenario, n_av, decision_interval=DI)
    sim.reset(seed=seed)
    worlds_env = []
    while sim.t < sim.horizon and sim.alive.any():
        act = nearest_legal(np.full(n_av, HOLD, dtype=np.int64), sim._mask)
        res = sim.step(act)
        tr_env.append((res.reward.copy(), res.safety_reward.copy()))
        worlds_env.append(sim.world.w.copy())
    sim.close()
    tr: list = []
    run_config(scenario, 1, n_av, 1, seed, check=True, first=True, trace=tr)
    libsumo.close()
    dec = [(a, b) for tag, a, b in (x for x in tr if isinstance(x, tuple))]
    ws = []
    last = None
    for x in tr:
        if isinstance(x, tuple):
            ws.append(last)
        else:
            last = x
    n = min(len(dec), len(tr_env))
    rew = max((float(np.abs(a - c).max()) + float(np.abs(b - d).max()) for (a, b), (c, d) in zip(dec[:n], tr_env[:n])),
              default=0.0)
    wdev = max((float(np.abs(a - b).max()) if a.shape == b.shape else math.inf for a, b in zip(ws[:n], worlds_env[:n])),
               default=0.0)
    return dict(scenario=scenario, seed=seed, decisions_env=len(tr_env), decisions_tiled=len(dec),
                reward_max_abs_diff=rew, world_max_abs_diff=wdev)


#: the per-world Python of a step, by function (cProfile's cumulative time; nested entries overlap their parents)
PROFILED = (
    ("WorldSim.advance_pre", "k_worlds.py", "advance_pre"), ("WorldSim.advance_mid", "k_worlds.py", "advance_mid"),
    ("WorldSim.advance_post", "k_worlds.py", "advance_post"), ("  WorldReader.read", "world.py", "read"),
    ("  detect_collisions", "world.py", "detect_collisions"),
    ("  neighbour_features", "observation.py", "neighbour_features"), ("  MASCSSimulation._rewards", "core.py", "_rewards"),
    ("  MASCSSimulation._decide", "core.py", "_decide"), ("    action_mask", "masks.py", "action_mask"),
    ("WorldSim.end_decision (_graph)", "k_worlds.py", "end_decision"),
    ("WorldSim.begin_decision", "k_worlds.py", "begin_decision"),
)


def profile(scenarios, K: int, n_av: int, seed_base: int) -> int:
    import cProfile
    import pstats

    first = True
    for sc in scenarios:
        tiled_net(sc, K)
        pr = cProfile.Profile()
        pr.enable()
        r = run_config(sc, K, n_av, 1, seed_base, False, first)
        pr.disable()
        first = False
        st = pstats.Stats(pr).stats
        n = r["world_decisions"]
        print(f"{sc} K={K}: {n} world-decisions (times under cProfile, ms per world-decision)")
        for label, file, fn in PROFILED:
            cum = sum(v[3] for (f, _, name), v in st.items() if name == fn and f.endswith(file))
            print(f"  {label:32s} {1e3 * cum / n:7.3f}")
    libsumo.close()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["lveb", "ij"])
    ap.add_argument("--ks", nargs="+", type=int, default=[1, 4, 16, 64])
    ap.add_argument("--n-av", type=int, default=2)
    ap.add_argument("--world-episodes", type=int, default=16,
                    help="episodes per world at least this many world-episodes per K (K=1: 16 loads)")
    ap.add_argument("--seed-base", type=int, default=7000)
    ap.add_argument("--check", action="store_true", help="first compare K=1 with the plain env (see module doc)")
    ap.add_argument("--env-ref", action="store_true", help="also time today's env (one world, untiled net)")
    ap.add_argument("--no-world-check", action="store_true", help="skip the per-decision world-box check")
    ap.add_argument("--profile", type=int, default=None, metavar="K",
                    help="instead: cProfile one episode of K worlds per scenario, the per-world Python by function")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.profile is not None:
        return profile(args.scenarios, args.profile, args.n_av, args.seed_base)
    out = dict(agreement=[], rows=[], env=[])
    if args.check:
        for sc in args.scenarios:
            r = agreement(sc, args.n_av, args.seed_base)
            print(json.dumps(r), flush=True)
            out["agreement"].append(r)
    if args.env_ref:
        for sc in args.scenarios:
            r = env_reference(sc, args.n_av, args.world_episodes, args.seed_base)
            print(json.dumps(r), flush=True)
            out["env"].append(r)
    first = True
    for sc in args.scenarios:
        for K in args.ks:
            tiled_net(sc, K)  # built (or found) before anything is timed
            eps = max(1, math.ceil(args.world_episodes / K))
            r = run_config(sc, K, args.n_av, eps, args.seed_base, not args.no_world_check, first)
            first = False
            print(json.dumps(r), flush=True)
            out["rows"].append(r)
    libsumo.close()
    print("\n| scenario | K | world-decisions | live share | SUMO ms (move / step / read) | Python ms | triggers ms "
          "| total ms | total / K=1 | SUMO / K=1 | load s | populate s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sc in args.scenarios:
        rows = [r for r in out["rows"] if r["scenario"] == sc]
        b = rows[0]
        for r in rows:
            print(f"| {sc} | {r['K']} | {r['world_decisions']} | {r['live_share']:.2f} | {r['sumo_ms']:.3f} "
                  f"({r['move_ms']:.3f} / {r['step_ms']:.3f} / {r['read_ms']:.3f}) | {r['python_ms']:.3f} | "
                  f"{r['trigger_ms']:.3f} | {r['total_ms']:.3f} | {r['total_ms'] / b['total_ms']:.2f} | "
                  f"{r['sumo_ms'] / b['sumo_ms']:.2f} | {r['load_s']:.3f} | {r['populate_s']:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
