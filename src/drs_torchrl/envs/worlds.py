"""Many worlds in one SUMO simulation: ``K`` copies of a scenario stepped together, one ``simulationStep`` for all.

libsumo holds one simulation per process, and SUMO itself is cheap per world (a world-step of LVEB costs ~0.02 ms);
what a decision costs is our Python around it. :class:`TiledSimulation` loads a net holding ``K`` disjoint copies
of the scenario's net (:func:`~drs_torchrl.sumo_nets.tiles.tiled_net`: ids prefixed ``w<k>_``, each copy shifted
far from the others) and runs one :class:`~drs_torchrl.envs.core.MASCSSimulation` per copy. Each world sees the
simulation through a :class:`WorldAPI`: the TraCI calls of the core, the driver and the scenarios with the world's
prefix added to ids (vehicles, persons, routes, edges, lanes) and its offset taken off positions, so a world reads
and writes its own local coordinates, and every room of the core (road, masks, observation, rewards, scenarios) runs
unchanged on it.

Episodes. All worlds start their episodes together (one load of the tiled net per :meth:`TiledSimulation.reset`, the
SUMO seed drawn from the worlds' seeds); a world whose episode ended stays *idle* (no AVs, nothing to compute) until
the next reset of all worlds. SUMO's own random draws (BV imperfection, insertion speeds, pedestrian dawdling) come
from one generator per simulation load, so with ``K > 1`` a world's draws depend on the other worlds: a world's
episode is reproducible from the seeds of all ``K`` worlds, not from its own seed alone. Evaluation and the golden
digests use the one-world path (:class:`~drs_torchrl.envs.core.MASCSSimulation`, the scenario's own net).

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.worlds import TiledSimulation
    >>> sim = TiledSimulation("lveb", n_av=2, num_worlds=3, decision_interval=5)
    >>> obs = sim.reset(seeds=[0, 1, 2])
    >>> len(obs), obs[0]["action_mask"].shape
    (3, (2, 23))
    >>> res = sim.step(np.zeros((3, 2), dtype=np.int64))
    >>> [r.reward.shape for r in res], sim.worlds[2].t
    ([(2,), (2,), (2,)], 5)
    >>> sim.close()
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from drs_torchrl.envs.backends import SumoBackend
from drs_torchrl.envs.stepping import StepResult
from drs_torchrl.envs.validation import check_count

__all__ = ["WorldAPI", "TiledSimulation"]


def _global(lane_or_edge: str, prefix: str) -> str:
    """A world's id in the tiled net (an internal id keeps its leading ``:``: ``:C_0_0`` -> ``:w3_C_0_0``)."""
    if lane_or_edge.startswith(":"):
        return ":" + prefix + lane_or_edge[1:]
    return prefix + lane_or_edge


def _local(lane_or_edge: str, prefix: str) -> str:
    """The inverse of :func:`_global`."""
    if lane_or_edge.startswith(":" + prefix):
        return ":" + lane_or_edge[1 + len(prefix):]
    return lane_or_edge[len(prefix):] if lane_or_edge.startswith(prefix) else lane_or_edge


class _Index:
    """The ids of every world, read once per simulation step (one ``getIDList`` per domain, split by prefix)."""

    def __init__(self, api) -> None:
        self._api = api
        self._lists: dict[str, dict[str, list[str]]] = {}

    def invalidate(self) -> None:
        self._lists.clear()

    def ids(self, domain: str, prefix: str) -> list[str]:
        by_world = self._lists.get(domain)
        if by_world is None:
            by_world = self._lists[domain] = {}
            for full in getattr(self._api, domain).getIDList():
                head, sep, tail = full.partition("_")
                by_world.setdefault(head + sep, []).append(tail)
        return by_world.get(prefix, [])


class _Domain:
    """What the vehicle and person domains share: ids prefixed, positions shifted, the id list from the index."""

    _name = ""

    def __init__(self, raw, prefix: str, offset: tuple[float, float], index: _Index) -> None:
        self._raw, self._p, self._index = raw, prefix, index
        self._dx, self._dy = float(offset[0]), float(offset[1])

    def getIDList(self) -> list[str]:
        return list(self._index.ids(self._name, self._p))

    def getPosition(self, oid: str) -> tuple[float, float]:
        x, y = self._raw.getPosition(self._p + oid)
        return x - self._dx, y - self._dy

    def getAngle(self, oid: str) -> float:
        return self._raw.getAngle(self._p + oid)

    def getSpeed(self, oid: str) -> float:
        return self._raw.getSpeed(self._p + oid)

    def setSpeed(self, oid: str, speed: float) -> None:
        self._raw.setSpeed(self._p + oid, speed)

    def remove(self, oid: str, *args) -> None:
        self._raw.remove(self._p + oid, *args)
        self._index.invalidate()


class _Vehicles(_Domain):
    _name = "vehicle"

    def add(self, vid: str, routeID: str, **kwargs: Any) -> None:
        self._raw.add(self._p + vid, self._p + routeID, **kwargs)
        self._index.invalidate()

    def moveToXY(self, vid: str, edgeID: str, laneIndex: int, x: float, y: float, angle: float = -1073741824.0,
                 keepRoute: int = 1, matchThreshold: float = 100.0) -> None:
        self._raw.moveToXY(self._p + vid, self._p + edgeID if edgeID else "", laneIndex, x + self._dx, y + self._dy,
                           angle, keepRoute, matchThreshold)

    def getLaneID(self, vid: str) -> str:
        return _local(self._raw.getLaneID(self._p + vid), self._p)

    def __getattr__(self, name: str):
        # the per-vehicle getters and setters whose only id is the first argument (getLength, setSpeedMode, ...)
        if not name.startswith(("get", "set")):
            raise AttributeError(name)
        fn = getattr(self._raw, name)
        p = self._p

        def call(vid, *args):
            return fn(p + vid, *args)

        setattr(self, name, call)  # built once per world and name; later lookups find it on the instance
        return call


class _Persons(_Domain):
    _name = "person"

    def add(self, pid: str, edgeID: str, pos: float, depart: float = -3, typeID: str = "DEFAULT_PEDTYPE") -> None:
        self._raw.add(self._p + pid, self._p + edgeID, pos, depart=depart, typeID=typeID)
        self._index.invalidate()

    def appendWalkingStage(self, pid: str, edges, arrivalPos: float, *args) -> None:
        self._raw.appendWalkingStage(self._p + pid, [self._p + e for e in edges], arrivalPos, *args)


class _Lanes:
    def __init__(self, raw, prefix: str) -> None:
        self._raw, self._p = raw, prefix

    def getMaxSpeed(self, lane_id: str) -> float:
        return self._raw.getMaxSpeed(_global(lane_id, self._p))


class _Stack:
    """The participants of several worlds in one array: every world's live AVs first (world by world), then every
    world's other participants; ``group`` names each row's world. It reads as one world to the constraints (``w``,
    ``n_live``) and answers the collisions and the neighbour features of all the worlds in one call each, row for
    row what each world computes alone (only rows of one world pair up)."""

    def __init__(self, worlds: list) -> None:
        self.live_counts = counts = [ww.n_live for ww in worlds]
        sizes = [len(ww.w) for ww in worlds]
        #: the live AVs of all worlds (the first rows of ``w``): the stack read as one world
        self.n_live = self.n_av_rows = na = int(sum(counts))
        self.w = np.concatenate([ww.w[: ww.n_live] for ww in worlds] + [ww.w[ww.n_live:] for ww in worlds])
        self.group = np.concatenate([np.full(n, g) for g, n in enumerate(counts)]
                                    + [np.full(m - n, g) for g, (n, m) in enumerate(zip(counts, sizes))])
        av_start = np.cumsum([0, *counts])
        other_start = na + np.cumsum([0, *(m - n for n, m in zip(counts, sizes))])
        #: per world, its rows of the stack: its live AVs, and all its rows in its own order
        self.av_rows = [np.arange(av_start[g], av_start[g + 1]) for g in range(len(worlds))]
        self.rows = [np.concatenate([self.av_rows[g], np.arange(other_start[g], other_start[g + 1])])
                     for g in range(len(worlds))]
        self._worlds = worlds

    def collisions(self, n_av: int) -> list:
        """:func:`~drs_torchrl.envs.world.detect_collisions` of every world."""
        from drs_torchrl.envs.world import Collisions, contacts

        found = contacts(self.w, self.n_av_rows, self.group) if self.n_av_rows else None
        out = []
        for ww, rows in zip(self._worlds, self.av_rows):
            col = Collisions(np.zeros(n_av, dtype=bool), np.zeros(n_av, dtype=np.int64), np.zeros(n_av, dtype=bool),
                             np.full(n_av, np.inf))
            if found is not None and len(rows) and found[4][rows].any():  # the world has boxes near each other
                live = ww.live
                col.collided[live], col.collided_with[live], col.collided_ahead[live], col.impact_speed[live] = (
                    f[rows] for f in found[:4])
            out.append(col)
        return out

    def neighbours(self, lane_width: float, full: bool) -> list:
        """:func:`~drs_torchrl.envs.observation.neighbour_features` of every world: all rows and slots (``full``),
        else the live AVs' front gaps and obstacles."""
        from drs_torchrl.envs.observation import Neighbours, neighbour_features

        if full:
            nb = neighbour_features(self.w, lane_width, group=self.group)
            pick = self.rows
        else:
            nb = neighbour_features(self.w, lane_width, self.n_av_rows, slots=False, group=self.group)
            pick = self.av_rows
        return [Neighbours(None if nb.features is None else nb.features[r], nb.front_gap[r],
                           {k: v[r] for k, v in nb.obstacle.items()}) for r in pick]


class WorldAPI:
    """One world's view of a tiled SUMO simulation: the TraCI domains the env core, its driver and the scenarios
    call (``vehicle``, ``person``, ``lane``), with the world's id ``prefix`` added to every id and its ``offset``
    (m) taken off every position, so the world reads and writes its own local coordinates.

    A world does not step alone: :meth:`simulationStep` refuses (the host steps every world at once).

    Args:
        api: the live simulation's TraCI module (libsumo) or connection.
        prefix: the world's id prefix (``"w3_"``).
        offset: ``(dx, dy)`` of the world's copy of the net from the scenario's own net.
        index: the host's id index (one ``getIDList`` per simulation step for all worlds).

    Examples:
        >>> from drs_torchrl.envs.worlds import TiledSimulation
        >>> sim = TiledSimulation("lveb", n_av=1, num_worlds=2)
        >>> _ = sim.reset(seeds=[0, 1])
        >>> w1 = sim.worlds[1].api
        >>> "av_0" in w1.vehicle.getIDList(), w1.vehicle.getPosition("av_0") == sim.worlds[0].api.vehicle.getPosition("av_0")
        (True, False)
        >>> sim.close()
    """

    def __init__(self, api, prefix: str, offset: tuple[float, float], index: _Index) -> None:
        self.vehicle = _Vehicles(api.vehicle, prefix, offset, index)
        self.person = _Persons(api.person, prefix, offset, index)
        self.lane = _Lanes(api.lane, prefix)
        self.prefix, self.offset = prefix, (float(offset[0]), float(offset[1]))

    def simulationStep(self) -> None:
        raise RuntimeError("a world of a TiledSimulation does not step alone: TiledSimulation.step advances every "
                           "world with one simulationStep")


class TiledSimulation:
    """``num_worlds`` copies of one scenario in one SUMO simulation, stepped in lockstep.

    Every world is a :class:`~drs_torchrl.envs.core.MASCSSimulation` (same arguments for all) on its own copy of the
    scenario's net in a tiled net (:func:`~drs_torchrl.sumo_nets.tiles.tiled_net`, built once and cached). A decision
    of all worlds runs ``decision_interval`` sub-steps; each sub-step moves every active world's AVs, then calls
    ``simulationStep`` once, then reads every active world. A world whose episode is over is idle until the next
    :meth:`reset` of all worlds (see the module doc).

    Args:
        scenario: a registered scenario name.
        n_av: AVs per world.
        num_worlds: ``K``, the worlds of the simulation (>= 1).
        backend: ``"libsumo"`` (one simulation per process) or ``"traci"``.
        tile_cache: folder of the tiled nets (default: :func:`~drs_torchrl.sumo_nets.tiles.tiled_net`'s).
        **core_kwargs: every other :class:`~drs_torchrl.envs.core.MASCSSimulation` argument (``obs_mode``,
            ``decision_interval``, ``horizon``, ``reward``, scenario overrides, ...), the same for every world.

    Raises:
        ValueError: ``num_worlds`` is not an integer >= 1, or an argument the core refuses.
    """

    def __init__(self, scenario: str = "lveb", n_av: int = 2, num_worlds: int = 2, *, backend: str = "libsumo",
                 tile_cache: Any = None, **core_kwargs: Any) -> None:
        from drs_torchrl.envs.core import MASCSSimulation
        from drs_torchrl.sumo_nets.tiles import tiled_net

        if check_count(num_worlds, 1) is None:
            raise ValueError(f"num_worlds must be an integer >= 1 (worlds in the one SUMO simulation), got "
                             f"{num_worlds!r}")
        if "net_file" in core_kwargs or "gui" in core_kwargs:
            raise ValueError("TiledSimulation builds its own tiled net and has no GUI: drop net_file= / gui=")
        self.num_worlds = K = int(num_worlds)
        self.backend = SumoBackend(backend, owner=f"TiledSimulation({scenario!r}, num_worlds={K}) id={id(self):#x}")
        self.worlds = [MASCSSimulation(scenario, n_av, backend=backend, _host=self, **core_kwargs) for _ in range(K)]
        first = self.worlds[0]
        self.tiles = tiled_net(scenario, K, cache_dir=tile_cache)
        self.n_av, self.agents = first.n_av, first.agents
        self.decision_interval, self.horizon = first.decision_interval, first.horizon
        #: the SUMO step (s) and the decision step (s) of every world (as :class:`MASCSSimulation`'s)
        self.step_length, self.dt = first.step_length, first.dt
        self._index: _Index | None = None
        self.active = np.zeros(K, dtype=bool)

    # ---------------------------------------------------------------- episodes
    def reset(self, seeds: Sequence[int]) -> list[dict[str, np.ndarray]]:
        """Start a new episode in every world (world ``k`` draws its variant from ``seeds[k]``); one load of the
        tiled net. Returns the worlds' observations."""
        from drs_torchrl.envs.driver import sumo_args

        seeds = [int(s) for s in seeds]
        if len(seeds) != self.num_worlds or any(check_count(s, 0) is None for s in seeds):
            raise ValueError(f"reset needs {self.num_worlds} non-negative integer seeds (one per world), got {seeds!r}")
        first = self.worlds[0]
        # one SUMO seed for the load: a single world's own seed (as MASCSSimulation loads it, so K = 1 plays the same
        # episodes), else one drawn from all the worlds' seeds (a world's SUMO draws depend on the others anyway)
        sumo_seed = seeds[0] if self.num_worlds == 1 else int(np.random.SeedSequence(seeds).generate_state(1)[0])
        self.backend.start_or_load(sumo_args(self.tiles.net_file, self.tiles.additional_files, first.step_length,
                                             sumo_seed, first.av_driver, False))
        api = self.backend.api
        self._index = _Index(api)
        try:
            for k, (world, seed) in enumerate(zip(self.worlds, seeds)):
                world._api = WorldAPI(api, self.tiles.prefix(k), self.tiles.offsets[k], self._index)
                world._seed = seed
                world._populate(np.random.default_rng(seed), world.scenario, world.spec, world.scenario_api)
            self._sim_step()
            obs = [world._after_insert() for world in self.worlds]
        except BaseException:
            self._release()
            raise
        self.active[:] = True
        return obs

    def step(self, actions) -> list[StepResult | None]:
        """One decision of every active world (``actions`` ``[K, n_av]`` int64; an idle world's row is ignored):
        ``decision_interval`` sub-steps in lockstep. Returns one result per world, ``None`` for idle worlds; a world
        whose episode ends in this decision is idle from the next one on."""
        if self._index is None or not self.backend.live:
            raise RuntimeError("call reset() before step()")
        act = np.asarray(actions)
        if act.shape != (self.num_worlds, self.n_av):
            raise ValueError(f"actions must have shape ({self.num_worlds}, {self.n_av}) (worlds, AVs), got {act.shape}")
        live = [k for k in range(self.num_worlds) if self.active[k]]
        if not live:
            raise RuntimeError("every world's episode is over; call reset()")
        reps = {k: self.worlds[k]._begin_decision(act[k]) for k in live}
        going = list(live)
        while going:
            worlds = [self.worlds[k] for k in going]
            acts = [reps[k].action(w._mask) for k, w in zip(going, worlds)]
            pres = [w._pre_step(reps[k], a, kin) for k, w, a, kin in zip(going, worlds, acts, self._kinematics(worlds, acts))]
            self._sim_step()
            # every world's outcome in three passes: its read, then the collisions and neighbour features of all
            # worlds in one call each on their stacked rows, then its rewards, removals and next state
            sensed = [w._sense(pre[1]) for w, pre in zip(worlds, pres)]
            stack = _Stack([s_[1] for s_ in sensed])
            cols = stack.collisions(self.n_av)
            nbs = stack.neighbours(worlds[0].lane_width, worlds[0]._full_features(reps[going[0]]))
            rewards = self._rewards(worlds, sensed, cols, nbs)
            going = [k for k, w, pre, s_, c, nb, r in zip(going, worlds, pres, sensed, cols, nbs, rewards)
                     if not w._finish_sub_step(reps[k], pre, s_, c, nb, r)]
            self._fill_masks(worlds)
        out: list[StepResult | None] = [None] * self.num_worlds
        for k in live:
            world = self.worlds[k]
            out[k] = world._end_decision(reps[k])
            self.active[k] = world.alive.any() and world.t < world.horizon
        return out

    @staticmethod
    def _kinematics(worlds: list, acts: list) -> list:
        """Every world's bicycle-model step in one call on their concatenated AV rows (row-wise: each world's own
        values)."""
        A = worlds[0].n_av
        kin = worlds[0]._kinematics(np.concatenate(acts), np.concatenate([w.alive for w in worlds]),
                                    np.concatenate([w.avs.pose for w in worlds]))
        return [tuple(x[i * A:(i + 1) * A] for x in kin) for i in range(len(worlds))]

    @staticmethod
    def _rewards(worlds: list, sensed: list, cols: list, nbs: list) -> list:
        """Every world's task and safety rewards in one call on their concatenated per-AV terms (each term is per
        AV: the same values as each world's own call)."""
        args = []
        for w, ((live, was_alive, acc, steer, lon_acc, lat_acc, off_road), world), col, nb in zip(worlds, sensed, cols,
                                                                                                   nbs):
            args.append(w._reward_args(world, nb, col, off_road, lon_acc, lat_acc, acc, steer, live))
        cat = {k: None if args[0][k] is None else np.concatenate([a[k] for a in args]) for k in args[0]}
        task, safe = worlds[0]._reward_values(cat)
        A = worlds[0].n_av
        return [worlds[0]._alive_rewards(task[i * A:(i + 1) * A], safe[i * A:(i + 1) * A], s_[0][1])
                for i, s_ in enumerate(sensed)]

    def _fill_masks(self, worlds: list) -> None:
        """The action masks of the worlds' new states in one call of the constraints on their stacked live AVs
        (row for row what each world computes alone: every constraint is row-wise, and (f) pairs only rows of one
        world, see :class:`~drs_torchrl.envs.masks.MaskState`'s ``group``)."""
        from drs_torchrl.envs.actions import HOLD
        from drs_torchrl.envs.masks import action_mask

        pend = [w for w in worlds if w._decision.mask is None and w.av_driver != "sumo"]
        if len(pend) < 2:
            return  # one world computes its own mask when it is read
        inputs = [w._decision.mask_inputs for w in pend]
        stack = _Stack([i[5] for i in inputs])
        if any(len(i[0]) != n for i, n in zip(inputs, stack.live_counts)):  # pragma: no cover - the core keeps them equal
            raise RuntimeError("a world's live AVs and its world rows disagree")
        cat = [np.concatenate([i[j] for i in inputs]) for j in range(1, 5)]
        first = pend[0]
        ms = first._mask_state((None, *cat, None), world=stack, group=stack.group)
        total = action_mask(ms, np.arange(stack.n_av_rows), stack.n_av_rows, first.constraints)
        for w, live, rows in zip(pend, (i[0] for i in inputs), stack.av_rows):
            mask = np.zeros((w.n_av, total.shape[1]), dtype=bool)
            mask[:, HOLD] = True
            mask[live] = total[rows]
            w._decision.mask = w._restrict(mask)

    def _sim_step(self) -> None:
        self.backend.api.simulationStep()
        self._index.invalidate()

    # ---------------------------------------------------------------- misc
    def close(self) -> None:
        """Close the SUMO simulation (idempotent)."""
        for world in self.worlds:
            world._closed = True
        self._release()

    def _release(self) -> None:
        self.backend.close()
        self._index = None
        self.active[:] = False
        for world in self.worlds:
            world.alive = np.zeros(world.n_av, dtype=bool)

    def __repr__(self) -> str:
        return (f"TiledSimulation(scenario={self.worlds[0].scenario.name!r}, n_av={self.n_av}, "
                f"num_worlds={self.num_worlds}, backend={self.backend.kind!r})")
