"""IJ: intersection jaywalking at a priority intersection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drs_torchrl.envs.scenarios.base import Placement, Scenario, ScenarioAPI, Variant, formation, rear_bvs
from drs_torchrl.envs.scenarios.registry import ScenarioSpec, register_scenario, shipped_net

__all__ = ["IJ", "IJVariant", "SPEC"]


@dataclass(kw_only=True)
class IJVariant(Variant):
    """An IJ variant: speed, av_0's x, the trigger, and per pedestrian ``(queue position, speed, delay)``."""

    av_speed: float
    av_x: float
    trigger_tta: float
    n_peds: int
    peds: list[tuple[float, float, float]]


class IJ(Scenario):
    """Intersection jaywalking: a group of pedestrians crosses the AVs' exit arm of a priority intersection.

    AVs approach the junction eastbound (2 lanes) and go straight. ``n_peds`` pedestrians wait in a queue on the
    sidewalk at the south-east corner; when the first AV is ``trigger_tta`` s from the unmarked crossing of the east arm (x = 4.2 m), each
    starts after its own delay (``ped_delay``) at its own speed (``ped_speed``) and walks north across all four lanes
    of the east arm, ignoring vehicles (``jmIgnoreFoeProb=1``). BVs: westbound traffic on the east arm, one car on
    each minor approach (yielding to the main road), one behind the last AV of each lane.

    Examples:
        >>> import numpy as np
        >>> v = IJ(n_peds=(4, 4)).sample(np.random.default_rng(0), n_av=2)
        >>> v.n_peds, len(v.peds), sorted({b.route for b in v.bvs}, key=str)
        (4, 4, [None, 'r_north', 'r_south', 'r_west'])
    """

    hazard_steps = 110
    v_des = 11.0
    v_max = 16.0
    safety_kind = "brake"
    first_drive_lane = 1
    av_edges = ("WC", "CE")
    goal_x = 150.0
    crossing_x = 4.2
    edge_start = -200.0

    def max_participants(self, n_av):
        return n_av + int(self.params["n_peds"][1]) + 6

    def sample(self, rng, n_av) -> IJVariant:
        p = {k: self.u(rng, k) for k in ("av_speed", "av_x", "trigger_tta")}
        n = self.n(rng, "n_peds")
        # the group waits in a queue on the sidewalk near the corner, 0.6..0.9 m apart
        pos = 139.5 - np.cumsum(np.r_[0.0, rng.uniform(0.6, 0.9, n - 1)])
        peds = [(float(x), self.u(rng, "ped_speed"), self.u(rng, "ped_delay")) for x in rng.permutation(pos)]
        lanes, pos = formation(rng, n_av, 2, p["av_x"], int(rng.integers(2)), self.params["av_spacing"], self.params["side_dx"])
        speed = p["av_speed"]
        bvs = rear_bvs(lanes, pos, (0, 1), p["av_x"], lambda: self.u(rng, "bv_behind_gap"), speed, offset=-self.edge_start)
        # SUMO lane 0 of every arm is the sidewalk: driving lanes count from SUMO lane 1
        bvs.append(Placement(int(rng.integers(2)), rng.uniform(100.0, 150.0), rng.uniform(8.0, 12.0), "r_west"))
        bvs.append(Placement(int(rng.integers(2)), rng.uniform(20.0, 60.0), rng.uniform(8.0, 12.0), "r_west"))
        bvs.append(Placement(0, rng.uniform(90.0, 120.0), rng.uniform(6.0, 10.0), "r_north"))
        bvs.append(Placement(0, rng.uniform(90.0, 120.0), rng.uniform(6.0, 10.0), "r_south"))
        return IJVariant(**p, n_peds=n, peds=peds, av=[Placement(ln, x - self.edge_start, speed) for ln, x in zip(lanes, pos)],
                         bvs=bvs, state={"t0": None, "released": set()})

    def populate(self, sim: ScenarioAPI, v: IJVariant) -> None:
        for k, b in enumerate(v.bvs):
            sim.place(f"bv_{k}", b)
        for k, (pos, _, _) in enumerate(v.peds):
            sim.add_person(f"ped_{k}", ["SC", "CN"], pos, speed=0.0, arrival_pos=20.0)

    def control(self, sim: ScenarioAPI, v: IJVariant) -> None:
        st = v.state
        t = sim.t * sim.step_length
        if st["t0"] is None:
            if sim.time_to_arrival(self.crossing_x) > v.trigger_tta:
                return
            st["t0"] = t
        for k, (_, spd, delay) in enumerate(v.peds):
            if k not in st["released"] and t - st["t0"] + 1e-9 >= delay:
                st["released"].add(k)
                sim.release_persons([f"ped_{k}"], [spd])


SPEC = register_scenario(ScenarioSpec(
    name="ij", scenario=IJ, lane_width=3.2, horizon=250, eval_offset=30_000,
    **shipped_net("ij", ("--walkingareas", "true")),
    defaults={
        "av_speed": (9.0, 12.0),
        "av_x": (-70.0, -55.0),
        "n_peds": (3, 5),
        "trigger_tta": (5.0, 6.5),
        "ped_speed": (1.4, 2.2),
        "ped_delay": (0.0, 1.5),
        "av_spacing": (12.0, 20.0),
        "side_dx": (-15.0, -5.0),
        "bv_behind_gap": (12.0, 25.0),
    },
))
