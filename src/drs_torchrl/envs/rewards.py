"""The one reward definition of drs_torchrl: the task reward and the safety reward of the paper (numpy, per AV).

Task reward (per AV and step)::

    R_task = -C0                                          if the AV collided on this step (the paper; or
                                                          -C0 * severity(impact speed), collision_severity)
           = W_VEL * r_vel + W_DIST * r_dist + W_COMF * r_comf   otherwise
    r_vel  = clip(1 - |v - v_des| / v_des, -1, 1)         (f4 of the speed error Delta v = v - v_des)
    r_dist = -min(1/d - 1/D_MAX, R_DIST_MAX) if d < D_MAX else 0   (f3 of the bumper gap d to the participant ahead)
    r_comf = -max(0.5 * ((a_lon / A_LON_REF)^2 + (a_lat / A_LAT_REF)^2), ... ) clipped to [-1, 0]

with ``A_LON_REF`` 2.40 m/s^2 when accelerating and 4.05 m/s^2 when braking and ``A_LAT_REF`` = 4.89 m/s^2 (nuPlan
comfort bounds). That is the paper's task reward (``kind="paper"``). The kit's default (``kind="kit"``, beyond the
paper) is built so that every crash-free way through a hazard out-earns every crashing one while a crash still
costs more the harder it is (checked on 50 variants per scenario by ``benchmarks/reward_ranking.py``, docs/results.md,
and on 4 per scenario in the suite, ``tests/test_reward_ranking.py``)::

    R_task = -C_KIT (scaled by the impact severity with floor KIT_SEVERITY_FLOOR)     on a collision
           = W_VEL * r_vel + W_DIST * r_head + W_COMF * r_comf + W_LANE * r_lane  otherwise
    r_head = -clip(1 - (d / v) / T_HEADWAY, 0, 1)     time headway d / v: a car at standstill pays nothing
    r_lane = -min(|y - y_lane| / (w_lane / 2) + |psi - psi_road| / HEADING_REF, 1)   lane keeping

The paper's ``r_dist`` charges a car standing 2-5 m behind a stopped leader 0.5-1.5 per 0.1 s. With the paper's
flat ``-C0`` a full stop still out-earns a crash on the suite's 4 LVEB variants (and on 48 of the benchmark's 50
AV-variants), but a crash costs the same at any impact speed, so braking that only softens a crash earns nothing;
with the penalty scaled by the impact severity (``crash_penalty="severity"``, as low as 0.25 x C0), a gentle brake
that ends in a soft crash out-earned a full stop. The kit reward keeps the severity scaling and the ranking: the
headway term charges nothing at a standstill and every crash costs at least ``C_KIT * KIT_SEVERITY_FLOOR`` = 200.
Nothing in the paper's terms charged weaving across the lanes (the kit's ``r_lane`` does). Safety reward::

    R_safe  = R_task + W_AVOID * R_avoid    (lveb, opi, rpc)
    R_safe  = R_task + W_BRAKE * R_brake    (ij)
    R_safe  = R_task + W_AVOID * R_avoid + W_BRAKE * R_brake   (safety_reward="avoid+brake", beyond the paper)
    R_avoid = exp(-d / LAMBDA) * max(v - v_f, 0) * clip(delta_away / DELTA0, -1, 1)
    R_brake = exp(-d / LAMBDA) * 1 / (TTC + EPS) * clip(-a / A0, 0, 1)

All terms refer to the state in which the action was chosen. For ``R_avoid`` the obstacle is the leading
participant: the nearest one ahead whose box overlaps the AV's corridor (lateral offset below the half widths plus
0.5 m) within ``D_MAX``; ``d`` is the bumper gap, ``v_f`` its speed along the AV's heading; without one the term is
0. For ``R_brake`` it is the participant with the smallest swept-box TTC (the shared
:func:`drs_torchrl.geometry.swept_box_ttc`) if that TTC is below ``TTC_HORIZON``, else the term is 0. Signs: the
paper writes ``min(|delta| / delta0, 1)`` and ``min(|a| / a0, 1)``, which would also pay for steering *towards* an
obstacle or *accelerating* at it. Here ``delta_away`` is the steering angle signed positive away from the obstacle's
side (either side counts when it is dead ahead, ``|lat| < 0.25 m``), so steering towards it is penalised, and only
braking (``a < 0``) earns the braking reward. ``max(v - v_f, 0)`` is the closing speed, so the term vanishes once
the AV is no longer closing in.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.rewards import task_reward
    >>> r = task_reward(collided=np.array([False, True]), speed=np.array([10.0, 10.0]), v_des=10.0,
    ...                 front_gap=np.array([100.0, 100.0]), lon_accel=np.zeros(2), lat_accel=np.zeros(2))
    >>> r.tolist()
    [4.0, -100.0]
"""

from __future__ import annotations

import numpy as np

from drs_torchrl.envs._util import clip as _clip


__all__ = [
    "C0", "W_VEL", "W_DIST", "W_COMF", "D_MAX", "R_DIST_MAX", "A_LON_REF_ACC", "A_LON_REF_BRAKE", "A_LAT_REF",
    "SEVERITY_FLOOR", "V_IMPACT", "collision_severity", "W_AVOID", "W_BRAKE", "LAMBDA", "DELTA0", "A0", "EPS",
    "TTC_HORIZON", "SAFETY_KINDS", "task_terms", "task_reward", "avoid_reward", "brake_reward",
    "safety_reward", "REWARD_KINDS", "C_KIT", "KIT_SEVERITY_FLOOR", "T_HEADWAY", "W_LANE", "HEADING_REF",
]

#: collision penalty C0 (authors' value)
C0 = 100.0
#: impact-severity scaling of the collision penalty (beyond the paper; ``crash_penalty="severity"`` of the core):
#: a collision at impact speed v costs C0 * (SEVERITY_FLOOR + (1 - SEVERITY_FLOOR) * min(v / V_IMPACT, 1)); with the
#: flat C0 braking that only lowers the impact speed earns nothing, so a learner must find a complete avoidance by
#: chance before braking pays at all
SEVERITY_FLOOR, V_IMPACT = 0.25, 15.0
#: weights of the velocity, following-distance and comfort terms (authors' values)
W_VEL, W_DIST, W_COMF = 4.0, 3.0, 0.5
#: following-distance horizon (m) and the cap of the distance penalty (authors' values)
D_MAX, R_DIST_MAX = 50.0, 2.0
#: comfort references (m/s^2): nuPlan longitudinal (accelerating, braking) and lateral bounds
A_LON_REF_ACC, A_LON_REF_BRAKE, A_LAT_REF = 2.40, 4.05, 4.89
#: the task rewards: the kit's default (headway, lane keeping, a crash costs more than it avoids) and the paper's
REWARD_KINDS = ("kit", "paper")
#: the kit reward's collision penalty and the floor of its severity scaling: a crash at any impact speed costs at
#: least C_KIT * KIT_SEVERITY_FLOOR, more than the discounted reward a crash-free stop gives up
C_KIT, KIT_SEVERITY_FLOOR = 400.0, 0.5
#: the kit reward's time headway (s) below which following is charged, lane-keeping weight and heading reference (rad)
T_HEADWAY, W_LANE, HEADING_REF = 1.5, 1.0, 0.2
#: weights of the avoidance and braking terms in the safety reward. R_avoid is in m/s (closing speed) and reaches a few
#: units next to an obstacle; R_brake is in 1/s and an order of magnitude smaller at the same distance, hence its
#: larger weight (at d = 20 m, TTC = 3 s and full braking W_BRAKE * R_brake is about 0.4; at d = 5 m, TTC = 0.5 s
#: about 10, comparable to the task reward's velocity term of 4 per step).
W_AVOID, W_BRAKE = 1.0, 10.0
#: distance decay lambda (m), avoidance angle delta0 (rad, half the steering range), desired deceleration a0 (m/s^2)
LAMBDA, DELTA0, A0 = 10.0, 0.075, 4.0
#: epsilon of 1 / (TTC + eps) (s): caps the braking term at 10
EPS = 0.1
#: conflicts with a TTC above this (s) earn no avoidance / braking reward
TTC_HORIZON = 5.0
#: the safety reward's risk terms: the paper's avoidance or braking term, or both (beyond the paper)
SAFETY_KINDS = ("avoid", "brake", "avoid+brake")


def collision_severity(impact_speed, floor: float = SEVERITY_FLOOR) -> np.ndarray:
    """Share of the collision penalty a collision costs at a given impact speed (m/s, the norm of the relative
    velocity): ``floor + (1 - floor) * min(v / V_IMPACT, 1)`` (beyond the paper, see the module doc).

    Examples:
        >>> collision_severity(np.array([0.0, 7.5, 30.0])).round(3).tolist()
        [0.25, 0.625, 1.0]
    """
    v = np.maximum(np.asarray(impact_speed, dtype=np.float64), 0.0)
    return floor + (1.0 - floor) * np.minimum(v / V_IMPACT, 1.0)


def task_terms(speed, v_des, front_gap, lon_accel, lat_accel, *, kind: str = "paper", lane_offset=None,
               heading_dev=None) -> dict[str, np.ndarray]:
    """The named terms of the task reward without a collision, unweighted ``[A]``, see the module doc.

    ``kind="paper"``: ``"velocity"`` (``r_vel``), ``"distance"`` (``r_dist``), ``"comfort"`` (``r_comf``).
    ``kind="kit"``: ``"velocity"``, ``"distance"`` (the time-headway ``r_head``), ``"comfort"`` and ``"lane"``
    (``r_lane``, from ``lane_offset``, the offset from the nearest lane centre in half lane widths, and
    ``heading_dev``, the heading minus the road's, rad).

    Examples:
        >>> t = task_terms(np.array([5.0]), 10.0, np.array([10.0]), np.array([0.0]), np.array([0.0]))
        >>> {k: round(float(v[0]), 3) for k, v in t.items()}
        {'velocity': 0.5, 'distance': -0.08, 'comfort': -0.0}
        >>> t = task_terms(np.array([0.0, 10.0]), 10.0, np.array([3.0, 5.0]), np.zeros(2), np.zeros(2), kind="kit",
        ...                lane_offset=np.array([0.0, 0.5]), heading_dev=np.array([0.0, 0.05]))
        >>> {k: v.round(3).tolist() for k, v in t.items()}
        {'velocity': [0.0, 1.0], 'distance': [-0.0, -0.667], 'comfort': [-0.0, -0.0], 'lane': [-0.0, -0.75]}
    """
    if kind not in REWARD_KINDS:
        raise ValueError(f"unknown task reward kind {kind!r}; expected one of {REWARD_KINDS}")
    v = np.asarray(speed, dtype=np.float64)
    r_vel = _clip(1.0 - np.abs(v - v_des) / v_des, -1.0, 1.0)
    d = np.maximum(np.asarray(front_gap, dtype=np.float64), 1e-3)
    a_lon = np.asarray(lon_accel, dtype=np.float64)
    lon_ref = np.where(a_lon >= 0, A_LON_REF_ACC, A_LON_REF_BRAKE)
    r_comf = -np.minimum(0.5 * ((a_lon / lon_ref) ** 2 + (np.asarray(lat_accel) / A_LAT_REF) ** 2), 1.0)
    if kind == "paper":
        r_dist = np.where(d < D_MAX, -np.minimum(1.0 / d - 1.0 / D_MAX, R_DIST_MAX), 0.0)
        return {"velocity": r_vel, "distance": r_dist, "comfort": r_comf}
    if lane_offset is None or heading_dev is None:
        raise ValueError("the kit task reward needs lane_offset and heading_dev (the lane-keeping term)")
    headway = np.where(v > 1e-3, d / np.maximum(v, 1e-3), np.inf)  # d >= 1e-3 (or inf): no 0 / 0
    r_head = -_clip(1.0 - headway / T_HEADWAY, 0.0, 1.0)
    r_lane = -np.minimum(np.abs(np.asarray(lane_offset, dtype=np.float64))
                         + np.abs(np.asarray(heading_dev, dtype=np.float64)) / HEADING_REF, 1.0)
    return {"velocity": r_vel, "distance": r_head, "comfort": r_comf, "lane": r_lane}


def task_reward(collided, speed, v_des, front_gap, lon_accel, lat_accel, impact_speed=None, *, kind: str = "paper",
                lane_offset=None, heading_dev=None) -> np.ndarray:
    """Task reward ``[A]`` (see the module doc): a collision penalty on a collision, else the weighted terms of
    :func:`task_terms`. ``front_gap`` is the bumper gap to the participant ahead (m).

    ``kind="paper"``: ``-C0``, else ``W_VEL * velocity + W_DIST * distance + W_COMF * comfort``. ``kind="kit"``:
    ``-C_KIT``, else the same plus ``W_LANE * lane``. ``impact_speed`` (m/s per AV, ``inf`` for a full penalty,
    e.g. off-road): when given, a collision costs the penalty times :func:`collision_severity` (floor
    ``SEVERITY_FLOOR``, or ``KIT_SEVERITY_FLOOR`` for the kit reward) instead of the flat penalty.

    Examples:
        >>> r = task_reward(np.array([False, True]), np.array([10.0, 10.0]), 10.0, np.array([100.0, 100.0]),
        ...                 np.zeros(2), np.zeros(2), impact_speed=np.array([0.0, 0.0]), kind="kit",
        ...                 lane_offset=np.zeros(2), heading_dev=np.zeros(2))
        >>> r.tolist()
        [4.0, -200.0]
    """
    t = task_terms(speed, v_des, front_gap, lon_accel, lat_accel, kind=kind, lane_offset=lane_offset,
                   heading_dev=heading_dev)
    r = W_VEL * t["velocity"] + W_DIST * t["distance"] + W_COMF * t["comfort"]
    if kind == "kit":
        r = r + W_LANE * t["lane"]
    c, floor = (C0, SEVERITY_FLOOR) if kind == "paper" else (C_KIT, KIT_SEVERITY_FLOOR)
    penalty = c if impact_speed is None else c * collision_severity(impact_speed, floor)
    return np.where(np.asarray(collided, dtype=bool), -penalty, r).astype(np.float32)


def avoid_reward(gap, closing_speed, obstacle_lat, steer) -> np.ndarray:
    """Avoidance reward ``[A]``: ``exp(-d/LAMBDA) * max(v - v_f, 0) * clip(delta_away/DELTA0, -1, 1)``.

    Args:
        gap: bumper distance ``d`` to the leading obstacle (m); ``inf`` (no obstacle) or beyond ``D_MAX`` gives 0.
        closing_speed: ``v - v_f`` (m/s), the AV speed minus the obstacle's speed along the AV heading.
        obstacle_lat: the participant's lateral offset in the AV frame (m, left positive).
        steer: the steering angle the AV applied (rad, left positive).
    """
    lat = np.asarray(obstacle_lat, dtype=np.float64)
    steer = np.asarray(steer, dtype=np.float64)
    away = np.where(np.abs(lat) < 0.25, np.abs(steer), -np.sign(lat) * steer)
    gap = np.asarray(gap, dtype=np.float64)
    active = np.isfinite(gap) & (gap <= D_MAX)
    gap = np.where(active, gap, D_MAX)
    r = np.exp(-np.maximum(gap, 0.0) / LAMBDA) * np.maximum(closing_speed, 0.0) * _clip(away / DELTA0, -1.0, 1.0)
    return np.where(active, r, 0.0).astype(np.float32)


def brake_reward(gap, ttc, accel, a0: float = A0) -> np.ndarray:
    """Braking reward ``[A]``: ``exp(-d/LAMBDA) / (TTC + EPS) * clip(-a/a0, 0, 1)``; 0 without a conflict.

    ``a0`` (default ``A0`` = 4 m/s^2) is the deceleration at which the term saturates: with it below the hardest
    legal brake (5 m/s^2), every brake from ``a0`` on earns the same, and the comfort term then ranks the hardest
    below the gentler one.

    Examples:
        >>> [round(float(r), 3) for r in brake_reward([10.0, 10.0], [1.0, 1.0], [-4.0, -5.0])]
        [0.334, 0.334]
        >>> [round(float(r), 3) for r in brake_reward([10.0, 10.0], [1.0, 1.0], [-4.0, -5.0], a0=5.0)]
        [0.268, 0.334]
    """
    ttc = np.asarray(ttc, dtype=np.float64)
    active = np.isfinite(ttc) & (ttc <= TTC_HORIZON)
    ttc_safe = np.where(active, ttc, 1.0)
    gap = np.where(np.isfinite(gap), gap, D_MAX)
    if not a0 > 0:
        raise ValueError(f"the braking term's saturation deceleration must be > 0 m/s^2, got a0={a0!r}")
    r = np.exp(-np.maximum(gap, 0.0) / LAMBDA) / (ttc_safe + EPS) * _clip(-np.asarray(accel) / a0, 0.0, 1.0)
    return np.where(active, r, 0.0).astype(np.float32)


def safety_reward(task, kind: str, *, gap, closing_speed=None, obstacle_lat=None, steer=None, ttc=None,
                  accel=None, brake_gap=None, brake_a0: float = A0) -> np.ndarray:
    """Safety reward ``[A]`` = task reward + ``W_AVOID * R_avoid`` (kind ``"avoid"``), ``W_BRAKE * R_brake``
    (``"brake"``) or both (``"avoid+brake"``, beyond the paper: pays braking at the lead in LVEB).

    ``gap`` is the obstacle gap of the kind's own conflict; with ``"avoid+brake"`` it is the avoidance conflict's and
    ``brake_gap`` the braking conflict's (the smallest-TTC participant's). ``brake_a0``: :func:`brake_reward`'s
    ``a0``.
    """
    if kind not in SAFETY_KINDS:
        raise ValueError(f"unknown safety reward kind {kind!r}; expected one of {SAFETY_KINDS}")
    if kind == "avoid":
        extra = W_AVOID * avoid_reward(gap, closing_speed, obstacle_lat, steer)
    elif kind == "brake":
        extra = W_BRAKE * brake_reward(gap, ttc, accel, brake_a0)
    else:
        extra = (W_AVOID * avoid_reward(gap, closing_speed, obstacle_lat, steer)
                 + W_BRAKE * brake_reward(gap if brake_gap is None else brake_gap, ttc, accel, brake_a0))
    return (np.asarray(task, dtype=np.float32) + extra).astype(np.float32)
