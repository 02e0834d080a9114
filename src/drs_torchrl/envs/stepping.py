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

import numpy as np

from drs_torchrl.contract import INFO_FIELDS
from drs_torchrl.envs.masks import nearest_legal

__all__ = ["StepResult", "ActionRepeat"]


@dataclass
class StepResult:
    """What :meth:`~drs_torchrl.envs.core.MASCSSimulation.step` returns (all arrays indexed by AV, ``A = n_av``)."""

    obs: dict[str, np.ndarray]
    reward: np.ndarray
    safety_reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


class ActionRepeat:
    """Holds each AV's action for ``k`` simulation steps (the action repeat of ``decision_interval``), one sub-step at
    a time.

    The caller runs the sub-steps (:meth:`~drs_torchrl.envs.core.MASCSSimulation.step`): :meth:`action` gives the actions of the next sub-step from the mask of the state it
    starts from, :meth:`add` folds that sub-step's result in, and :meth:`result` is the decision's result. Splitting
    the loop this way lets several worlds of one SUMO simulation (:class:`~drs_torchrl.envs.worlds.TiledSimulation`)
    advance their decisions in lockstep, one ``simulationStep`` for all of them per sub-step.

    Every sub-step re-checks the mask of the state it starts from: an action that became illegal (e.g. accelerating
    at ``v_max``, constraint (f) after a neighbour moved alongside) is replaced by the legal action nearest in
    (acceleration, steering). Rewards of both kinds are summed over the sub-steps; collision, off-road and arrival
    flags are OR-ed (``collided_with`` keeps the first contact); speed and accelerations are means over the sub-steps
    each AV was alive.

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.envs.stepping import ActionRepeat, StepResult
        >>> info = {"speed": np.ones(1), "lat_accel": np.zeros(1), "lon_accel": np.zeros(1),
        ...         "collided": np.zeros(1, bool), "collided_with": np.zeros(1, np.int64),
        ...         "collided_ahead": np.zeros(1, bool), "off_road": np.zeros(1, bool), "arrived": np.zeros(1, bool)}
        >>> rep = ActionRepeat(np.array([3]), k=2)
        >>> for _ in range(2):
        ...     a = rep.action(np.ones((1, 23), bool))
        ...     rep.add(StepResult({}, np.ones(1, np.float32), np.ones(1, np.float32), np.zeros(1, bool),
        ...                        np.zeros(1, bool), info), alive0=np.ones(1, bool))
        >>> r = rep.result()
        >>> int(a[0]), float(r.reward[0]), float(r.info["speed"][0]), rep.sub
        (3, 2.0, 1.0, 2)
    """

    def __init__(self, act: np.ndarray, k: int) -> None:
        A = len(act)
        self.k, self.sub = int(k), 0
        self._task, self._safe = np.zeros(A, dtype=np.float32), np.zeros(A, dtype=np.float32)
        self._info_sum = {n: np.zeros(A) for n in ("speed", "lat_accel", "lon_accel")}
        self._flags = {n: np.zeros(A, dtype=bool) for n in ("collided", "off_road", "arrived")}
        self._coll_with = np.zeros(A, dtype=np.int64)
        self._coll_ahead = np.zeros(A, dtype=bool)
        self._alive_steps = np.zeros(A)
        self._a = act.copy()
        self._last: StepResult | None = None

    def action(self, mask: np.ndarray) -> np.ndarray:
        """The actions of the next sub-step (``mask``: the legal actions of the state it starts from; the first
        sub-step plays the chosen actions as they are)."""
        if self.sub:
            self._a = nearest_legal(self._a, mask)
        return self._a

    def add(self, res: StepResult, alive0: np.ndarray) -> None:
        """Fold in one sub-step's result (``alive0``: which AVs were alive when it started)."""
        self._task += res.reward
        self._safe += res.safety_reward
        self._alive_steps += alive0
        for n in self._info_sum:
            self._info_sum[n] += np.where(alive0, res.info[n], 0.0)
        for n in self._flags:
            self._flags[n] |= res.info[n]
        first = self._coll_with == 0
        self._coll_ahead = np.where(first, res.info["collided_ahead"], self._coll_ahead)
        self._coll_with = np.where(first, res.info["collided_with"], self._coll_with)
        self._last = res
        self.sub += 1

    def result(self) -> StepResult:
        """The decision's result: the last sub-step's observation and end flags, the folded rewards and info."""
        res = self._last
        info = {n: (self._info_sum[n] / np.maximum(self._alive_steps, 1)).astype(np.float32) for n in self._info_sum}
        info.update(self._flags, collided_with=self._coll_with, collided_ahead=self._coll_ahead)
        info = {n: info[n] for n in INFO_FIELDS}
        return StepResult(res.obs, self._task, self._safe, res.terminated, res.truncated, info)
