"""Reference-driver rows for the results tables: the same env, seeds and metrics as a learned checkpoint.

:func:`evaluate_reference` plays one of :data:`drs_torchrl.envs.reference.REFERENCE_DRIVERS` on the first
``episodes`` fixed evaluation seeds of a scenario through :func:`~drs_torchrl.evaluation.evaluate_policy`:
``"scripted"`` (the look-ahead rule on the observation), ``"sumo"`` (SUMO's driver model moves the AVs,
``make_env(..., av_driver="sumo")``; the actions sent are ignored), ``"keep"`` (every AV keeps its speed).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drs_torchrl.evaluation.runner import EvaluationResult, env_step_length, evaluate_policy

__all__ = ["REFERENCE_NAMES", "evaluate_reference"]

#: table row names of the reference drivers
REFERENCE_NAMES = {"scripted": "Scripted look-ahead", "sumo": "SUMO driver", "keep": "Keep speed"}


def evaluate_reference(driver: str, scenario: str, *, episodes: int = 200, n_av: int = 2, progress: bool | Any = False,
                       env_kwargs: Mapping[str, Any] | None = None) -> EvaluationResult:
    """One reference driver on the first ``episodes`` evaluation seeds of ``scenario`` (``env_kwargs`` go to
    ``make_env``, e.g. scenario overrides, ``horizon`` or ``decision_interval``; the scripted rule plans for the
    env's decision step). ``progress``: as :func:`~drs_torchrl.evaluation.evaluate_policy`'s (a bool or a bar).

    Examples:
        >>> from drs_torchrl.evaluation.reference import evaluate_reference
        >>> res = evaluate_reference("sumo", "lveb", episodes=1, env_kwargs={"horizon": 5})
        >>> res.summary["cr"], res.summary["steps"]
        (0.0, 5.0)
    """
    from drs_torchrl.envs import make_env
    from drs_torchrl.envs.reference import REFERENCE_DRIVERS, HoldPolicy, LookAheadDriver

    if driver not in REFERENCE_DRIVERS:
        raise ValueError(f"unknown reference driver {driver!r}; expected one of {REFERENCE_DRIVERS}")
    kw = dict(env_kwargs or {})
    if driver == "sumo":
        kw["av_driver"] = "sumo"
    env = make_env(scenario, n_av=n_av, **kw)
    try:
        # the rule plans one decision ahead: give it the env's decision step (0.5 s at decision_interval=5)
        policy = (LookAheadDriver.for_scenario(scenario, dt=env_step_length(env)) if driver == "scripted"
                  else HoldPolicy())
        return evaluate_policy(env, policy, episodes=episodes, scenario=scenario, progress=progress)
    finally:
        env.close()
