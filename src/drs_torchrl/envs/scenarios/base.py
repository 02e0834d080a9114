"""The scenario base class, its typed variants, the scenario-facing simulation API and the shared placement helpers.

A scenario draws a *variant* from the episode seed (:meth:`Scenario.sample`, a :class:`Variant` dataclass),
inserts its actors (:meth:`Scenario.populate`, :meth:`Scenario.after_insert`) and fires its triggers every step
before SUMO advances (:meth:`Scenario.control`). The hooks get a :class:`ScenarioAPI`, the narrow face of the
running simulation (insert vehicles / persons, parked boxes, time to arrival, lane geometry, the TraCI domains).
Every range ``(lo, hi)`` of the spec's ``defaults`` is sampled uniformly and may be overridden per environment.
Positions are SUMO lane positions of the front bumper along the AV road (x grows along the road), gaps are bumper
to bumper.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.scenarios.base import CAR_LEN, formation, rear_bvs
    >>> rng = np.random.default_rng(0)
    >>> lanes, pos = formation(rng, 2, n_lanes=2, x0=100.0, lane0=0, spacing=(12.0, 20.0), side_dx=(-15.0, -5.0))
    >>> lanes, [round(x, 2) for x in pos]
    ([0, 1], [100.0, 91.37])
    >>> [(p.lane, round(p.pos, 2)) for p in rear_bvs(lanes, pos, (0, 1), 100.0, lambda: 12.0, speed=10.0)]
    [(0, 83.5), (1, 74.87)]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Mapping, NamedTuple

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from drs_torchrl.envs.scenarios.registry import ScenarioSpec

__all__ = [
    "CAR_LEN", "Placement", "Variant", "Scenario", "ScenarioAPI", "formation", "rear_bvs", "two_lane_traffic",
    "parked_row", "add_parked",
]

#: length of every car type (m), for gaps
CAR_LEN = 4.5


class Placement(NamedTuple):
    """Where a vehicle is inserted: ``lane`` (driving lane counted from the right, SUMO lane index minus the
    scenario's ``first_drive_lane``), ``pos`` (front bumper along the route's first edge, m), ``speed`` (m/s) and
    ``route`` (``None``: the spec's ``av_route``).

    Examples:
        >>> Placement(1, 120.0, 10.0), Placement(0, 50.0, 8.0, "r_west").route
        (Placement(lane=1, pos=120.0, speed=10.0, route=None), 'r_west')
    """

    lane: int
    pos: float
    speed: float
    route: str | None = None


@dataclass(kw_only=True)
class Variant:
    """One sampled variant of a scenario (subclasses add the scenario's sampled parameters).

    Attributes:
        av: placement of each AV.
        bvs: placement of each background vehicle.
        state: the triggers' mutable state (written by :meth:`Scenario.control`).

    Read access by key (``variant["av_speed"]``, ``"lead" in variant``) is kept for code written against the
    earlier dict variants.

    Examples:
        >>> v = Variant(av=[Placement(0, 50.0, 10.0)])
        >>> v["av"][0].pos, "state" in v, "nope" in v
        (50.0, True, False)
    """

    av: list[Placement]
    bvs: list[Placement] = field(default_factory=list)
    state: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        if key not in self:
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key: object) -> bool:
        return any(f.name == key for f in fields(self))


class ScenarioAPI:
    """What a scenario may do to the running simulation (its hooks get this, not the simulation).

    Attributes:
        api: the TraCI domains of the live simulation (``.vehicle``, ``.person``, ...).
        t: simulation steps since reset; step_length: ``dt`` (s).
        lane_y, lane_width: the AV road's driving lanes (y at its start, right to left) and lane width (m).

    Examples:
        >>> from drs_torchrl.envs.core import MASCSSimulation
        >>> sim = MASCSSimulation("rpc", n_av=2)
        >>> _ = sim.reset(seed=0)
        >>> ctx = sim.scenario_api
        >>> sorted(ctx.parked)[:2], ctx.lane_width, ctx.time_to_arrival(1e4) > 0
        (['parked_0', 'parked_1'], 3.2, True)
        >>> sim.close()
    """

    def __init__(self, sim) -> None:
        self._sim = sim
        self.spec: ScenarioSpec = sim.spec
        #: ids inserted since the last reset (the core checks that SUMO inserted them)
        self.added: list[str] = []

    @property
    def api(self):
        return self._sim.api

    @property
    def t(self) -> int:
        return self._sim.t

    @property
    def step_length(self) -> float:
        return self._sim.step_length

    @property
    def lane_y(self) -> np.ndarray:
        return self._sim.road.lane_y

    @property
    def lane_width(self) -> float:
        return self._sim.road.lane_width

    def add_vehicle(self, vid: str, route: str, vtype: str, lane: int, pos: float, speed: float) -> None:
        """Insert a vehicle now on SUMO lane index ``lane``; ``pos`` is its front bumper along the first edge of
        ``route`` (m)."""
        self.added.append(vid)
        self.api.vehicle.add(vid, route, typeID=vtype, depart="now", departLane=str(int(lane)), departPos=f"{pos:.3f}",
                             departSpeed=f"{max(speed, 0.0):.3f}")

    def place(self, vid: str, p: Placement, vtype: str | None = None) -> None:
        """Insert ``vid`` at placement ``p`` (driving lane, the spec's AV route unless ``p.route``; type
        ``vtype``, default the spec's BV type)."""
        sc = self._sim.scenario
        self.add_vehicle(vid, p.route or self.spec.av_route, vtype or self.spec.bv_vtype, sc.first_drive_lane + p.lane,
                         p.pos, p.speed)

    def add_person(self, pid: str, edges: list[str], pos: float, speed: float = 0.0, arrival_pos: float = -1) -> None:
        """Insert a pedestrian with one walking stage along ``edges``; ``speed`` 0 holds it until released."""
        P = self.api.person
        P.add(pid, edges[0], pos, depart=-3, typeID=self.spec.ped_vtype)  # depart now
        P.appendWalkingStage(pid, edges, arrival_pos)
        P.setSpeed(pid, max(speed, 0.0))

    def release_persons(self, pids, speeds) -> None:
        """Set the walking speeds of the pedestrians ``pids`` that are still in the simulation."""
        P = self.api.person
        live = set(P.getIDList())
        for pid, v in zip(pids, speeds):
            if pid in live:
                P.setSpeed(pid, v)

    @property
    def parked(self) -> frozenset[str]:
        """Ids of the parked vehicles (static boxes that occlude the AVs' line of sight)."""
        return frozenset(self._sim.reader.parked)

    def park(self, vid: str) -> None:
        """Mark ``vid`` as parked (read once, static, an occluder)."""
        self._sim.reader.parked.add(vid)

    def unpark(self, vid: str) -> None:
        """``vid`` starts moving: no longer a parked occluder."""
        self._sim.reader.parked.discard(vid)

    def time_to_arrival(self, x_target: float, lanes=None) -> float:
        """Smallest time (s) any live AV needs to bring its front bumper to ``x_target`` at its current speed.

        ``lanes`` restricts to AVs in these driving lanes. AVs past the target or stopped give ``inf``.
        """
        sim = self._sim
        s, length = sim.avs.pose, sim.avs.length
        m = sim.alive.copy()
        if lanes is not None:
            m &= (sim.road.lane_index(s[:, 1])[:, None] == np.asarray(lanes)[None, :]).any(1)
        front = s[:, 0] + 0.5 * length * np.cos(s[:, 2])
        dist = x_target - front
        ok = m & (dist > 0) & (s[:, 3] > 0.1)
        if not ok.any():
            return math.inf
        return float(np.min(dist[ok] / s[ok, 3]))


class Scenario:
    """Base of the scenario definitions (see the module doc). Subclasses set the class attributes and are bound to
    their :class:`~drs_torchrl.envs.scenarios.registry.ScenarioSpec` by ``register_scenario`` (which sets
    ``spec``, ``name``, ``horizon``, ``road_heading`` and ``defaults`` from it).

    Args:
        **overrides: replacements of ``defaults`` entries (ranges as ``(lo, hi)`` with ``lo <= hi``).

    Raises:
        ValueError: an unknown parameter or a malformed range.

    Examples:
        >>> from drs_torchrl.envs.scenarios import LVEB
        >>> sc = LVEB(brake_decel=(9.0, 9.0))
        >>> sc.params["brake_decel"], sc.spec.name, sc.horizon
        ((9.0, 9.0), 'lveb', 300)
    """

    spec: ClassVar["ScenarioSpec"]
    name: ClassVar[str]
    #: default horizon (steps of 0.1 s)
    horizon: ClassVar[int]
    #: steps after which every variant's hazard is over (short episodes for tests and quick checks)
    hazard_steps: ClassVar[int]
    #: desired speed of the velocity reward and speed cap of the AVs (m/s)
    v_des: ClassVar[float]
    v_max: ClassVar[float] = 20.0
    #: ``"avoid"`` (LVEB, OPI, RPC) or ``"brake"`` (IJ): the extra term of the safety reward
    safety_kind: ClassVar[str] = "avoid"
    #: SUMO lane index of the rightmost driving lane of the AV road
    first_drive_lane: ClassVar[int] = 0
    #: edges of the AV route (the spec's ``av_route``); the first one defines the AV road's lanes
    av_edges: ClassVar[tuple[str, ...]]
    #: an AV whose box centre passes this x has arrived
    goal_x: ClassVar[float]
    #: direction of the AV road (rad, CCW from +x)
    road_heading: ClassVar[float] = 0.0
    #: randomisation ranges (lo, hi) and fixed parameters
    defaults: ClassVar[Mapping[str, object]]

    def __init__(self, **overrides) -> None:
        unknown = sorted(set(overrides) - set(self.defaults))
        if unknown:
            raise ValueError(f"unknown parameters {unknown} for scenario {self.name!r}; valid: {sorted(self.defaults)}")
        self.params = dict(self.defaults)
        for k, v in overrides.items():
            d = self.defaults[k]
            if isinstance(d, tuple):
                if not (isinstance(v, (tuple, list)) and len(v) == 2 and float(v[0]) <= float(v[1])):
                    raise ValueError(f"parameter {k!r} of {self.name!r} must be a range (lo, hi) with lo <= hi, got {v!r}")
                v = (float(v[0]), float(v[1]))
            self.params[k] = v

    @property
    def net_file(self):
        return self.spec.net_file

    @property
    def additional_files(self):
        return self.spec.additional_files

    def u(self, rng: np.random.Generator, key: str) -> float:
        """A uniform draw from the range ``params[key]`` (no draw for a pinned range)."""
        lo, hi = self.params[key]
        return float(lo) if lo == hi else float(rng.uniform(lo, hi))

    def n(self, rng: np.random.Generator, key: str) -> int:
        """A uniform integer draw from the inclusive range ``params[key]``."""
        lo, hi = self.params[key]
        return int(rng.integers(int(lo), int(hi) + 1))

    def max_participants(self, n_av: int) -> int:
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, n_av: int) -> Variant:
        raise NotImplementedError

    def populate(self, sim: ScenarioAPI, v: Variant) -> None:
        """Insert BVs, parked cars and pedestrians (the core inserts the AVs from ``v.av``)."""

    def after_insert(self, sim: ScenarioAPI, v: Variant) -> None:
        """Called once every participant is in the simulation (set modes, hold parked cars)."""

    def control(self, sim: ScenarioAPI, v: Variant) -> None:
        """Fire triggers; called every step before ``simulationStep``."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params})"


# ---------------------------------------------------------------------- shared placement helpers
def formation(rng, n_av: int, n_lanes: int, x0: float, lane0: int, spacing: tuple[float, float], side_dx=(-10.0, 5.0)):
    """AV lanes and front positions: av_0 at ``x0`` in ``lane0``, av_1 in an adjacent lane, av_2 behind av_0,
    av_3 behind av_1 (gaps uniform in ``spacing``)."""
    if n_lanes == 1:
        lane1 = lane0
    elif lane0 == 0:
        lane1 = 1
    elif lane0 == n_lanes - 1:
        lane1 = lane0 - 1
    else:
        lane1 = lane0 + (1 if rng.random() < 0.5 else -1)
    x1 = x0 + rng.uniform(*side_dx) if lane1 != lane0 else x0 - CAR_LEN - rng.uniform(*spacing)
    lanes, pos = [lane0, lane1], [x0, x1]
    if n_av > 2:
        pos.append(min(x0, x1) - CAR_LEN - rng.uniform(*spacing) if lane1 == lane0 else x0 - CAR_LEN - rng.uniform(*spacing))
        lanes.append(lane0)
    if n_av > 3:
        pos.append(min(x1, pos[2]) - CAR_LEN - rng.uniform(*spacing) if lane1 == lane0 else x1 - CAR_LEN - rng.uniform(*spacing))
        lanes.append(lane1)
    return lanes[:n_av], pos[:n_av]


def rear_bvs(lanes, pos, bv_lanes, fallback_x: float, gap: Callable[[], float], speed: float, offset: float = 0.0,
             route: str | None = None) -> list[Placement]:
    """One BV behind the last AV of each lane of ``bv_lanes`` (behind ``fallback_x`` in a lane without AVs), at the
    bumper gap ``gap()`` (drawn per lane); positions shifted by ``offset`` (e.g. the route's start)."""
    out = []
    for ln in bv_lanes:
        rear = min(x for l_, x in zip(lanes, pos) if l_ == ln) if ln in lanes else fallback_x
        out.append(Placement(ln, rear - CAR_LEN - gap() + offset, speed, route))
    return out


def two_lane_traffic(rng, sc: Scenario, n_av: int, x0: float, speed: float) -> tuple[list[Placement], list[Placement]]:
    """AVs and BVs of a two-lane road (OPI, RPC): the :func:`formation` from ``x0`` in the right lane, one BV ahead
    in the left lane (gap ``bv_ahead_gap``), one behind the last AV of each lane (:func:`rear_bvs`,
    ``bv_behind_gap``); BVs too close to the road start are dropped."""
    lanes, pos = formation(rng, n_av, 2, x0, 0, sc.params["av_spacing"], sc.params["side_dx"])
    av = [Placement(ln, x, speed) for ln, x in zip(lanes, pos)]
    bvs = [Placement(1, max(pos) + CAR_LEN + sc.u(rng, "bv_ahead_gap"), speed)]
    bvs += rear_bvs(lanes, pos, (0, 1), x0, lambda: sc.u(rng, "bv_behind_gap"), speed)
    return av, [b for b in bvs if b.pos > CAR_LEN + 1.0]


def parked_row(front: float, n: int, gap: Callable[[], float]) -> list[float]:
    """Front positions of ``n`` parked cars, the first at ``front``, then upstream with bumper gaps ``gap()``."""
    out = []
    for _ in range(n):
        out.append(front)
        front -= CAR_LEN + gap()
    return out


def add_parked(sim: ScenarioAPI, fronts, lane: int = -1) -> None:
    """Insert the parked cars ``parked_<k>`` at the front positions ``fronts`` in driving lane ``lane`` (-1: the
    parking strip right of the driving lanes) and mark them parked."""
    for k, x in enumerate(fronts):
        sim.place(f"parked_{k}", Placement(lane, x, 0.0), vtype=sim.spec.parked_vtype)
        sim.park(f"parked_{k}")
