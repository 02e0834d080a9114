"""RPC: roadside parking cut-in on a one-way road."""

from __future__ import annotations

import math
from dataclasses import dataclass

from drs_torchrl.envs.scenarios.base import CAR_LEN, Scenario, ScenarioAPI, Variant, add_parked, parked_row, two_lane_traffic
from drs_torchrl.envs.scenarios.registry import ScenarioSpec, register_scenario, shipped_net

__all__ = ["RPC", "RPCVariant", "SPEC"]


@dataclass(kw_only=True)
class RPCVariant(Variant):
    """An RPC variant: speed, av_0's front, the cut-in car's front, trigger and pull-out profile, the parked row."""

    av_speed: float
    av_x: float
    cut_x: float
    trigger_tta: float
    cut_accel: float
    cut_speed: float
    cut_duration: float
    n_parked: int
    parked: list[float]


class RPC(Scenario):
    """Roadside parking cut-in on a one-way road (parking strip + two 3.2 m lanes; 300 m).

    ``n_parked`` cars stand on the strip; the front one is the cut-in car (front at ``cut_x``). When the first AV
    in the right lane is ``trigger_tta`` s from the cut-in car's rear, it pulls out: it accelerates at
    ``cut_accel`` to ``cut_speed`` while moving 2.85 m left onto the right lane's centre within ``cut_duration`` s
    (a smooth-step lateral profile, heading along its velocity, driven by the environment with ``moveToXY``), then
    drives on straight. AVs and BVs as in OPI.

    Examples:
        >>> import numpy as np
        >>> v = RPC(cut_x=(160.0, 160.0)).sample(np.random.default_rng(0), n_av=4)
        >>> v.parked[0], len(v.av), v.state["t0"]
        (160.0, 4, None)
    """

    hazard_steps = 120
    v_des = 12.0
    v_max = 16.0
    first_drive_lane = 1
    av_edges = ("AB",)
    goal_x = 285.0
    strip_y, lane_y0 = -7.65, -4.8

    def max_participants(self, n_av):
        return n_av + int(self.params["n_parked"][1]) + 3

    def sample(self, rng, n_av) -> RPCVariant:
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "cut_x", "trigger_tta", "cut_accel", "cut_speed", "cut_duration")}
        n = self.n(rng, "n_parked")
        parked = parked_row(p["cut_x"], n, lambda: self.u(rng, "parked_gap"))
        av, bvs = two_lane_traffic(rng, self, n_av, p["av_x"], p["av_speed"])
        return RPCVariant(**p, n_parked=n, parked=parked, av=av, bvs=bvs,
                          state={"t0": None, "x": p["cut_x"] - 0.5 * CAR_LEN, "v": 0.0})

    def populate(self, sim: ScenarioAPI, v: RPCVariant) -> None:
        add_parked(sim, v.parked)
        for k, b in enumerate(v.bvs):
            sim.place(f"bv_{k}", b)

    def after_insert(self, sim: ScenarioAPI, v: RPCVariant) -> None:
        V = sim.api.vehicle
        for pid in sim.parked:
            V.setSpeed(pid, 0.0)
        V.setSpeedMode("parked_0", 0)
        V.setLaneChangeMode("parked_0", 0)

    def control(self, sim: ScenarioAPI, v: RPCVariant) -> None:
        st, dt = v.state, sim.step_length
        if st["t0"] is None:
            if sim.time_to_arrival(v.cut_x - CAR_LEN, lanes=[0]) > v.trigger_tta:
                return
            st["t0"] = sim.t
            sim.unpark("parked_0")  # it moves: no longer a parked occluder
        if "parked_0" not in sim.api.vehicle.getIDList():
            return
        tau = (sim.t + 1 - st["t0"]) * dt  # time since the pull-out began, at the end of this step
        v_new = min(st["v"] + v.cut_accel * dt, v.cut_speed)
        st["x"] += 0.5 * (st["v"] + v_new) * dt
        st["v"] = v_new
        u = min(tau / v.cut_duration, 1.0)
        dy = self.lane_y0 - self.strip_y
        y = self.strip_y + dy * (3 * u**2 - 2 * u**3)
        vy = dy * 6 * u * (1 - u) / v.cut_duration if u < 1 else 0.0
        h = math.atan2(vy, max(v_new, 0.1))
        fx, fy = st["x"] + 0.5 * CAR_LEN * math.cos(h), y + 0.5 * CAR_LEN * math.sin(h)
        V = sim.api.vehicle
        V.moveToXY("parked_0", "", -1, fx, fy, 90.0 - math.degrees(h), keepRoute=6)
        V.setSpeed("parked_0", v_new)


SPEC = register_scenario(ScenarioSpec(
    name="rpc", scenario=RPC, lane_width=3.2, horizon=300, eval_offset=20_000, **shipped_net("rpc"),
    defaults={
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
    },
))
