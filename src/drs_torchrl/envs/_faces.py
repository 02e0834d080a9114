"""Helpers shared by the two faces (PettingZoo and native TorchRL) of the simulation core.

Both faces must agree bit for bit on what they emit, so everything they both compute lives here once: the dtypes of
the info fields, the info emitted at reset, and the aggregation of per-AV end flags into episode-level flags.
"""

from __future__ import annotations

import numpy as np

from drs_torchrl.contract import INFO_FIELDS, Kin

__all__ = ["INFO_DTYPES", "SAFETY_REWARD_INFO", "reset_info", "episode_done_flags"]

#: numpy dtype of every per-step info field (``contract.INFO_FIELDS``) as the core writes it.
INFO_DTYPES: dict[str, np.dtype] = {
    "speed": np.dtype(np.float32),
    "lat_accel": np.dtype(np.float32),
    "lon_accel": np.dtype(np.float32),
    "collided": np.dtype(np.bool_),
    "collided_with": np.dtype(np.int64),
    "collided_ahead": np.dtype(np.bool_),
    "off_road": np.dtype(np.bool_),
    "arrived": np.dtype(np.bool_),
}
if set(INFO_DTYPES) != set(INFO_FIELDS):  # pragma: no cover - guards a contract change
    raise RuntimeError(f"INFO_DTYPES {sorted(INFO_DTYPES)} out of sync with contract.INFO_FIELDS {INFO_FIELDS}")

#: Name of the extra info entry of the PettingZoo face that carries the safety reward.
SAFETY_REWARD_INFO = "safety_reward"


def reset_info(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Info fields at reset: the ego speed read from the kinematics, zero accelerations, no event flags.

    Args:
        obs: the core's observation dict (``"kinematics"`` is ``[A, N, K]``, node 0 is the ego AV).

    Returns:
        One ``[A]`` array per ``contract.INFO_FIELDS`` entry, with the dtypes of :data:`INFO_DTYPES`.
    """
    kin = obs["kinematics"]
    n_av = kin.shape[0]
    info = {name: np.zeros(n_av, dtype=dtype) for name, dtype in INFO_DTYPES.items()}
    info["speed"] = np.ascontiguousarray(kin[:, 0, Kin.SPEED], dtype=np.float32)
    return info


def episode_done_flags(terminated: np.ndarray, truncated: np.ndarray) -> tuple[bool, bool, bool]:
    """Episode-level ``(done, terminated, truncated)`` from per-AV flags.

    The episode is done when every AV is done. It counts as terminated when every AV terminated (collision,
    off-road, arrival) and as truncated when it is done but at least one AV was cut by the horizon, so that
    ``done == terminated or truncated`` always holds.
    """
    done_av = terminated | truncated
    done = bool(done_av.all())
    term = bool(terminated.all())
    return done, term, done and not term
