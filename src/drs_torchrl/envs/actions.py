"""The 23 discrete AV actions and the kinematic bicycle model that executes them.

An action is a pair (longitudinal acceleration ``a`` in m/s^2, front-wheel steering angle ``delta`` in rad) held for
one step. Accelerations are 11 uniform levels in ``[-A_MAX, A_MAX]``, steering angles 13 uniform levels in
``[-DELTA_MAX, DELTA_MAX]``, and steering is only available at zero acceleration, which leaves 11 + 13 - 1 = 23
actions:

============  =====================================  ==================================
index         acceleration (m/s^2)                   steering angle (rad)
============  =====================================  ==================================
0             0 (hold)                               0
1 .. 5        +1, +2, +3, +4, +5                     0
6 .. 10       -1, -2, -3, -4, -5                     0
11 .. 16      0                                      +0.025 .. +0.150 (left, CCW)
17 .. 22      0                                      -0.025 .. -0.150 (right, CW)
============  =====================================  ==================================

The bicycle model is referenced at the centre of the box with the centre of gravity half-way along the wheelbase
``WHEELBASE``: slip angle ``beta = atan(tan(delta) / 2)``, ``x += v cos(psi + beta) dt``,
``y += v sin(psi + beta) dt``, ``psi += v cos(beta) tan(delta) / WHEELBASE * dt``, ``v = clip(v + a dt, 0, v_max)``
(explicit Euler with the speed of the start of the step for the pose, semi-implicit for the speed).

Examples:
    >>> from drs_torchrl.envs.actions import ACTION_TABLE, bicycle_step
    >>> ACTION_TABLE.shape, ACTION_TABLE[0].tolist(), ACTION_TABLE[10].tolist()
    ((23, 2), [0.0, 0.0], [-5.0, 0.0])
    >>> x, y, psi, v = bicycle_step(0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.1, 20.0)
    >>> round(float(x), 3), float(y), float(psi), float(v)
    (1.0, 0.0, 0.0, 10.0)
"""

from __future__ import annotations

import numpy as np

from drs_torchrl.contract import N_ACCEL_LEVELS, N_ACTIONS, N_STEER_LEVELS
from drs_torchrl.envs._util import clip as _clip


__all__ = ["A_MAX", "DELTA_MAX", "WHEELBASE", "ACTION_TABLE", "ACCEL_ACTIONS", "STEER_ACTIONS", "HOLD", "bicycle_step", "make_action_table"]

#: Maximum |acceleration| (m/s^2); the authors' AVs accelerate and brake at up to 5 m/s^2.
A_MAX = 5.0
#: Maximum |steering angle| (rad), about 8.6 deg: at 10 m/s a full lock gives a yaw rate of 0.37 rad/s.
DELTA_MAX = 0.15
#: Wheelbase (m) of the AV (a 4.5 m long passenger car).
WHEELBASE = 2.7
#: Index of the hold action (a = 0, delta = 0).
HOLD = 0


def make_action_table(a_max: float = A_MAX, delta_max: float = DELTA_MAX) -> np.ndarray:
    """The ``[23, 2]`` table of (acceleration, steering angle) for given limits (layout in the module doc)."""
    if a_max <= 0 or delta_max <= 0:
        raise ValueError(f"a_max and delta_max must be positive, got a_max={a_max}, delta_max={delta_max}")
    na, ns = (N_ACCEL_LEVELS - 1) // 2, (N_STEER_LEVELS - 1) // 2
    acc = a_max * np.arange(1, na + 1) / na
    steer = delta_max * np.arange(1, ns + 1) / ns
    table = np.zeros((N_ACTIONS, 2))
    table[1 : 1 + na, 0] = acc
    table[1 + na : 1 + 2 * na, 0] = -acc
    table[1 + 2 * na : 1 + 2 * na + ns, 1] = steer
    table[1 + 2 * na + ns :, 1] = -steer
    return table


#: (acceleration m/s^2, steering angle rad) of each action; index 0 = hold (0, 0).
ACTION_TABLE: np.ndarray = make_action_table()
ACTION_TABLE.setflags(write=False)
#: indices of the pure acceleration / braking actions and of the steering actions
ACCEL_ACTIONS = np.arange(1, N_ACCEL_LEVELS)
STEER_ACTIONS = np.arange(N_ACCEL_LEVELS, N_ACTIONS)


def bicycle_step(x, y, psi, v, accel, delta, dt: float, v_max: float, wheelbase: float = WHEELBASE):
    """One step of the kinematic bicycle model (centre reference); all state/action arguments broadcast.

    Returns:
        ``(x, y, psi, v)`` after ``dt`` seconds; ``v`` is clipped to ``[0, v_max]`` (no reversing).
    """
    beta = np.arctan(0.5 * np.tan(delta))
    x_n = x + v * np.cos(psi + beta) * dt
    y_n = y + v * np.sin(psi + beta) * dt
    psi_n = psi + v * np.cos(beta) * np.tan(delta) / wheelbase * dt
    v_n = _clip(v + accel * dt, 0.0, v_max)
    return x_n, y_n, psi_n, v_n
