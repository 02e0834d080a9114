"""The MASCS scenarios, one file each, and the one registry they are registered in.

======================  =====================================================================================
``registry.py``         :class:`ScenarioSpec` (frozen: net, lane width, road heading, horizon, evaluation-seed
                        offset, step length, route / vtype names, defaults), :func:`register_scenario`,
                        :func:`get_scenario`, :func:`scenario_names`, the seeds
``base.py``             :class:`Scenario` (behaviour), :class:`Variant` (typed sample), :class:`ScenarioAPI`
                        (what the hooks may do to the simulation), the shared placement helpers
``lveb.py`` ...         one scenario each: its class, its variant dataclass and its registered ``SPEC``
======================  =====================================================================================

A fifth scenario is a ``Scenario`` subclass plus ``register_scenario(ScenarioSpec(...))``: from then on
``MASCSSimulation(name)``, :func:`eval_seeds` and the net builder know it (see ``tests/test_scenario_registry.py``).
:data:`SCENARIOS`, :data:`EVAL_SEEDS`, :data:`SCENARIO_CLASSES` and ``sumo_nets.build.SCENARIO_NETS`` are live
read-only views of the registry: the four shipped MASCS scenarios, plus any registered later (until unregistered).

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.scenarios import LVEB, SCENARIO_CLASSES, get_scenario
    >>> sc = LVEB(brake_decel=(9.0, 9.0))
    >>> v = sc.sample(np.random.default_rng(0), n_av=2)
    >>> v["brake_decel"], len(v["av"]), SCENARIO_CLASSES["lveb"] is LVEB
    (9.0, 2, True)
    >>> get_scenario("ij").road_heading, get_scenario("ij").lane_width
    (0.0, 3.2)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from drs_torchrl.envs.scenarios.base import (
    CAR_LEN, Placement, Scenario, ScenarioAPI, Variant, add_parked, formation, parked_row, rear_bvs, two_lane_traffic,
)
from drs_torchrl.envs.scenarios.registry import (
    EVAL_BASE, EVAL_RANGE, ScenarioSpec, _LiveMapping, _Names, check_lane_width, eval_seeds, get_scenario,
    register_scenario, scenario_names, shipped_net, train_seed, unregister_scenario,
)
from drs_torchrl.envs.scenarios.lveb import LVEB, LVEBVariant  # noqa: E402 - registration order = index order
from drs_torchrl.envs.scenarios.opi import OPI, OPIVariant
from drs_torchrl.envs.scenarios.rpc import RPC, RPCVariant
from drs_torchrl.envs.scenarios.ij import IJ, IJVariant
from drs_torchrl.sumo_nets import NETS_DIR

__all__ = [
    "Scenario", "LVEB", "OPI", "RPC", "IJ", "SCENARIO_CLASSES", "NETS_DIR", "PRESETS", "SCENARIOS", "EVAL_SEEDS",
    "ScenarioSpec", "register_scenario", "unregister_scenario", "get_scenario", "scenario_names", "shipped_net",
    "check_lane_width", "eval_seeds", "train_seed", "EVAL_BASE", "EVAL_RANGE", "ScenarioAPI", "Variant", "Placement", "LVEBVariant",
    "OPIVariant", "RPCVariant", "IJVariant", "CAR_LEN", "formation", "rear_bvs", "two_lane_traffic", "parked_row",
    "add_parked",
]

#: the registered scenario names, live (the four MASCS scenarios first, then any registered later)
SCENARIOS: Sequence[str] = _Names()
#: 200 evaluation seeds per registered scenario, live (disjoint from training seeds, which are < 1_000_000)
EVAL_SEEDS: Mapping[str, tuple[int, ...]] = _LiveMapping(eval_seeds)


class _Classes(_LiveMapping):
    """Read-only ``{name: Scenario subclass}`` of every registered scenario (live: later registrations appear)."""

    def __init__(self) -> None:
        super().__init__(lambda name: get_scenario(name).scenario)


SCENARIO_CLASSES: Mapping[str, type[Scenario]] = _Classes()


#: Named sets of scenario overrides, ``{preset: {scenario: {parameter: (lo, hi)}}}``: e.g.
#: ``MASCSSimulation("lveb", **PRESETS["paper"]["lveb"])``. ``"paper"`` holds the ranges before the calibration of
#: docs/scenarios.md (the earlier defaults, closer to the paper's authors' LVEB: lead at -10 m/s^2 right ahead).
PRESETS: dict[str, dict[str, dict[str, object]]] = {
    "paper": {"lveb": {"lead_gap": (10.0, 22.0)}, "opi": {}, "rpc": {}, "ij": {}},
}
