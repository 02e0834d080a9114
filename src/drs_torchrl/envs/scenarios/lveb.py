"""LVEB: leading-vehicle emergency braking on a 3-lane one-way road."""

from __future__ import annotations

from dataclasses import dataclass

from drs_torchrl.envs.scenarios.base import CAR_LEN, Placement, Scenario, ScenarioAPI, Variant, formation
from drs_torchrl.envs.scenarios.registry import ScenarioSpec, register_scenario, shipped_net

__all__ = ["LVEB", "LVEBVariant", "SPEC"]


@dataclass(kw_only=True)
class LVEBVariant(Variant):
    """An LVEB variant: the common speed, av_0's front position, the lead's gap, braking and hold, and the lead."""

    av_speed: float
    av_x: float
    lead_gap: float
    brake_decel: float
    brake_time: float
    stop_hold: float
    lead: Placement


class LVEB(Scenario):
    """Leading-vehicle emergency braking on a 3-lane one-way road (400 m).

    av_0 follows a lead vehicle (bumper gap ``lead_gap``) at the common speed ``av_speed``; av_1 drives in an adjacent
    lane (longitudinal offset in ``side_dx``), av_2 / av_3 follow av_0 / av_1 (gaps ``av_spacing``). At
    ``brake_time`` the lead brakes at exactly ``brake_decel`` (m/s^2, SUMO safety checks off) to a standstill, waits
    ``stop_hold`` s and drives off again. Background traffic: a SUMO-driven car behind the last AV of every lane and
    one ahead in every lane but the lead's.

    Examples:
        >>> import numpy as np
        >>> v = LVEB(brake_decel=(9.0, 9.0)).sample(np.random.default_rng(0), n_av=2)
        >>> v.brake_decel, len(v.av), v.lead.lane == v.av[0].lane
        (9.0, 2, True)
    """

    hazard_steps = 100
    v_des = 15.0
    av_edges = ("AB",)
    goal_x = 380.0
    n_lanes = 3
    road_length = 400.0

    def max_participants(self, n_av: int) -> int:
        return n_av + 1 + 2 * self.n_lanes

    def sample(self, rng, n_av) -> LVEBVariant:
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "lead_gap", "brake_decel", "brake_time", "stop_hold")}
        lane0 = int(rng.integers(self.n_lanes))
        lanes, pos = formation(rng, n_av, self.n_lanes, p["av_x"], lane0, self.params["av_spacing"], self.params["side_dx"])
        bvs = []
        for ln in range(self.n_lanes):
            in_lane = [x for l_, x in zip(lanes, pos) if l_ == ln]
            rear = min(in_lane) if in_lane else p["av_x"] + rng.uniform(-15.0, 15.0)
            bvs.append(Placement(ln, rear - CAR_LEN - self.u(rng, "bv_behind_gap"), p["av_speed"]))
            if ln != lane0:
                front = max(in_lane) if in_lane else rear
                bvs.append(Placement(ln, front + CAR_LEN + self.u(rng, "bv_ahead_gap"), p["av_speed"]))
        return LVEBVariant(
            **p,
            av=[Placement(ln, x, p["av_speed"]) for ln, x in zip(lanes, pos)],
            lead=Placement(lane0, p["av_x"] + p["lead_gap"] + CAR_LEN, p["av_speed"]),
            bvs=[b for b in bvs if CAR_LEN + 1.0 < b.pos < self.road_length - 1.0],
            state={"phase": "cruise", "v": p["av_speed"], "stopped_at": None},
        )

    def populate(self, sim: ScenarioAPI, v: LVEBVariant) -> None:
        sim.place("lead", v.lead)
        for k, b in enumerate(v.bvs):
            sim.place(f"bv_{k}", b)

    def after_insert(self, sim: ScenarioAPI, v: LVEBVariant) -> None:
        V = sim.api.vehicle
        V.setLaneChangeMode("lead", 0)
        V.setSpeed("lead", v.av_speed)

    def control(self, sim: ScenarioAPI, v: LVEBVariant) -> None:
        st = v.state
        if st["phase"] == "done":
            return
        V = sim.api.vehicle
        t = sim.t * sim.step_length
        if st["phase"] == "cruise" and t + 1e-9 >= v.brake_time:
            if "lead" not in V.getIDList():  # it already left the road (only with a late brake_time override)
                st["phase"] = "done"
                return
            st["phase"] = "braking"
            V.setSpeedMode("lead", 0)
        if st["phase"] == "braking":
            st["v"] = max(st["v"] - v.brake_decel * sim.step_length, 0.0)
            V.setSpeed("lead", st["v"])
            if st["v"] <= 0.0:
                st["phase"], st["stopped_at"] = "stopped", t
        elif st["phase"] == "stopped" and t - st["stopped_at"] >= v.stop_hold:
            V.setSpeedMode("lead", 31)
            V.setSpeed("lead", -1)
            st["phase"] = "done"


SPEC = register_scenario(ScenarioSpec(
    name="lveb", scenario=LVEB, lane_width=3.2, horizon=300, eval_offset=0, **shipped_net("lveb"),
    defaults={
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
    },
))
