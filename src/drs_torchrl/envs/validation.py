"""Input checks of the env layer: actions and episode lengths that would otherwise be coerced silently."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["as_action_array", "check_legal_actions", "check_horizon", "check_choice", "check_count"]


def as_action_array(actions: Any, agents: Sequence[str]) -> np.ndarray:
    """``actions`` as an int64 array, refusing values that ``astype(int64)`` would silently change.

    Integers (any integer dtype) pass; integer-valued floats (``3.0``) are accepted; bools, fractional floats
    (``0.5`` would become 0), NaN and inf (INT64_MIN) raise a ``ValueError`` naming the agent, the value and the fix.
    Shape and range are checked by the caller.

    Examples:
        >>> from drs_torchrl.envs.validation import as_action_array
        >>> as_action_array([3, 4.0], ["av_0", "av_1"]).tolist()
        [3, 4]
        >>> as_action_array([0.5, 1], ["av_0", "av_1"])
        Traceback (most recent call last):
        ...
        ValueError: action 0.5 of av_0 is not an integer: actions are indices into the action table (ints 0..N-1); pass an integer array (e.g. the policy's ("agents", "action")), not probabilities or rounded values.
    """
    act = np.asarray(actions)
    if act.dtype == np.bool_:
        raise ValueError(
            f"actions are booleans ({act.tolist()}); they would be read as actions 0/1. Pass integer action indices "
            "(e.g. np.int64), not a mask."
        )
    if np.issubdtype(act.dtype, np.integer):
        return act.astype(np.int64, copy=False)
    if not (np.issubdtype(act.dtype, np.floating) or act.dtype == object):
        raise ValueError(f"actions must be integer action indices, got dtype {act.dtype} ({act.tolist()!r:.80}).")
    try:
        flt = act.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"actions must be integer action indices, got {act.tolist()!r:.80}.") from exc
    for i, a in enumerate(flt.reshape(-1)):
        name = agents[i] if i < len(agents) else f"index {i}"
        if not np.isfinite(a):
            raise ValueError(f"action {a} of {name} is not finite: the policy produced NaN/inf; check its outputs "
                             "(e.g. NaN logits from diverged weights) and pass integer action indices.")
        if a != np.floor(a):
            raise ValueError(f"action {a} of {name} is not an integer: actions are indices into the action table "
                             "(ints 0..N-1); pass an integer array (e.g. the policy's (\"agents\", \"action\")), not "
                             "probabilities or rounded values.")
    return flt.astype(np.int64)


def check_legal_actions(act: np.ndarray, mask: np.ndarray, rows, agents: Sequence[str], n_actions: int) -> None:
    """Raise a ``ValueError`` naming the agent when ``act[i]`` of a row ``i`` in ``rows`` is outside
    ``0..n_actions-1`` or masked out by ``mask[i]``.

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.envs.validation import check_legal_actions
        >>> check_legal_actions(np.array([1]), np.array([[True, False]]), [0], ["av_0"], 2)
        Traceback (most recent call last):
        ...
        ValueError: action 1 of av_0 is masked (illegal) in this state; legal actions: [0]
    """
    for i in rows:
        a = int(act[i])
        if not 0 <= a < n_actions:
            raise ValueError(f"action {a} of {agents[i]} is outside 0..{n_actions - 1}")
        if not mask[i, a]:
            raise ValueError(
                f"action {a} of {agents[i]} is masked (illegal) in this state; legal actions: "
                f"{np.flatnonzero(mask[i]).tolist()}"
            )


def check_horizon(horizon: Any) -> int | None:
    """``horizon`` as an int (None passes), refusing bools, fractions (1.5 would become 1) and values below 1.

    Examples:
        >>> from drs_torchrl.envs.validation import check_horizon
        >>> check_horizon(40), check_horizon(40.0), check_horizon(None)
        (40, 40, None)
    """
    if horizon is None:
        return None
    ok = not isinstance(horizon, bool) and isinstance(horizon, (int, float, np.integer, np.floating))
    if ok and np.isfinite(horizon) and float(horizon) == int(horizon) and int(horizon) >= 1:
        return int(horizon)
    raise ValueError(
        f"horizon must be a whole number of env steps >= 1 (0.1 s each), got horizon={horizon!r}; e.g. horizon=300 "
        "(30 s), or None for the scenario's default."
    )


def check_choice(name: str, value: Any, choices: Sequence) -> Any:
    """``value`` if it is one of ``choices``, else ``ValueError("unknown <name> ...; expected one of ...")``.

    Examples:
        >>> from drs_torchrl.envs.validation import check_choice
        >>> check_choice("obs_mode", "local", ("fused", "local"))
        'local'
    """
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; expected one of {tuple(choices)}")
    return value


def check_count(value: Any, lo: int, hi: int | None = None) -> int | None:
    """``value`` as an int if it is an integer (not a bool) in ``lo..hi`` (no upper bound for ``hi=None``), else
    ``None`` (the caller raises its own message).

    Examples:
        >>> from drs_torchrl.envs.validation import check_count
        >>> check_count(3, 1, 4), check_count(True, 1, 4), check_count(5, 1)
        (3, None, 5)
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo or (hi is not None and value > hi):
        return None
    return int(value)
