"""Scenario calibration: which share of a scenario's variants each reference driver survives.

    PYTHONPATH=src python docs/calibrate_scenarios.py --seeds 200            # every scenario, current defaults
    PYTHONPATH=src python docs/calibrate_scenarios.py --scenarios lveb --preset paper

Drivers (2 AVs, training seeds 0..n-1, episodes cut at the scenario's ``hazard_steps``; a variant counts as
crashed when any AV collides):

* ``keep``: every AV keeps its speed (action 0).
* ``oracle@tau``: every AV keeps its speed until ``tau`` seconds after the hazard's onset (read from the scenario's
  own trigger state: the LVEB lead starts braking, the OPI pedestrian is released, the RPC car starts to pull out,
  the IJ group is triggered), then brakes at the full 5 m/s^2 to a standstill.
* ``sumo``: SUMO's driver model drives the AVs (``av_driver="sumo"``).
* ``scripted``: the observation-only look-ahead rule :class:`drs_torchrl.envs.reference.LookAheadDriver`.

Prints a markdown table of collision rates (% of variants).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drs_torchrl.envs.actions import HOLD
from drs_torchrl.envs.core import MASCSSimulation
from drs_torchrl.envs.scenarios import PRESETS, SCENARIO_CLASSES

BRAKE = 10  # -5 m/s^2
TAUS = (0.0, 0.5, 1.0)


def onset(sim) -> float | None:
    """Time (s) of the hazard's onset from the scenario's trigger state, ``None`` before it."""
    st, name = sim._variant["state"], sim.scenario.name
    if name == "lveb":
        return None if st["phase"] == "cruise" else sim._variant["brake_time"]
    if name == "opi":
        return st["released_at"]
    if name == "rpc":
        return None if st["t0"] is None else st["t0"] * sim.step_length
    return st["t0"]


def run(sim, driver: str, seeds, tau: float = 0.0, scripted=None) -> float:
    crashed = 0
    for seed in seeds:
        obs = sim.reset(seed=int(seed))
        if scripted is not None:
            scripted.reset()
        while True:
            if driver == "oracle":
                t0 = onset(sim)
                brake = t0 is not None and sim.t * sim.step_length >= t0 + tau - 1e-9
                a = np.full(sim.n_av, BRAKE if brake else HOLD, dtype=np.int64)
                a = np.where(obs["action_mask"][np.arange(sim.n_av), a], a, HOLD)
            elif driver == "scripted":
                a = scripted.act_numpy(obs["kinematics"], obs["node_mask"], obs["action_mask"])
            else:  # keep, sumo (actions ignored)
                a = np.zeros(sim.n_av, dtype=np.int64)
            r = sim.step(a)
            obs = r.obs
            if r.info["collided"].any():
                crashed += 1
                break
            if not sim.alive.any() or r.truncated.any():
                break
    return 100.0 * crashed / len(seeds)


def calibrate(scenario: str, seeds, overrides: dict, drivers) -> dict[str, float]:
    from drs_torchrl.envs.reference import LookAheadDriver

    out = {}
    h = SCENARIO_CLASSES[scenario].hazard_steps
    sim = MASCSSimulation(scenario, n_av=2, horizon=h, **overrides)
    try:
        for d in drivers:
            if d == "sumo":
                continue
            if d == "oracle":
                for tau in TAUS:
                    out[f"oracle@{tau:g}s"] = run(sim, "oracle", seeds, tau)
            elif d == "scripted":
                out[d] = run(sim, d, seeds, scripted=LookAheadDriver.for_scenario(scenario))
            else:
                out[d] = run(sim, d, seeds)
    finally:
        sim.close()
    if "sumo" in drivers:
        sim = MASCSSimulation(scenario, n_av=2, horizon=h, av_driver="sumo", **overrides)
        try:
            out["sumo"] = run(sim, "sumo", seeds)
        finally:
            sim.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=sorted(SCENARIO_CLASSES))
    p.add_argument("--seeds", type=int, default=200)
    p.add_argument("--preset", default=None, help="a named preset of drs_torchrl.envs.scenarios.PRESETS, e.g. paper")
    p.add_argument("--drivers", nargs="+", default=["keep", "oracle", "sumo", "scripted"])
    args = p.parse_args()
    seeds = range(args.seeds)
    rows = {}
    for sc in args.scenarios:
        t = time.perf_counter()
        overrides = dict(PRESETS[args.preset][sc]) if args.preset else {}
        rows[sc] = calibrate(sc, seeds, overrides, args.drivers)
        print(f"{sc}: {rows[sc]} ({time.perf_counter() - t:.0f} s)", flush=True)
    cols = list(next(iter(rows.values())))
    print(f"\nCollision rate (% of {args.seeds} variants, training seeds 0..{args.seeds - 1}, 2 AVs, "
          f"preset {args.preset or 'defaults'}):\n")
    print("| scenario | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for sc, r in rows.items():
        print(f"| {sc} | " + " | ".join(f"{r[c]:.1f}" for c in cols) + " |")


if __name__ == "__main__":
    main()
