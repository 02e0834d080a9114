"""MASCS environments: the libsumo simulation core and its two faces.

* :class:`MASCSEnv` (native TorchRL ``EnvBase``, what :func:`make_env` returns) and :class:`EnvFactory` (picklable
  constructor for ``ParallelEnv`` / multi-process collectors);
* :class:`MASCSTiledEnv` (``batch_size=[K]``: ``K`` worlds in one SUMO simulation, :class:`TiledSimulation`,
  each seeing SUMO through a :class:`WorldAPI`; what training collects from with ``collector.num_worlds``);
* :class:`MASCSParallelEnv` (PettingZoo ``ParallelEnv``, usable through TorchRL's ``PettingZooWrapper``);
* :class:`MASCSSimulation`, :data:`SCENARIOS`, the evaluation seeds and :data:`ACTION_TABLE` from the core;
* :class:`BrakeOrCrashEnv`, a vectorised pure-torch toy task with the same key contract (learning checks);
* :class:`MaskedRandomPolicy` for warm-up; :class:`TopDownRenderer`, :func:`render_rgb`, :func:`save_png`.

Names are imported lazily (PEP 562), so ``import drs_torchrl.envs.actions`` does not pull in TorchRL,
PettingZoo or matplotlib.

Examples:
    >>> from drs_torchrl.envs import SCENARIOS, make_env
    >>> SCENARIOS
    ('lveb', 'opi', 'rpc', 'ij')
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> submodule that defines it
_EXPORTS = {
    "MASCSSimulation": "core",
    "StepResult": "core",
    "SCENARIOS": "core",
    "EVAL_SEEDS": "core",
    "eval_seeds": "core",
    "train_seed": "core",
    "ACTION_TABLE": "actions",
    "MASCSEnv": "torchrl_env",
    "MASCSTiledEnv": "tiled_env",
    "TiledSimulation": "worlds",
    "WorldAPI": "worlds",
    "MASCSParallelEnv": "pettingzoo_env",
    "make_env": "factory",
    "EnvFactory": "factory",
    "validate_env_args": "factory",
    "N_AV_RANGE": "factory",
    "MaskedRandomPolicy": "random_policy",
    "BrakeOrCrashEnv": "toy",
    "LookAheadDriver": "reference",
    "HoldPolicy": "reference",
    "AV_DRIVERS": "core",
    "ScenarioSpec": "scenarios",
    "register_scenario": "scenarios",
    "get_scenario": "scenarios",
    "scenario_names": "scenarios",
    "TopDownRenderer": "render",
    "render_rgb": "render",
    "save_png": "render",
    "box_corners": "render",
    "KIND_COLOURS": "render",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
