"""The four MASCS scenarios: each a small readable definition of net, actors, triggers and randomisation ranges.

A scenario draws a *variant* from the episode seed (:meth:`Scenario.sample`), inserts its actors
(:meth:`Scenario.populate`, :meth:`Scenario.after_insert`) and fires its triggers every step before SUMO advances
(:meth:`Scenario.control`). Every range ``(lo, hi)`` in ``Scenario.defaults`` is sampled uniformly and may be
overridden per environment, e.g. ``MASCSSimulation("lveb", brake_decel=(9.0, 9.0))``. Positions are SUMO lane
positions of the front bumper along the AV road (x grows along the road), gaps are bumper to bumper.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.scenarios import LVEB
    >>> sc = LVEB(brake_decel=(9.0, 9.0))
    >>> v = sc.sample(np.random.default_rng(0), n_av=2)
    >>> v["brake_decel"], len(v["av"])
    (9.0, 2)
"""

from __future__ import annotations

import math
import pathlib
from typing import ClassVar

import numpy as np

from drs_torchrl.sumo_nets import NETS_DIR, net_path

__all__ = ["Scenario", "LVEB", "OPI", "RPC", "IJ", "SCENARIO_CLASSES", "NETS_DIR", "PRESETS"]

_CAR_LEN = 4.5


class Scenario:
    """Base of the scenario definitions (see the module doc). Subclasses set the class attributes."""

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
    #: edges of the AV route ``r_main``
    av_edges: ClassVar[tuple[str, ...]]
    #: an AV whose box centre passes this x has arrived
    goal_x: ClassVar[float]
    #: direction of the AV road (rad, CCW from +x)
    road_heading: ClassVar[float] = 0.0
    #: randomisation ranges (lo, hi) and fixed parameters
    defaults: ClassVar[dict[str, object]]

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
    def net_file(self) -> pathlib.Path:
        return net_path(self.name)

    @property
    def additional_files(self) -> tuple[pathlib.Path, ...]:
        return NETS_DIR / "vtypes.add.xml", NETS_DIR / self.name / f"{self.name}.add.xml"

    def u(self, rng: np.random.Generator, key: str) -> float:
        lo, hi = self.params[key]
        return float(lo) if lo == hi else float(rng.uniform(lo, hi))

    def max_participants(self, n_av: int) -> int:
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, n_av: int) -> dict:
        raise NotImplementedError

    def populate(self, sim, v: dict) -> None:
        """Insert BVs, parked cars and pedestrians (the core inserts the AVs from ``v["av"]``)."""

    def after_insert(self, sim, v: dict) -> None:
        """Called once every participant is in the simulation (set modes, hold parked cars)."""

    def control(self, sim, v: dict) -> None:
        """Fire triggers; called every step before ``simulationStep``."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params})"


def _formation(rng, n_av: int, n_lanes: int, x0: float, lane0: int, spacing: tuple[float, float], side_dx=(-10.0, 5.0)):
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
    x1 = x0 + rng.uniform(*side_dx) if lane1 != lane0 else x0 - _CAR_LEN - rng.uniform(*spacing)
    lanes, pos = [lane0, lane1], [x0, x1]
    if n_av > 2:
        pos.append(min(x0, x1) - _CAR_LEN - rng.uniform(*spacing) if lane1 == lane0 else x0 - _CAR_LEN - rng.uniform(*spacing))
        lanes.append(lane0)
    if n_av > 3:
        pos.append(min(x1, pos[2]) - _CAR_LEN - rng.uniform(*spacing) if lane1 == lane0 else x1 - _CAR_LEN - rng.uniform(*spacing))
        lanes.append(lane1)
    return lanes[:n_av], pos[:n_av]


class LVEB(Scenario):
    """Leading-vehicle emergency braking on a 3-lane one-way road (400 m).

    av_0 follows a lead vehicle (bumper gap ``lead_gap``) at the common speed ``av_speed``; av_1 drives in an adjacent
    lane (longitudinal offset in ``side_dx``), av_2 / av_3 follow av_0 / av_1 (gaps ``av_spacing``). At
    ``brake_time`` the lead brakes at exactly ``brake_decel`` (m/s^2, SUMO safety checks off) to a standstill, waits
    ``stop_hold`` s and drives off again. Background traffic: a SUMO-driven car behind the last AV of every lane and
    one ahead in every lane but the lead's.
    """

    name = "lveb"
    horizon = 300
    hazard_steps = 100
    v_des = 15.0
    av_edges = ("AB",)
    goal_x = 380.0
    defaults = {
        "av_speed": (11.0, 15.0),
        "av_x": (60.0, 90.0),
        # calibrated (docs/scenarios.md): 25..40 m (1.7..3.6 s headway) lets a driver braking at 5 m/s^2 after a
        # 1 s reaction stop behind a lead braking at 10 m/s^2; the earlier 10..22 m needed a near-instant reaction
        # (PRESETS["paper"]["lveb"])
        "lead_gap": (25.0, 40.0),
        "brake_decel": (8.0, 10.0),
        "brake_time": (1.0, 4.0),
        "stop_hold": (4.0, 6.0),
        "av_spacing": (15.0, 25.0),
        "side_dx": (-10.0, 5.0),
        "bv_ahead_gap": (15.0, 40.0),
        "bv_behind_gap": (12.0, 25.0),
    }
    n_lanes = 3
    road_length = 400.0

    def max_participants(self, n_av: int) -> int:
        return n_av + 1 + 2 * self.n_lanes

    def sample(self, rng, n_av):
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "lead_gap", "brake_decel", "brake_time", "stop_hold")}
        lane0 = int(rng.integers(self.n_lanes))
        lanes, pos = _formation(rng, n_av, self.n_lanes, p["av_x"], lane0, self.params["av_spacing"], self.params["side_dx"])
        p["av"] = [(ln, x, p["av_speed"]) for ln, x in zip(lanes, pos)]
        p["lead"] = (lane0, p["av_x"] + p["lead_gap"] + _CAR_LEN, p["av_speed"])
        bvs = []
        for ln in range(self.n_lanes):
            in_lane = [x for l_, x in zip(lanes, pos) if l_ == ln]
            rear = min(in_lane) if in_lane else p["av_x"] + rng.uniform(-15.0, 15.0)
            bvs.append((ln, rear - _CAR_LEN - self.u(rng, "bv_behind_gap"), p["av_speed"]))
            if ln != lane0:
                front = max(in_lane) if in_lane else rear
                bvs.append((ln, front + _CAR_LEN + self.u(rng, "bv_ahead_gap"), p["av_speed"]))
        p["bvs"] = [b for b in bvs if _CAR_LEN + 1.0 < b[1] < self.road_length - 1.0]
        p["state"] = {"phase": "cruise", "v": p["av_speed"], "stopped_at": None}
        return p

    def populate(self, sim, v):
        ln, x, spd = v["lead"]
        sim.add_vehicle("lead", "r_main", "bv", ln, x, spd)
        for k, (ln, x, spd) in enumerate(v["bvs"]):
            sim.add_vehicle(f"bv_{k}", "r_main", "bv", ln, x, spd)

    def after_insert(self, sim, v):
        V = sim.api.vehicle
        V.setLaneChangeMode("lead", 0)
        V.setSpeed("lead", v["av_speed"])

    def control(self, sim, v):
        st = v["state"]
        if st["phase"] == "done":
            return
        V = sim.api.vehicle
        t = sim.t * sim.step_length
        if st["phase"] == "cruise" and t + 1e-9 >= v["brake_time"]:
            if "lead" not in V.getIDList():  # it already left the road (only with a late brake_time override)
                st["phase"] = "done"
                return
            st["phase"] = "braking"
            V.setSpeedMode("lead", 0)
        if st["phase"] == "braking":
            st["v"] = max(st["v"] - v["brake_decel"] * sim.step_length, 0.0)
            V.setSpeed("lead", st["v"])
            if st["v"] <= 0.0:
                st["phase"], st["stopped_at"] = "stopped", t
        elif st["phase"] == "stopped" and t - st["stopped_at"] >= v["stop_hold"]:
            V.setSpeedMode("lead", 31)
            V.setSpeed("lead", -1)
            st["phase"] = "done"


def _release(sim, pids, speeds) -> None:
    P = sim.api.person
    live = set(P.getIDList())
    for pid, v in zip(pids, speeds):
        if pid in live:
            P.setSpeed(pid, v)


class OPI(Scenario):
    """Occluded pedestrian intrusion on a one-way urban road (two 3.2 m lanes, parking strip, sidewalk; 400 m).

    A row of ``n_parked`` cars stands on the parking strip right upstream of an unmarked mid-block crossing at
    x = 199.5..202.5 m; a pedestrian waits on the footpath behind them (hidden from the AVs' line of sight). When the
    first AV in the right lane is ``trigger_tta`` s from the crossing, the pedestrian walks at ``ped_speed`` across
    the strip and both lanes (``jmIgnoreFoeProb=1``: it does not wait for cars). av_0 drives in the right lane, av_1
    in the left lane (offset ``side_dx``), av_2 / av_3 behind them. BVs: one ahead in the left lane, one behind the
    last AV of each lane.
    """

    name = "opi"
    horizon = 300
    hazard_steps = 110
    v_des = 11.0
    v_max = 16.0
    first_drive_lane = 2
    av_edges = ("W", "E")
    goal_x = 380.0
    crossing_x = 199.5
    defaults = {
        "av_speed": (8.5, 11.5),
        "av_x": (125.0, 140.0),
        "n_parked": (4, 6),
        "parked_gap": (0.8, 1.5),
        "trigger_tta": (3.6, 4.6),
        "ped_speed": (1.7, 2.3),
        "av_spacing": (12.0, 20.0),
        "side_dx": (-15.0, -5.0),
        "bv_ahead_gap": (25.0, 45.0),
        "bv_behind_gap": (12.0, 25.0),
    }

    def max_participants(self, n_av):
        return n_av + int(self.params["n_parked"][1]) + 3 + 1

    def sample(self, rng, n_av):
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "trigger_tta", "ped_speed")}
        lo, hi = self.params["n_parked"]
        p["n_parked"] = int(rng.integers(int(lo), int(hi) + 1))
        front, parked = 198.5 - rng.uniform(0.2, 0.8), []
        for _ in range(p["n_parked"]):
            parked.append(front)
            front -= _CAR_LEN + self.u(rng, "parked_gap")
        p["parked"] = parked
        lanes, pos = _formation(rng, n_av, 2, p["av_x"], 0, self.params["av_spacing"], self.params["side_dx"])
        p["av"] = [(ln, x, p["av_speed"]) for ln, x in zip(lanes, pos)]
        bvs = [(1, max(pos) + _CAR_LEN + self.u(rng, "bv_ahead_gap"), p["av_speed"])]
        for ln in (0, 1):
            rear = min(x for l_, x in zip(lanes, pos) if l_ == ln) if ln in lanes else p["av_x"]
            bvs.append((ln, rear - _CAR_LEN - self.u(rng, "bv_behind_gap"), p["av_speed"]))
        p["bvs"] = [b for b in bvs if b[1] > _CAR_LEN + 1.0]
        p["state"] = {"released_at": None}
        return p

    def populate(self, sim, v):
        for k, x in enumerate(v["parked"]):
            sim.add_vehicle(f"parked_{k}", "r_main", "parked", 1, x, 0.0)
            sim._parked.add(f"parked_{k}")
        for k, (ln, x, spd) in enumerate(v["bvs"]):
            sim.add_vehicle(f"bv_{k}", "r_main", "bv", self.first_drive_lane + ln, x, spd)
        sim.add_person("ped_0", ["SM", "MN"], 17.5, speed=0.0, arrival_pos=20.0)

    def after_insert(self, sim, v):
        V = sim.api.vehicle
        for pid in sim._parked:
            V.setSpeed(pid, 0.0)

    def control(self, sim, v):
        st = v["state"]
        if st["released_at"] is None and sim.time_to_arrival(self.crossing_x, lanes=[0]) <= v["trigger_tta"]:
            st["released_at"] = sim.t * sim.step_length
            _release(sim, ["ped_0"], [v["ped_speed"]])


class RPC(Scenario):
    """Roadside parking cut-in on a one-way road (parking strip + two 3.2 m lanes; 300 m).

    ``n_parked`` cars stand on the strip; the front one is the cut-in car (front at ``cut_x``). When the first AV
    in the right lane is ``trigger_tta`` s from the cut-in car's rear, it pulls out: it accelerates at
    ``cut_accel`` to ``cut_speed`` while moving 2.85 m left onto the right lane's centre within ``cut_duration`` s
    (a smooth-step lateral profile, heading along its velocity, driven by the environment with ``moveToXY``), then
    drives on straight. AVs and BVs as in OPI.
    """

    name = "rpc"
    horizon = 300
    hazard_steps = 120
    v_des = 12.0
    v_max = 16.0
    first_drive_lane = 1
    av_edges = ("AB",)
    goal_x = 285.0
    defaults = {
        "av_speed": (10.0, 13.0),
        "av_x": (60.0, 80.0),
        "cut_x": (150.0, 170.0),
        "n_parked": (2, 4),
        "parked_gap": (1.0, 3.0),
        "trigger_tta": (2.0, 2.8),
        "cut_accel": (2.5, 4.0),
        "cut_speed": (5.0, 8.0),
        "cut_duration": (1.6, 2.4),
        "av_spacing": (12.0, 20.0),
        "side_dx": (-15.0, -5.0),
        "bv_ahead_gap": (25.0, 45.0),
        "bv_behind_gap": (12.0, 25.0),
    }
    strip_y, lane_y0 = -7.65, -4.8

    def max_participants(self, n_av):
        return n_av + int(self.params["n_parked"][1]) + 3

    def sample(self, rng, n_av):
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "cut_x", "trigger_tta", "cut_accel", "cut_speed", "cut_duration")}
        lo, hi = self.params["n_parked"]
        p["n_parked"] = int(rng.integers(int(lo), int(hi) + 1))
        front, parked = p["cut_x"], []
        for _ in range(p["n_parked"]):
            parked.append(front)
            front -= _CAR_LEN + self.u(rng, "parked_gap")
        p["parked"] = parked
        lanes, pos = _formation(rng, n_av, 2, p["av_x"], 0, self.params["av_spacing"], self.params["side_dx"])
        p["av"] = [(ln, x, p["av_speed"]) for ln, x in zip(lanes, pos)]
        bvs = [(1, max(pos) + _CAR_LEN + self.u(rng, "bv_ahead_gap"), p["av_speed"])]
        for ln in (0, 1):
            rear = min(x for l_, x in zip(lanes, pos) if l_ == ln) if ln in lanes else p["av_x"]
            bvs.append((ln, rear - _CAR_LEN - self.u(rng, "bv_behind_gap"), p["av_speed"]))
        p["bvs"] = [b for b in bvs if b[1] > _CAR_LEN + 1.0]
        p["state"] = {"t0": None, "x": p["cut_x"] - 0.5 * _CAR_LEN, "v": 0.0}
        return p

    def populate(self, sim, v):
        for k, x in enumerate(v["parked"]):
            sim.add_vehicle(f"parked_{k}", "r_main", "parked", 0, x, 0.0)
            sim._parked.add(f"parked_{k}")
        for k, (ln, x, spd) in enumerate(v["bvs"]):
            sim.add_vehicle(f"bv_{k}", "r_main", "bv", self.first_drive_lane + ln, x, spd)

    def after_insert(self, sim, v):
        V = sim.api.vehicle
        for pid in sim._parked:
            V.setSpeed(pid, 0.0)
        V.setSpeedMode("parked_0", 0)
        V.setLaneChangeMode("parked_0", 0)

    def control(self, sim, v):
        st, dt = v["state"], sim.step_length
        if st["t0"] is None:
            if sim.time_to_arrival(v["cut_x"] - _CAR_LEN, lanes=[0]) > v["trigger_tta"]:
                return
            st["t0"] = sim.t
            sim._parked.discard("parked_0")  # it moves: no longer a parked occluder
        if "parked_0" not in sim.api.vehicle.getIDList():
            return
        tau = (sim.t + 1 - st["t0"]) * dt  # time since the pull-out began, at the end of this step
        v_new = min(st["v"] + v["cut_accel"] * dt, v["cut_speed"])
        st["x"] += 0.5 * (st["v"] + v_new) * dt
        st["v"] = v_new
        u = min(tau / v["cut_duration"], 1.0)
        dy = self.lane_y0 - self.strip_y
        y = self.strip_y + dy * (3 * u**2 - 2 * u**3)
        vy = dy * 6 * u * (1 - u) / v["cut_duration"] if u < 1 else 0.0
        h = math.atan2(vy, max(v_new, 0.1))
        fx, fy = st["x"] + 0.5 * _CAR_LEN * math.cos(h), y + 0.5 * _CAR_LEN * math.sin(h)
        V = sim.api.vehicle
        V.moveToXY("parked_0", "", -1, fx, fy, 90.0 - math.degrees(h), keepRoute=6)
        V.setSpeed("parked_0", v_new)


class IJ(Scenario):
    """Intersection jaywalking: a group of pedestrians crosses the AVs' exit arm of a priority intersection.

    AVs approach the junction eastbound (2 lanes) and go straight. ``n_peds`` pedestrians wait in a queue on the
    sidewalk at the south-east corner; when the first AV is ``trigger_tta`` s from the unmarked crossing of the east arm (x = 4.2 m), each
    starts after its own delay (``ped_delay``) at its own speed (``ped_speed``) and walks north across all four lanes
    of the east arm, ignoring vehicles (``jmIgnoreFoeProb=1``). BVs: westbound traffic on the east arm, one car on
    each minor approach (yielding to the main road), one behind the last AV of each lane.
    """

    name = "ij"
    horizon = 250
    hazard_steps = 110
    v_des = 11.0
    v_max = 16.0
    safety_kind = "brake"
    first_drive_lane = 1
    av_edges = ("WC", "CE")
    goal_x = 150.0
    crossing_x = 4.2
    edge_start = -200.0
    defaults = {
        "av_speed": (9.0, 12.0),
        "av_x": (-70.0, -55.0),
        "n_peds": (3, 5),
        "trigger_tta": (5.0, 6.5),
        "ped_speed": (1.4, 2.2),
        "ped_delay": (0.0, 1.5),
        "av_spacing": (12.0, 20.0),
        "side_dx": (-15.0, -5.0),
        "bv_behind_gap": (12.0, 25.0),
    }

    def max_participants(self, n_av):
        return n_av + int(self.params["n_peds"][1]) + 6

    def sample(self, rng, n_av):
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "trigger_tta")}
        lo, hi = self.params["n_peds"]
        p["n_peds"] = n = int(rng.integers(int(lo), int(hi) + 1))
        # the group waits in a queue on the sidewalk near the corner, 0.6..0.9 m apart
        pos = 139.5 - np.cumsum(np.r_[0.0, rng.uniform(0.6, 0.9, n - 1)])
        p["peds"] = [(float(x), self.u(rng, "ped_speed"), self.u(rng, "ped_delay")) for x in rng.permutation(pos)]
        lanes, pos = _formation(rng, n_av, 2, p["av_x"], int(rng.integers(2)), self.params["av_spacing"], self.params["side_dx"])
        p["av"] = [(ln, x - self.edge_start, p["av_speed"]) for ln, x in zip(lanes, pos)]
        bvs = []
        for ln in (0, 1):
            rear = min(x for l_, x in zip(lanes, pos) if l_ == ln) if ln in lanes else p["av_x"]
            bvs.append(("r_main", 1 + ln, rear - _CAR_LEN - self.u(rng, "bv_behind_gap") - self.edge_start, p["av_speed"]))
        bvs.append(("r_west", 1 + int(rng.integers(2)), rng.uniform(100.0, 150.0), rng.uniform(8.0, 12.0)))
        bvs.append(("r_west", 1 + int(rng.integers(2)), rng.uniform(20.0, 60.0), rng.uniform(8.0, 12.0)))
        bvs.append(("r_north", 1, rng.uniform(90.0, 120.0), rng.uniform(6.0, 10.0)))
        bvs.append(("r_south", 1, rng.uniform(90.0, 120.0), rng.uniform(6.0, 10.0)))
        p["bvs"] = bvs
        p["state"] = {"t0": None, "released": set()}
        return p

    def populate(self, sim, v):
        for k, (route, ln, x, spd) in enumerate(v["bvs"]):
            sim.add_vehicle(f"bv_{k}", route, "bv", ln, x, spd)
        for k, (pos, _, _) in enumerate(v["peds"]):
            sim.add_person(f"ped_{k}", ["SC", "CN"], pos, speed=0.0, arrival_pos=20.0)

    def control(self, sim, v):
        st = v["state"]
        t = sim.t * sim.step_length
        if st["t0"] is None:
            if sim.time_to_arrival(self.crossing_x) > v["trigger_tta"]:
                return
            st["t0"] = t
        for k, (_, spd, delay) in enumerate(v["peds"]):
            if k not in st["released"] and t - st["t0"] + 1e-9 >= delay:
                st["released"].add(k)
                _release(sim, [f"ped_{k}"], [spd])


SCENARIO_CLASSES: dict[str, type[Scenario]] = {"lveb": LVEB, "opi": OPI, "rpc": RPC, "ij": IJ}


#: Named sets of scenario overrides, ``{preset: {scenario: {parameter: (lo, hi)}}}``: e.g.
#: ``MASCSSimulation("lveb", **PRESETS["paper"]["lveb"])``. ``"paper"`` holds the ranges before the calibration of
#: docs/scenarios.md (the earlier defaults, closer to the paper's authors' LVEB: lead at -10 m/s^2 right ahead).
PRESETS: dict[str, dict[str, dict[str, object]]] = {
    "paper": {"lveb": {"lead_gap": (10.0, 22.0)}, "opi": {}, "rpc": {}, "ij": {}},
}
