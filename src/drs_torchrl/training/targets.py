"""What turns a collected batch into learning targets, independent of the algorithm: the per-step discount from a
discount per second of simulated time, and reward scaling before the advantage estimators.

A discount per step means different things at different step lengths (0.9 per 0.1 s step forgets a collision 1 s
later; 0.9 per 0.5 s decision 5 s later). Recipes therefore may give ``loss.gamma_per_second`` and derive the per-step
discount from the env's decision step ``dt``: ``gamma = gamma_per_second ** dt``.

Reward scaling multiplies the rewards the value estimators read (task and safety alike) by one constant, after the
training statistics have read the raw ones, so logged returns and evaluation metrics stay in the paper's units
while the critics regress targets of order one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from drs_torchrl.contract import Keys

__all__ = ["step_discount", "scale_rewards_"]


def step_discount(dt: float, *, gamma: float | None = None, gamma_per_second: float | None = None) -> float:
    """The per-step discount: ``gamma_per_second ** dt`` when given, else ``gamma`` (per step).

    Args:
        dt: length (s) of one env (decision) step.
        gamma: discount per step (used when ``gamma_per_second`` is None).
        gamma_per_second: discount per second of simulated time, in (0, 1].

    Raises:
        ValueError: neither is given, or a value outside (0, 1], or ``dt <= 0``.

    Examples:
        >>> round(step_discount(0.5, gamma_per_second=0.81), 4)
        0.9
        >>> step_discount(0.1, gamma=0.99)
        0.99
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if gamma_per_second is not None:
        g = float(gamma_per_second)
        if not 0.0 < g <= 1.0:
            raise ValueError(f"gamma_per_second must lie in (0, 1], got {gamma_per_second!r}")
        return g**dt
    if gamma is None:
        raise ValueError("give gamma (per step) or gamma_per_second")
    if not 0.0 < float(gamma) <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma!r}")
    return float(gamma)


def scale_rewards_(
    batch: TensorDictBase,
    scale: float,
    keys: Iterable[NestedKey] = (("next", *Keys.reward), ("next", *Keys.safety_reward)),
) -> TensorDictBase:
    """Multiply the reward entries ``keys`` of ``batch`` by ``scale`` in place (missing keys are skipped).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"agents": {"reward": torch.full((2, 1), 50.0)}}}, [2])
        >>> scale_rewards_(td, 0.01)["next", "agents", "reward"].flatten().tolist()
        [0.5, 0.5]
    """
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"reward scale must be a positive finite number, got {scale!r}")
    if scale == 1.0:
        return batch
    for key in keys:
        r = batch.get(key, None)
        if r is not None:
            batch.set_(key, r * scale)
    return batch
