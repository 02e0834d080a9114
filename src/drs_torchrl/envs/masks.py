"""The action mask: one function per constraint, combined by :func:`action_mask`.

Each constraint function takes a :class:`MaskState` (the live AVs' poses and the one-step bicycle prediction of
all 23 actions, computed once) and returns the legal actions ``[L, 23]`` under that constraint alone:

======  ==============================================================================================
``a``   off-road: the predicted box, its straightened box and that box ``ROAD_LOOKAHEAD`` m ahead stay on the
        drivable area (recovery rule for a box already off it)
``b``   no reversing: no braking at standstill, no accelerating beyond ``v_max``
``c``   no U-turns: heading within ``MAX_HEADING_DEV`` of the road (or turning back to it)
``d``   lane-change cool-down: ``LANE_CHANGE_COOLDOWN`` s after a lane change only straightening steering
``f``   lateral safety: no heading towards a vehicle beside (now or within ``LATERAL_HORIZON`` s)
======  ==============================================================================================

:data:`CONSTRAINT_FNS` maps the letters to the functions. :func:`action_mask` ANDs the enabled ones; where nothing
is left it falls back to (a) alone, then to the actions least off the road, turning most towards the road direction.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.envs.masks import CONSTRAINT_FNS, MaskState, action_mask
    >>> from drs_torchrl.envs.road import Road
    >>> from drs_torchrl.envs.world import World
    >>> road = Road(np.array([[50.0, 0.0, 0.0, 200.0, 6.4]]), lane_y=np.array([-1.6, 1.6]), lane_width=3.2)
    >>> ms = MaskState(pose=np.array([[20.0, -1.6, 0.0, 0.0]]), length=np.array([4.5]), width=np.array([1.8]),
    ...                lc_timer=np.array([1e9]), world=World.empty(), road=road, v_max=20.0, road_heading=0.0,
    ...                step_length=0.1)
    >>> sorted(CONSTRAINT_FNS)
    ['a', 'b', 'c', 'd', 'f']
    >>> m = action_mask(ms, np.array([0]), n_av=1, constraints=("a", "b"))
    >>> m.shape, bool(m[0, 0]), bool(CONSTRAINT_FNS["b"](ms)[0].all())  # at standstill braking is illegal under (b)
    ((1, 23), True, False)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from drs_torchrl.contract import N_ACTIONS, Kin, NodeKind
from drs_torchrl.envs._util import clip, wrap
from drs_torchrl.envs.actions import ACTION_TABLE, HOLD, WHEELBASE
from drs_torchrl.envs.road import Road
from drs_torchrl.envs.world import World

__all__ = [
    "LANE_CHANGE_COOLDOWN", "LATERAL_HORIZON", "LATERAL_MARGIN", "ROAD_LOOKAHEAD", "RECOVERY_STEPS", "MAX_HEADING_DEV",
    "TURN_RADIUS", "MaskState", "constraint_a", "constraint_b", "constraint_c", "constraint_d", "constraint_f",
    "CONSTRAINT_FNS", "action_mask", "side_occupancy", "nearest_legal",
]

#: lane-change cool-down (s) of constraint (d) (the authors' 5 s)
LANE_CHANGE_COOLDOWN = 5.0
#: constraint (f): a vehicle is "beside" when its centre is 0.25..1.5 lane widths to one side and its box overlaps
#: the AV's longitudinally (plus LATERAL_MARGIN m) now or within LATERAL_HORIZON s at the current speeds
LATERAL_HORIZON, LATERAL_MARGIN = 2.0, 2.0
#: constraint (a): the straightened predicted box must also fit the road this far (m) ahead along the road direction
ROAD_LOOKAHEAD = 2.5
#: constraint (a), recovery of a box with a corner off the road: steps an action is held for when judging its effect
RECOVERY_STEPS = 5
#: maximum heading deviation from the road direction (rad) of constraint (c)
MAX_HEADING_DEV = math.radians(30.0)
_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
_ACC, _STEER = ACTION_TABLE[:, 0].copy(), ACTION_TABLE[:, 1].copy()
_BETA = np.arctan(0.5 * np.tan(_STEER))
_COS_B, _SIN_B = np.cos(_BETA), np.sin(_BETA)
_YAW_GAIN = np.cos(_BETA) * np.tan(_STEER) / WHEELBASE
#: which actions brake / accelerate / steer ``[1, 23]`` (constraints (b), (d))
_BRAKES, _ACCELERATES, _STEERS = (_ACC < 0)[None], (_ACC > 0)[None], (_STEER != 0)[None]
#: turning radius of the box centre at full steering lock (m)
TURN_RADIUS = float(1.0 / _YAW_GAIN.max())


@dataclass
class MaskState:
    """The live AVs (``L`` rows) and what the constraints read; the one-step prediction of every action (the bicycle
    model of :func:`drs_torchrl.envs.actions.bicycle_step`, per-action constants precomputed) is derived once.

    Attributes:
        pose: ``[L, 4]`` box centre x, y, heading, speed. length, width, lc_timer: ``[L]``.
        world: the ground-truth world (constraint (f)); road: the drivable area (constraint (a)).
        v_max, road_heading, step_length: the scenario's speed cap (m/s), road direction (rad) and step (s).

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.envs.road import Road
        >>> from drs_torchrl.envs.world import World
        >>> road = Road(np.array([[50.0, 0.0, 0.0, 200.0, 6.4]]), lane_y=np.array([-1.6, 1.6]), lane_width=3.2)
        >>> ms = MaskState(np.array([[20.0, -1.6, 0.0, 10.0]]), np.array([4.5]), np.array([1.8]), np.array([1e9]),
        ...                World.empty(), road, v_max=20.0, road_heading=0.0, step_length=0.1)
        >>> ms.xn.shape, round(float(ms.xn[0, 0]), 3)  # one step at 10 m/s moves the box 1 m
        ((1, 23), 21.0)
    """

    pose: np.ndarray
    length: np.ndarray
    width: np.ndarray
    lc_timer: np.ndarray
    world: World
    road: Road
    v_max: float
    road_heading: float
    step_length: float

    def __post_init__(self) -> None:
        x, y, psi, v = (self.pose[:, i : i + 1] for i in range(4))
        self.x, self.y, self.psi, self.v = x, y, psi, v
        cp, sp = np.cos(psi), np.sin(psi)
        self.vdt = vdt = v * self.step_length
        self.xn = x + vdt * (cp * _COS_B - sp * _SIN_B)
        self.yn = y + vdt * (sp * _COS_B + cp * _SIN_B)
        self.pn = psi + vdt * _YAW_GAIN
        self.cp, self.sp = cp, sp
        #: signed heading deviation from the road direction now / after the step (left positive)
        self.dev_s0 = wrap(psi - self.road_heading)
        self.dev_s = wrap(self.pn - self.road_heading)
        self.dev_now = np.abs(self.dev_s0)
        self.dev_new = np.abs(self.dev_s)

    @cached_property
    def boxes(self) -> dict[str, np.ndarray]:
        """Constraint (a)'s boxes: corners ``px, py [L, 23, 4]`` of the predicted box, ``qx, qy`` of it straightened
        (turning back to the road direction at full lock), the look-ahead shift ``ax, ay`` and the corner offsets
        ``dl, dw [L, 1, 4]``."""
        c, sn = np.cos(self.pn)[..., None], np.sin(self.pn)[..., None]
        dl = _CORNERS[:, 0] * self.length[:, None, None]  # [L, 1, 4]
        dw = _CORNERS[:, 1] * self.width[:, None, None]
        px = self.xn[..., None] + dl * c - dw * sn  # [L, 23, 4]
        py = self.yn[..., None] + dl * sn + dw * c
        # turning back to the road direction at full lock shifts the box by R (1 - cos dev) sideways and R sin|dev|
        # forwards (R the turning radius at full lock), + one step of drift along the old heading per step of turning
        # lag, and 5 cm
        rh = self.road_heading
        dev = self.dev_s[..., None]
        asin = np.abs(np.sin(dev))
        side = (TURN_RADIUS * (1.0 - np.cos(dev)) + self.vdt[..., None] * asin + 0.05) * np.sign(dev)
        fwd = TURN_RADIUS * asin
        sx = fwd * math.cos(rh) - side * math.sin(rh)
        sy = fwd * math.sin(rh) + side * math.cos(rh)
        ax, ay = ROAD_LOOKAHEAD * math.cos(rh), ROAD_LOOKAHEAD * math.sin(rh)
        return {"px": px, "py": py, "qx": px + sx, "qy": py + sy, "ax": ax, "ay": ay, "dl": dl, "dw": dw}


def constraint_a(ms: MaskState) -> np.ndarray:
    """(a) off-road: the whole predicted box stays on the drivable area, and it can still straighten out (the
    straightened box fits, also ``ROAD_LOOKAHEAD`` m further along the road direction, where the drivable area may
    narrow, e.g. past a junction's crossing road), so no legal action leads into a departure no later action can
    avoid. Recovery: a box that already has a corner off the drivable area (only through the fallback of
    :func:`action_mask`) may only take actions that reduce its off-road extent (summed corner distances; also, by at
    most 2 cm, one whose extent is smaller after ``RECOVERY_STEPS`` steps of holding it: a turn back first swings the
    rear corner out a little), or, if none does, those that leave it least off."""
    b, road, dt = ms.boxes, ms.road, ms.step_length
    px, py, qx, qy, ax, ay, dl, dw = (b[k] for k in ("px", "py", "qx", "qy", "ax", "ay", "dl", "dw"))
    cc, cs = ms.cp, ms.sp  # cos, sin of the current headings
    dl0, dw0 = dl[:, 0], dw[:, 0]  # [L, 4]
    cx, cy = ms.x + dl0 * cc - dw0 * cs, ms.y + dl0 * cs + dw0 * cc  # the current box's corners
    # one on-road test of every predicted, straightened and look-ahead corner [L, A, 12] and the 4 current corners
    # (a corner on the road is exactly a corner 0 m off it, Road.off_road_distance)
    qxa, qya = np.concatenate([px, qx, qx + ax], -1), np.concatenate([py, qy, qy + ay], -1)
    n = len(cx)
    on = road.on_road(np.concatenate([qxa.reshape(n, -1), cx], -1), np.concatenate([qya.reshape(n, -1), cy], -1))
    ok_a = on[:, :-4].reshape(qxa.shape).all(-1)
    off_now = np.flatnonzero(~on[:, -4:].all(-1))
    if len(off_now):
        e0 = road.off_road_distance(cx[off_now], cy[off_now]).sum(-1)  # [k] the off-road extent now
        e1 = road.off_road_distance(px[off_now], py[off_now]).sum(-1)  # [k, 23]
        ex, ey, ep, ev = (a_[off_now] for a_ in (ms.xn, ms.yn, ms.pn, ms.v))
        for _ in range(RECOVERY_STEPS - 1):
            ev = clip(ev + _ACC * dt, 0.0, ms.v_max)
            ex, ey = ex + ev * dt * np.cos(ep + _BETA), ey + ev * dt * np.sin(ep + _BETA)
            ep = ep + ev * dt * _YAW_GAIN
        ce, se = np.cos(ep)[..., None], np.sin(ep)[..., None]
        dlk, dwk = dl[off_now], dw[off_now]
        ek = road.off_road_distance(ex[..., None] + dlk * ce - dwk * se, ey[..., None] + dlk * se + dwk * ce).sum(-1)
        back = (e1 < e0[:, None] - 1e-6) | ((ek < e0[:, None] - 1e-6) & (e1 <= e0[:, None] + 0.02))
        least = e1 <= e1.min(1, keepdims=True) + 1e-9
        ok_a[off_now] = np.where(back.any(1, keepdims=True), back, least)
    return ok_a


def constraint_b(ms: MaskState) -> np.ndarray:
    """(b) no reversing: no braking at standstill; no accelerating beyond ``v_max``."""
    v = ms.v
    return ~(_BRAKES & (v <= 1e-3)) & ~(_ACCELERATES & (v >= ms.v_max - 1e-6))


def constraint_c(ms: MaskState) -> np.ndarray:
    """(c) no U-turns: heading within ``MAX_HEADING_DEV`` of the road direction, or turning back towards it."""
    return (ms.dev_new <= MAX_HEADING_DEV) | (ms.dev_new < ms.dev_now - 1e-9)


def constraint_d(ms: MaskState) -> np.ndarray:
    """(d) lane-change cool-down: within ``LANE_CHANGE_COOLDOWN`` s of a lane change only straightening steering."""
    cool = (ms.lc_timer < LANE_CHANGE_COOLDOWN)[:, None]
    return ~(cool & _STEERS & (ms.dev_new > ms.dev_now + 1e-9))


def constraint_f(ms: MaskState) -> np.ndarray:
    """(f) lateral safety: no heading towards a vehicle beside (now or soon, :func:`side_occupancy`) unless turning
    away from it (beyond the paper)."""
    side = side_occupancy(ms.world, len(ms.pose), ms.road_heading, ms.road.lane_width)  # [L, 2] (right, left)
    dev_s, dev_s0 = ms.dev_s, ms.dev_s0  # signed, left positive
    right = (-dev_s > 1e-9) & (-dev_s >= -dev_s0 - 1e-9)
    left = (dev_s > 1e-9) & (dev_s >= dev_s0 - 1e-9)
    return ~((side[:, 0:1] & right) | (side[:, 1:2] & left))


#: constraint letter -> function ``(MaskState) -> legal [L, 23]``
CONSTRAINT_FNS = {"a": constraint_a, "b": constraint_b, "c": constraint_c, "d": constraint_d, "f": constraint_f}


def action_mask(ms: MaskState, live: np.ndarray, n_av: int, constraints) -> np.ndarray:
    """The action mask ``[n_av, 23]``: the AND of the enabled constraints for the live AVs (rows ``live``), only
    :data:`~drs_torchrl.envs.actions.HOLD` for the others.

    Where nothing satisfies the constraints: keep (a) if it alone allows something (the road before the other
    constraints), else the actions whose predicted box, then straightened and look-ahead boxes, are least off the
    road; among those, the ones that turn most towards the road direction.
    """
    mask = np.zeros((n_av, N_ACTIONS), dtype=bool)
    mask[:, HOLD] = True
    if not len(live):
        return mask
    ok = np.ones((len(live), N_ACTIONS), dtype=bool)
    parts = {}
    for c in constraints:
        parts[c] = CONSTRAINT_FNS[c](ms)
        ok &= parts[c]
    stuck = ~ok.any(1)
    if stuck.any():
        rows = np.flatnonzero(stuck)
        cand = np.ones((len(rows), N_ACTIONS), dtype=bool)
        if "a" in parts:
            cand = parts["a"][rows].copy()
            empty = np.flatnonzero(~cand.any(1))
            if len(empty):
                b, road = ms.boxes, ms.road
                r_ = rows[empty]
                e_box = road.off_road_distance(b["px"][r_], b["py"][r_]).sum(-1)
                e_ahead = road.off_road_distance(np.concatenate([b["qx"][r_], b["qx"][r_] + b["ax"]], -1),
                                                 np.concatenate([b["qy"][r_], b["qy"][r_] + b["ay"]], -1)).sum(-1)
                least = e_box <= e_box.min(1, keepdims=True) + 1e-9
                e_ahead = np.where(least, e_ahead, np.inf)
                cand[empty] = e_ahead <= e_ahead.min(1, keepdims=True) + 1e-9
        d = np.where(cand, ms.dev_new[rows], np.inf)
        ok[rows] = cand & (d <= d.min(1, keepdims=True) + 1e-9)
    mask[live] = ok
    return mask


def side_occupancy(world: World, n_rows: int, road_heading: float, lane_width: float) -> np.ndarray:
    """Constraint (f): whether a vehicle is beside each of the first ``n_rows`` live AVs (or will be within
    ``LATERAL_HORIZON`` s), per side ``[n_rows, 2]`` (right, left), in the road frame, from the ground truth."""
    w, na = world.w, world.n_live
    out = np.zeros((n_rows, 2), dtype=bool)
    if not na or len(w) < 2:
        return out
    rh = road_heading
    cr, sr = math.cos(rh), math.sin(rh)
    x, y, ln = w[:, Kin.X], w[:, Kin.Y], w[:, Kin.LENGTH]
    dx, dy = x[None, :] - x[:na, None], y[None, :] - y[:na, None]
    lon, lat = dx * cr + dy * sr, -dx * sr + dy * cr
    vlon = w[:, Kin.SPEED] * np.cos(w[:, Kin.HEADING] - rh)
    end = lon + (vlon[None, :] - vlon[:na, None]) * LATERAL_HORIZON
    closest = np.where(np.sign(lon) != np.sign(end), 0.0, np.minimum(np.abs(lon), np.abs(end)))
    alat = np.abs(lat)
    lw = lane_width
    beside = ((closest < 0.5 * (ln[:na, None] + ln[None, :]) + LATERAL_MARGIN) & (alat >= 0.25 * lw) & (alat < 1.5 * lw)
              & (w[:, Kin.KIND] != NodeKind.PED)[None, :])
    beside[np.arange(na), np.arange(na)] = False
    out[:, 0] = (beside & (lat < 0)).any(1)
    out[:, 1] = (beside & (lat > 0)).any(1)
    return out


def nearest_legal(actions: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per AV, ``actions[i]`` if legal under ``mask[i]``, else the legal action nearest in (accel / A_MAX, steer /
    DELTA_MAX) (ties: the lower index). Rows without any legal action (finished AVs) keep their action."""
    legal = mask[np.arange(len(actions)), actions]
    if legal.all():
        return actions
    d = np.abs(_ACC[None, :] - _ACC[actions][:, None]) / np.abs(_ACC).max() + np.abs(
        _STEER[None, :] - _STEER[actions][:, None]) / np.abs(_STEER).max()
    d = np.where(mask, d, np.inf)
    return np.where(legal | ~mask.any(1), actions, d.argmin(1))
