"""The world state of one simulation step: the AVs as the env moves them, every participant read from SUMO, and the
collisions of the AVs with them.

* :class:`AVState`: the AVs' box-centre poses and the quantities the env integrates for them (arrays ``[A]``).
* :class:`World`: the ground-truth kinematics ``[M, KIN_FEATURES]`` of every participant of one step (live AVs
  first, then BVs, then pedestrians), read by :class:`WorldReader` from SUMO.
* :func:`detect_collisions`: the oriented-box test of every live AV against every participant, at once.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
    >>> w = np.zeros((2, KIN_FEATURES))
    >>> w[:, Kin.LENGTH], w[:, Kin.WIDTH], w[:, Kin.SPEED] = 4.5, 1.8, 10.0
    >>> w[:, Kin.KIND] = NodeKind.AV, NodeKind.BV
    >>> w[1, Kin.X] = 4.0  # the BV's box overlaps the AV's, ahead of it
    >>> world = World(w, ["av_0", "bv_0"], np.zeros(2, dtype=np.int64), np.array([0]), 1, 1, 0, np.zeros(2, bool))
    >>> c = detect_collisions(world, n_av=1)
    >>> c.collided.tolist(), c.collided_with.tolist(), c.collided_ahead.tolist(), c.impact_speed.tolist()
    ([True], [2], [True], [0.0])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
from drs_torchrl.geometry.boxes import boxes_overlap

__all__ = ["AVState", "World", "WorldReader", "Collisions", "detect_collisions", "contacts", "centre_pose"]


def centre_pose(V, vid: str, length: float) -> tuple[float, float, float]:
    """Box centre ``(x, y, heading)`` of SUMO vehicle ``vid`` (SUMO reports the front bumper and a compass angle)."""
    fx, fy = V.getPosition(vid)
    psi = math.radians(90.0 - V.getAngle(vid))
    return fx - 0.5 * length * math.cos(psi), fy - 0.5 * length * math.sin(psi), psi


@dataclass
class AVState:
    """The AVs as the env holds them, all indexed by AV.

    Attributes:
        pose: ``[A, 4]`` box centre x, y (m), heading psi (rad, CCW from +x), speed v (m/s).
        length, width: box size (m).
        accel, yaw_rate: longitudinal acceleration (m/s^2) and yaw rate (rad/s) of the last step.
        lane: driving lane of the AV road (0 = rightmost).
        lc_timer: time (s) since the last lane change (constraint (d)).

    Examples:
        >>> import numpy as np
        >>> avs = AVState.empty(2)
        >>> avs.pose[:, 1] = (-4.8, -1.6)
        >>> avs.update_lanes(lambda y: np.abs(y[:, None] - np.array([-4.8, -1.6])).argmin(1), 0.1)
        >>> avs.lane.tolist(), avs.lc_timer.tolist()  # av_1 changed lane (from 0): its timer restarts
        ([0, 1], [1000000000.1, 0.0])
    """

    pose: np.ndarray
    length: np.ndarray
    width: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    lane: np.ndarray
    lc_timer: np.ndarray

    @classmethod
    def empty(cls, n_av: int) -> "AVState":
        z = np.zeros(n_av)
        return cls(np.zeros((n_av, 4)), z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(n_av, dtype=np.int64),
                   np.full(n_av, 1e9))

    def update_lanes(self, lane_index, step_length: float) -> None:
        """Re-read the driving lanes from the poses; a lane change restarts ``lc_timer``."""
        new_lane = lane_index(self.pose[:, 1])
        self.lc_timer = np.where(new_lane != self.lane, 0.0, self.lc_timer + step_length)
        self.lane = new_lane


@dataclass
class World:
    """Every participant of one step (live AVs first, then BVs, then pedestrians).

    Attributes:
        w: ``[M, KIN_FEATURES]`` ground-truth kinematics (columns of :class:`~drs_torchrl.contract.Kin`).
        ids: SUMO ids ``[M]``.
        lane: driving lane of the AV road counted from the right ``[M]`` (-1 off the driving lanes).
        live: indices of the live AVs (rows ``0..n_live-1`` of ``w``).
        n_live, n_bv, n_ped: row counts.
        parked: bool ``[M]``, parked vehicles (line-of-sight occluders).

    Examples:
        >>> World.empty().w.shape, World.empty().records()
        ((0, 11), {})
    """

    w: np.ndarray
    ids: list[str]
    lane: np.ndarray
    live: np.ndarray
    n_live: int
    n_bv: int
    n_ped: int
    parked: np.ndarray

    @classmethod
    def empty(cls) -> "World":
        return cls(np.zeros((0, KIN_FEATURES)), [], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), 0, 0, 0,
                   np.zeros(0, dtype=bool))

    def records(self) -> dict[str, dict]:
        """``{id: {...}}`` per participant (for rendering): ``kind`` (a :class:`NodeKind` name), ``x, y`` (box centre,
        m), ``heading`` (rad, CCW from +x), ``length``, ``width`` (m), ``speed`` (m/s) and ``parked`` (bool)."""
        out = {}
        for k, pid in enumerate(self.ids):
            r = self.w[k]
            out[pid] = {
                "kind": NodeKind(int(r[Kin.KIND])).name, "x": float(r[Kin.X]), "y": float(r[Kin.Y]),
                "heading": float(r[Kin.HEADING]), "length": float(r[Kin.LENGTH]), "width": float(r[Kin.WIDTH]),
                "speed": float(r[Kin.SPEED]), "parked": bool(self.parked[k]),
            }
        return out


@dataclass
class WorldReader:
    """Reads BVs and pedestrians from SUMO each step (with the per-episode caches) and assembles a :class:`World`.

    Args:
        step_length: simulation step (s), for the yaw rates.
        first_drive_lane: SUMO lane index of the AV road's rightmost driving lane.

    Attributes:
        parked: ids of the parked vehicles (read once, they do not move; occlude the line of sight).

    Examples:
        >>> from drs_torchrl.envs.core import MASCSSimulation
        >>> sim = MASCSSimulation("opi", n_av=2)
        >>> _ = sim.reset(seed=0)
        >>> world = sim.reader.read(sim.api, sim.agents, sim.alive, sim.avs, sim.on_road)
        >>> world.ids[:2], world.n_live, int(world.parked.sum()) == len(sim.reader.parked)
        (['av_0', 'av_1'], 2, True)
        >>> sim.close()
    """

    step_length: float
    first_drive_lane: int
    parked: set = field(default_factory=set)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the previous episode's caches."""
        self.parked = set()
        self._parked_rows: dict[str, tuple] = {}
        self._dims: dict[str, tuple[float, float]] = {}
        self._prev_heading: dict[str, float] = {}

    def read(self, api, agents: tuple[str, ...], alive: np.ndarray, avs: AVState, on_road) -> World:
        """The world after a simulation step; ``on_road`` is the drivable-area test (pedestrians' ``ON_ROAD``)."""
        V, P = api.vehicle, api.person
        av_set = set(agents)
        bv_ids = [v for v in V.getIDList() if v not in av_set]
        ped_ids = list(P.getIDList())
        prev, dt, lane0 = self._prev_heading, self.step_length, self.first_drive_lane
        parked, cache = self.parked, self._parked_rows
        cos, sin, rad = math.cos, math.sin, math.radians
        rows = []  # x, y, heading, speed, accel, length, width, kind, on_road, yaw rate, lateral offset, lane, parked
        for vid in bv_ids:
            if vid in parked:
                row = cache.get(vid)
                if row is None:
                    ln, wd = V.getLength(vid), V.getWidth(vid)
                    fx, fy = V.getPosition(vid)
                    h = rad(90.0 - V.getAngle(vid))
                    row = cache[vid] = (fx - 0.5 * ln * cos(h), fy - 0.5 * ln * sin(h), h, 0.0, 0.0, ln, wd,
                                        NodeKind.BV, 0.0, 0.0, 0.0, -1, 1)
                rows.append(row)
                continue
            dims = self._dims.get(vid)
            if dims is None:
                dims = self._dims[vid] = (V.getLength(vid), V.getWidth(vid))
            ln = dims[0]
            fx, fy = V.getPosition(vid)
            h = rad(90.0 - V.getAngle(vid))
            ph = prev.get(vid)
            yaw = 0.0 if ph is None else ((h - ph + math.pi) % (2 * math.pi) - math.pi) / dt
            lane = V.getLaneIndex(vid) - lane0
            rows.append((fx - 0.5 * ln * cos(h), fy - 0.5 * ln * sin(h), h, V.getSpeed(vid), V.getAcceleration(vid), ln,
                         dims[1], NodeKind.BV, 1.0, yaw, 0.0, lane, 0))
        for pid in ped_ids:
            x, y = P.getPosition(pid)
            h = rad(90.0 - P.getAngle(pid))
            ph = prev.get(pid)
            yaw = 0.0 if ph is None else ((h - ph + math.pi) % (2 * math.pi) - math.pi) / dt
            rows.append((x, y, h, P.getSpeed(pid), 0.0, 0.3, 0.5, NodeKind.PED, 0.0, yaw, 0.0, -1, 0))
        live = np.flatnonzero(alive)
        na, nb, npd = len(live), len(bv_ids), len(ped_ids)
        m = na + nb + npd
        full = np.empty((m, KIN_FEATURES + 2))
        if rows:
            full[na:] = rows
        full[:na, : Kin.ACCEL] = avs.pose[live]
        full[:na, Kin.ACCEL] = avs.accel[live]
        full[:na, Kin.LENGTH] = avs.length[live]
        full[:na, Kin.WIDTH] = avs.width[live]
        full[:na, Kin.KIND] = NodeKind.AV
        full[:na, Kin.ON_ROAD] = 1.0
        full[:na, Kin.YAW_RATE] = avs.yaw_rate[live]
        full[:na, Kin.LAT_OFFSET] = 0.0
        full[:na, KIN_FEATURES] = avs.lane[live]
        full[:na, KIN_FEATURES + 1] = 0
        w = full[:, :KIN_FEATURES]
        if npd:
            pr = slice(na + nb, m)
            w[pr, Kin.ON_ROAD] = on_road(w[pr, Kin.X], w[pr, Kin.Y])
        ids = [agents[i] for i in live] + bv_ids + ped_ids
        self._prev_heading = dict(zip(ids, w[:, Kin.HEADING].tolist()))
        return World(w, ids, full[:, KIN_FEATURES].astype(np.int64), live, na, nb, npd, full[:, KIN_FEATURES + 1] > 0)


@dataclass
class Collisions:
    """Collisions of one step, per AV ``[A]``: whether it collided, the :class:`NodeKind` of the first participant it
    touched (0 = none), whether that one was ahead (longitudinal offset above the lateral one) and the impact speed
    (norm of the relative velocity; 0 for live AVs without contact, ``inf`` for AVs not in the world, e.g. removed
    off-road, so that off-road costs the flat ``C0``). See the module example."""

    collided: np.ndarray
    collided_with: np.ndarray
    collided_ahead: np.ndarray
    impact_speed: np.ndarray


def detect_collisions(world: World, n_av: int) -> Collisions:
    """Oriented-box collisions of every live AV with every participant of ``world`` (one vectorised test)."""
    A = n_av
    collided = np.zeros(A, dtype=bool)
    coll_with = np.zeros(A, dtype=np.int64)
    coll_ahead = np.zeros(A, dtype=bool)
    impact = np.full(A, np.inf)
    if world.n_live:
        found = contacts(world.w, world.n_live)
        if found is not None:
            rows = world.live
            collided[rows], coll_with[rows], coll_ahead[rows], impact[rows] = found[:4]
    return Collisions(collided, coll_with, coll_ahead, impact)


def contacts(w: np.ndarray, na: int, group: np.ndarray | None = None):
    """The contacts of the first ``na`` rows of ``w`` (the live AVs) with every row: ``(hit, kind, ahead, impact,
    near)`` each ``[na]`` (whether the AV touches anyone, the :class:`NodeKind` of the first it touches or 0,
    whether that one is ahead, the impact speed or 0, whether any box came near it), or ``None`` when no two boxes
    are near. ``group`` ``[M]``: the world of each row when several worlds' rows are stacked (live AVs of every
    world first); only rows of one world touch."""
    # boxes can only overlap when the centres are closer than the sum of the half diagonals
    rad = 0.5 * np.hypot(w[:, Kin.LENGTH], w[:, Kin.WIDTH])
    d2 = (w[:na, None, Kin.X] - w[None, :, Kin.X]) ** 2 + (w[:na, None, Kin.Y] - w[None, :, Kin.Y]) ** 2
    near = d2 <= (rad[:na, None] + rad[None, :]) ** 2
    near[np.arange(na), np.arange(na)] = False
    if group is not None:
        near &= group[:na, None] == group[None, :]
    if not near.any():
        return None
    ia, io = np.nonzero(near)
    e, o = w[ia], w[io]
    ov = boxes_overlap(e[:, Kin.X], e[:, Kin.Y], e[:, Kin.HEADING], e[:, Kin.LENGTH], e[:, Kin.WIDTH],
                       o[:, Kin.X], o[:, Kin.Y], o[:, Kin.HEADING], o[:, Kin.LENGTH], o[:, Kin.WIDTH])
    hit = np.zeros((na, len(w)), dtype=bool)
    hit[ia[ov], io[ov]] = True
    anyhit = hit.any(1)
    first = hit.argmax(1)
    kind = np.where(anyhit, w[first, Kin.KIND].astype(np.int64), 0)
    ddx, ddy, eh = w[first, Kin.X] - w[:na, Kin.X], w[first, Kin.Y] - w[:na, Kin.Y], w[:na, Kin.HEADING]
    c_lon, c_lat = ddx * np.cos(eh) + ddy * np.sin(eh), -ddx * np.sin(eh) + ddy * np.cos(eh)
    ahead = anyhit & (c_lon > np.abs(c_lat))
    vx, vy = w[:, Kin.SPEED] * np.cos(w[:, Kin.HEADING]), w[:, Kin.SPEED] * np.sin(w[:, Kin.HEADING])
    impact = np.where(anyhit, np.hypot(vx[first] - vx[:na], vy[first] - vy[:na]), 0.0)
    return anyhit, kind, ahead, impact, near.any(1)
