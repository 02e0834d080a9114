"""OPI: occluded pedestrian intrusion on a one-way urban road."""

from __future__ import annotations

from dataclasses import dataclass

from drs_torchrl.envs.scenarios.base import Scenario, ScenarioAPI, Variant, add_parked, parked_row, two_lane_traffic
from drs_torchrl.envs.scenarios.registry import ScenarioSpec, register_scenario, shipped_net

__all__ = ["OPI", "OPIVariant", "SPEC"]


@dataclass(kw_only=True)
class OPIVariant(Variant):
    """An OPI variant: speed, av_0's front, trigger and pedestrian speed, and the parked row (front positions)."""

    av_speed: float
    av_x: float
    trigger_tta: float
    ped_speed: float
    n_parked: int
    parked: list[float]


class OPI(Scenario):
    """Occluded pedestrian intrusion on a one-way urban road (two 3.2 m lanes, parking strip, sidewalk; 400 m).

    A row of ``n_parked`` cars stands on the parking strip right upstream of an unmarked mid-block crossing at
    x = 199.5..202.5 m; a pedestrian waits on the footpath behind them (hidden from the AVs' line of sight). When the
    first AV in the right lane is ``trigger_tta`` s from the crossing, the pedestrian walks at ``ped_speed`` across
    the strip and both lanes (``jmIgnoreFoeProb=1``: it does not wait for cars). av_0 drives in the right lane, av_1
    in the left lane (offset ``side_dx``), av_2 / av_3 behind them. BVs: one ahead in the left lane, one behind the
    last AV of each lane.

    Examples:
        >>> import numpy as np
        >>> v = OPI(n_parked=(5, 5)).sample(np.random.default_rng(0), n_av=2)
        >>> v.n_parked, len(v.parked), [p.lane for p in v.av]
        (5, 5, [0, 1])
    """

    hazard_steps = 110
    v_des = 11.0
    v_max = 16.0
    first_drive_lane = 2
    av_edges = ("W", "E")
    goal_x = 380.0
    crossing_x = 199.5

    def max_participants(self, n_av):
        return n_av + int(self.params["n_parked"][1]) + 3 + 1

    def sample(self, rng, n_av) -> OPIVariant:
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "trigger_tta", "ped_speed")}
        n = self.n(rng, "n_parked")
        parked = parked_row(198.5 - rng.uniform(0.2, 0.8), n, lambda: self.u(rng, "parked_gap"))
        av, bvs = two_lane_traffic(rng, self, n_av, p["av_x"], p["av_speed"])
        return OPIVariant(**p, n_parked=n, parked=parked, av=av, bvs=bvs, state={"released_at": None})

    def populate(self, sim: ScenarioAPI, v: OPIVariant) -> None:
        add_parked(sim, v.parked)
        for k, b in enumerate(v.bvs):
            sim.place(f"bv_{k}", b)
        sim.add_person("ped_0", ["SM", "MN"], 17.5, speed=0.0, arrival_pos=20.0)

    def after_insert(self, sim: ScenarioAPI, v: OPIVariant) -> None:
        V = sim.api.vehicle
        for pid in sim.parked:
            V.setSpeed(pid, 0.0)

    def control(self, sim: ScenarioAPI, v: OPIVariant) -> None:
        st = v.state
        if st["released_at"] is None and sim.time_to_arrival(self.crossing_x, lanes=[0]) <= v.trigger_tta:
            st["released_at"] = sim.t * sim.step_length
            sim.release_persons(["ped_0"], [v.ped_speed])


SPEC = register_scenario(ScenarioSpec(
    name="opi", scenario=OPI, lane_width=3.2, horizon=300, eval_offset=10_000,
    **shipped_net("opi", ("--walkingareas", "true")),
    defaults={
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
    },
))
