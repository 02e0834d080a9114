"""What a step returns, and the action repeat that folds ``decision_interval`` simulation steps into one.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.stepping import StepResult
    >>> r = StepResult(obs={}, reward=np.zeros(2), safety_reward=np.zeros(2), terminated=np.zeros(2, bool),
    ...                truncated=np.zeros(2, bool))
    >>> r.reward.shape, r.info
    ((2,), {})
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drs_torchrl.contract import INFO_FIELDS
from drs_torchrl.envs.masks import nearest_legal

__all__ = ["StepResult", "repeat_action"]


@dataclass
class StepResult:
    """What :meth:`~drs_torchrl.envs.core.MASCSSimulation.step` returns (all arrays indexed by AV, ``A = n_av``)."""

    obs: dict[str, np.ndarray]
    reward: np.ndarray
    safety_reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


def repeat_action(advance: Callable[[np.ndarray], StepResult], act: np.ndarray, k: int,
                  mask: Callable[[], np.ndarray], alive: Callable[[], np.ndarray], over: Callable[[], bool]) -> StepResult:
    """Hold each AV's action for ``k`` simulation steps (``advance`` runs one).

    Every sub-step re-checks the mask of the state it starts from (``mask()``): an action that became illegal (e.g.
    accelerating at ``v_max``, constraint (f) after a neighbour moved alongside) is replaced by the legal action
    nearest in (acceleration, steering). Rewards of both kinds are summed over the sub-steps; collision, off-road and
    arrival flags are OR-ed (``collided_with`` keeps the first contact); speed and accelerations are means over the
    sub-steps each AV was alive; the repeat ends at the first sub-step after which ``over()`` holds.
    """
    A = len(act)
    task, safe = np.zeros(A, dtype=np.float32), np.zeros(A, dtype=np.float32)
    info_sum = {n: np.zeros(A) for n in ("speed", "lat_accel", "lon_accel")}
    flags = {n: np.zeros(A, dtype=bool) for n in ("collided", "off_road", "arrived")}
    coll_with = np.zeros(A, dtype=np.int64)
    coll_ahead = np.zeros(A, dtype=bool)
    alive_steps = np.zeros(A)
    a = act.copy()
    for sub in range(k):
        if sub:
            a = nearest_legal(a, mask())
        alive0 = alive().copy()
        res = advance(a)
        task += res.reward
        safe += res.safety_reward
        alive_steps += alive0
        for n in info_sum:
            info_sum[n] += np.where(alive0, res.info[n], 0.0)
        for n in flags:
            flags[n] |= res.info[n]
        first = coll_with == 0
        coll_ahead = np.where(first, res.info["collided_ahead"], coll_ahead)
        coll_with = np.where(first, res.info["collided_with"], coll_with)
        if over():
            break
    info = {n: (info_sum[n] / np.maximum(alive_steps, 1)).astype(np.float32) for n in info_sum}
    info.update(flags, collided_with=coll_with, collided_ahead=coll_ahead)
    info = {n: info[n] for n in INFO_FIELDS}
    return StepResult(res.obs, task, safe, res.terminated, res.truncated, info)
