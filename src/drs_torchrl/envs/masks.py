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
    "CONSTRAINT_FNS", "action_mask", "held_actions_legal", "side_occupancy", "nearest_legal",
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
#: the per-action constants of the one-step prediction (acceleration, steering, cos / sin of the slip angle, yaw
#: gain, slip angle), one row each ``[6, 23]``
_PER_ACTION_ARRAY = np.stack([_ACC, _STEER, _COS_B, _SIN_B, _YAW_GAIN, _BETA])
_PER_ACTION = tuple(_PER_ACTION_ARRAY)
#: turning radius of the box centre at full steering lock (m)
TURN_RADIUS = float(1.0 / _YAW_GAIN.max())


#: the action-independent cached properties of a MaskState (MaskState.with_actions keeps them)
_STATE_CACHES = ("side", "corners_now", "off_extent")


@dataclass
class MaskState:
    """The live AVs (``L`` rows) and what the constraints read; the one-step prediction of every action (the bicycle
    model of :func:`drs_torchrl.envs.actions.bicycle_step`, per-action constants precomputed) is derived once.

    Attributes:
        pose: ``[L, 4]`` box centre x, y, heading, speed. length, width, lc_timer: ``[L]``.
        world: the ground-truth world (constraint (f)); road: the drivable area (constraint (a)).
        v_max, road_heading, step_length: the scenario's speed cap (m/s), road direction (rad) and step (s).
        actions: ``None`` (default): the prediction of all 23 actions, the constraints return ``[L, 23]``; or one
            action per row ``[L]``: the prediction of that action alone, the constraints return ``[L, 1]`` (what
            :func:`held_actions_legal` checks; the recovery rule of (a) then only compares the given actions).

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.envs.road import Road
        >>> from drs_torchrl.envs.world import World
        >>> road = Road(np.array([[50.0, 0.0, 0.0, 200.0, 6.4]]), lane_y=np.array([-1.6, 1.6]), lane_width=3.2)
        >>> ms = MaskState(np.array([[20.0, -1.6, 0.0, 10.0]]), np.array([4.5]), np.array([1.8]), np.array([1e9]),
        ...                World.empty(), road, v_max=20.0, road_heading=0.0, step_length=0.1)
        >>> ms.xn.shape, round(float(ms.xn[0, 0]), 3)  # one step at 10 m/s moves the box 1 m
        ((1, 23), 21.0)
        >>> one = MaskState(ms.pose, ms.length, ms.width, ms.lc_timer, ms.world, road, 20.0, 0.0, 0.1,
        ...                 actions=np.array([3]))
        >>> one.xn.shape, bool(one.xn[0, 0] == ms.xn[0, 3])  # the same prediction, of action 3 alone
        ((1, 1), True)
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
    actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = self.pose
        self.x, self.y, self.psi, self.v = x, y, psi, v = p[:, 0:1], p[:, 1:2], p[:, 2:3], p[:, 3:4]
        if self.actions is None:  # every action: the per-action constants broadcast against the rows
            self.acc, self.steer, cb, sb, gain, self.beta = _PER_ACTION
        else:  # one action per row
            self.acc, self.steer, cb, sb, gain, self.beta = _PER_ACTION_ARRAY[:, np.asarray(self.actions)[:, None]]
        self.yaw_gain = gain
        self.cp, self.sp = cp, sp = np.cos(psi), np.sin(psi)
        self.vdt = vdt = v * self.step_length
        self.xn = x + vdt * (cp * cb - sp * sb)
        self.yn = y + vdt * (sp * cb + cp * sb)
        self.pn = psi + vdt * gain
        #: signed heading deviation from the road direction now / after the step (left positive)
        self.dev_s0 = wrap(psi - self.road_heading)
        self.dev_s = wrap(self.pn - self.road_heading)
        self.dev_now = np.abs(self.dev_s0)
        self.dev_new = np.abs(self.dev_s)

    def with_actions(self, actions: np.ndarray | None = None) -> "MaskState":
        """The same state with another action set (``None``: all 23 actions), keeping the action-independent parts
        already computed here (:attr:`side`, :attr:`corners_now`, :attr:`off_extent`).

        Examples:
            >>> import numpy as np
            >>> from drs_torchrl.envs.road import Road
            >>> from drs_torchrl.envs.world import World
            >>> road = Road(np.array([[50.0, 0.0, 0.0, 200.0, 6.4]]), lane_y=np.array([-1.6, 1.6]), lane_width=3.2)
            >>> held = MaskState(np.array([[20.0, -1.6, 0.0, 10.0]]), np.array([4.5]), np.array([1.8]),
            ...                  np.array([1e9]), World.empty(), road, 20.0, 0.0, 0.1, actions=np.array([0]))
            >>> extent = held.off_extent
            >>> full = held.with_actions()
            >>> full.xn.shape, full.off_extent is extent
            ((1, 23), True)
        """
        other = MaskState(self.pose, self.length, self.width, self.lc_timer, self.world, self.road, self.v_max,
                          self.road_heading, self.step_length, actions)
        for k in _STATE_CACHES:
            if k in self.__dict__:
                other.__dict__[k] = self.__dict__[k]
        return other

    @cached_property
    def side(self) -> np.ndarray:
        """Constraint (f)'s :func:`side_occupancy` of the rows ``[L, 2]`` (right, left); action-independent."""
        return side_occupancy(self.world, len(self.pose), self.road_heading, self.road.lane_width)

    @cached_property
    def corners_now(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners ``x, y [L, 4]`` of the current boxes; action-independent."""
        dl0, dw0 = _CORNERS[:, 0] * self.length[:, None], _CORNERS[:, 1] * self.width[:, None]  # [L, 4]
        cc, cs = self.cp, self.sp
        return self.x + dl0 * cc - dw0 * cs, self.y + dl0 * cs + dw0 * cc

    @cached_property
    def off_extent(self) -> np.ndarray:
        """Constraint (a)'s off-road extent of the current boxes ``[L]`` (summed corner distances to the drivable
        area; 0 when the whole box is on it); action-independent."""
        return self.road.off_road_distance(*self.corners_now).sum(-1)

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


def _road_points(ms: MaskState) -> tuple[np.ndarray, np.ndarray]:
    """The points constraint (a) keeps on the drivable area ``[L, A, 12]`` (x, y): the corners of the predicted box,
    of the straightened box and of that box ``ROAD_LOOKAHEAD`` m ahead."""
    b = ms.boxes
    qx, qy = b["qx"], b["qy"]
    return np.concatenate([b["px"], qx, qx + b["ax"]], -1), np.concatenate([b["py"], qy, qy + b["ay"]], -1)


def constraint_a(ms: MaskState) -> np.ndarray:
    """(a) off-road: the whole predicted box stays on the drivable area, and it can still straighten out (the
    straightened box fits, also ``ROAD_LOOKAHEAD`` m further along the road direction, where the drivable area may
    narrow, e.g. past a junction's crossing road), so no legal action leads into a departure no later action can
    avoid. Recovery: a box that already has a corner off the drivable area (only through the fallback of
    :func:`action_mask`) may only take actions that reduce its off-road extent (summed corner distances; also, by at
    most 2 cm, one whose extent is smaller after ``RECOVERY_STEPS`` steps of holding it: a turn back first swings the
    rear corner out a little), or, if none does, those that leave it least off."""
    b, road, dt = ms.boxes, ms.road, ms.step_length
    px, py, dl, dw = b["px"], b["py"], b["dl"], b["dw"]
    ok_a = road.on_road(*_road_points(ms)).all(-1)
    e0 = ms.off_extent
    off_now = np.flatnonzero(e0 > 0.0)
    if len(off_now):
        e1 = road.off_road_distance(px[off_now], py[off_now]).sum(-1)  # [k, 23]
        ex, ey, ep, ev = (a_[off_now] for a_ in (ms.xn, ms.yn, ms.pn, ms.v))
        acc, beta, gain = ms.acc, ms.beta, ms.yaw_gain
        if ms.actions is not None:
            acc, beta, gain = acc[off_now], beta[off_now], gain[off_now]
        for _ in range(RECOVERY_STEPS - 1):
            ev = clip(ev + acc * dt, 0.0, ms.v_max)
            ex, ey = ex + ev * dt * np.cos(ep + beta), ey + ev * dt * np.sin(ep + beta)
            ep = ep + ev * dt * gain
        ce, se = np.cos(ep)[..., None], np.sin(ep)[..., None]
        dlk, dwk = dl[off_now], dw[off_now]
        ek = road.off_road_distance(ex[..., None] + dlk * ce - dwk * se, ey[..., None] + dlk * se + dwk * ce).sum(-1)
        back = (e1 < e0[off_now, None] - 1e-6) | ((ek < e0[off_now, None] - 1e-6) & (e1 <= e0[off_now, None] + 0.02))
        least = e1 <= e1.min(1, keepdims=True) + 1e-9
        ok_a[off_now] = np.where(back.any(1, keepdims=True), back, least)
    return ok_a


def constraint_b(ms: MaskState) -> np.ndarray:
    """(b) no reversing: no braking at standstill; no accelerating beyond ``v_max``."""
    v, acc = ms.v, ms.acc
    return ~((acc < 0) & (v <= 1e-3)) & ~((acc > 0) & (v >= ms.v_max - 1e-6))


def constraint_c(ms: MaskState) -> np.ndarray:
    """(c) no U-turns: heading within ``MAX_HEADING_DEV`` of the road direction, or turning back towards it."""
    return (ms.dev_new <= MAX_HEADING_DEV) | (ms.dev_new < ms.dev_now - 1e-9)


def constraint_d(ms: MaskState) -> np.ndarray:
    """(d) lane-change cool-down: within ``LANE_CHANGE_COOLDOWN`` s of a lane change only straightening steering."""
    cool = (ms.lc_timer < LANE_CHANGE_COOLDOWN)[:, None]
    return ~(cool & (ms.steer != 0) & (ms.dev_new > ms.dev_now + 1e-9))


def constraint_f(ms: MaskState) -> np.ndarray:
    """(f) lateral safety: no heading towards a vehicle beside (now or soon, :func:`side_occupancy`) unless turning
    away from it (beyond the paper). The side occupancy is only computed when some action heads towards a side."""
    dev_s, dev_s0 = ms.dev_s, ms.dev_s0  # signed, left positive
    right = (-dev_s > 1e-9) & (-dev_s >= -dev_s0 - 1e-9)
    left = (dev_s > 1e-9) & (dev_s >= dev_s0 - 1e-9)
    if not (right.any() or left.any()):
        return np.ones(dev_s.shape, dtype=bool)
    side = ms.side  # [L, 2] (right, left)
    return ~((side[:, 0:1] & right) | (side[:, 1:2] & left))


#: the order in which held_actions_legal checks the constraints (cheapest first)
_HELD_ORDER = ("b", "c", "d", "a", "f")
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


def held_actions_legal(ms: MaskState, live: np.ndarray, actions: np.ndarray, n_av: int, constraints) -> bool:
    """Whether every AV's ``actions[i]`` is legal under :func:`action_mask`, decided from those actions alone where
    that is exact; ``False`` means "build the full mask" (the action may still be legal there).

    ``ms`` is the :class:`MaskState` of the live AVs with ``actions=actions[live]``. ``True`` is returned only when
    each finished AV holds :data:`~drs_torchrl.envs.actions.HOLD` and each live AV's action passes every enabled
    constraint with its box on the road now: such a row is not stuck, so :func:`action_mask` keeps the action legal.
    A box already off the road (the recovery rule of (a) compares all actions) or an action failing a constraint (the
    fallback of :func:`action_mask` reads the whole row) gives ``False``. This is what the action repeat checks at
    every sub-step (:func:`~drs_torchrl.envs.stepping.repeat_action`) instead of building the whole mask.

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.envs.road import Road
        >>> from drs_torchrl.envs.world import World
        >>> road = Road(np.array([[50.0, 0.0, 0.0, 200.0, 6.4]]), lane_y=np.array([-1.6, 1.6]), lane_width=3.2)
        >>> def held(a):
        ...     ms = MaskState(np.array([[20.0, -1.6, 0.0, 0.0]]), np.array([4.5]), np.array([1.8]),
        ...                    np.array([1e9]), World.empty(), road, 20.0, 0.0, 0.1, actions=np.array([a]))
        ...     return held_actions_legal(ms, np.array([0]), np.array([a]), 1, ("a", "b", "c", "d", "f"))
        >>> held(1), held(6)  # at standstill accelerating is legal, braking is not (b)
        (True, False)
    """
    if len(live) < n_av:
        dead = np.ones(n_av, dtype=bool)
        dead[live] = False
        if (actions[dead] != HOLD).any():
            return False
        if not len(live):
            return True
    # the cheap constraints first: an illegal action fails early
    for c in [c for c in _HELD_ORDER if c in constraints] + [c for c in constraints if c not in _HELD_ORDER]:
        if c == "a":
            # (a) and the current box on the road in one test (a corner on the road is exactly a corner 0 m off,
            # Road.off_road_distance; so True here implies off_extent == 0: no recovery rule applies)
            px, py = _road_points(ms)
            cx, cy = ms.corners_now
            if not ms.road.on_road(np.concatenate([px, cx[:, None]], -1), np.concatenate([py, cy[:, None]], -1)).all():
                return False
        elif not CONSTRAINT_FNS[c](ms).all():
            return False
    return True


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
