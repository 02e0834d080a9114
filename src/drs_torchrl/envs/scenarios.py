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

__all__ = ["Scenario", "LVEB", "OPI", "RPC", "IJ", "SCENARIO_CLASSES", "NETS_DIR"]

NETS_DIR = pathlib.Path(__file__).resolve().parent.parent / "sumo_nets"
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
        return NETS_DIR / self.name / f"{self.name}.net.xml"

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
    hazard_steps = 80
    v_des = 15.0
    av_edges = ("AB",)
    goal_x = 380.0
    defaults = {
        "av_speed": (11.0, 15.0),
        "av_x": (60.0, 90.0),
        "lead_gap": (10.0, 22.0),
        "brake_decel": (8.0, 10.0),
        "brake_time": (1.0, 4.0),
        "stop_hold": (4.0, 6.0),
        "av_spacing": (15.0, 25.0),
        "side_dx": (-10.0, 5.0),
        "bv_ahead_gap": (15.0, 40.0),
        "bv_behind_gap": (12.0, 25.0),
    }
    n_lanes = 3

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
        p["bvs"] = [b for b in bvs if b[1] > _CAR_LEN + 1.0]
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


SCENARIO_CLASSES: dict[str, type[Scenario]] = {"lveb": LVEB}
