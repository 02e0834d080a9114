"""The action mask: one function per constraint, combined by :func:`action_mask`.

Each constraint function takes a :class:`MaskState` (the live AVs' poses and the one-step bicycle prediction of
all 23 actions, computed once) and returns the legal actions ``[L, 23]`` under that constraint alone:

======  ==============================================================================================
``a``   off-road: the predicted box and the backup manoeuvre from it (straighten at full lock, then stop) stay
        on the drivable area (recovery rule for a box already off it)
``b``   no reversing: no braking at standstill, no accelerating beyond ``v_max``
``c``   no U-turns: heading within ``MAX_HEADING_DEV`` of the road (or turning back to it)
``d``   lane-change cool-down: ``LANE_CHANGE_COOLDOWN`` s after a lane change only straightening steering
``f``   lateral safety: no heading towards a vehicle beside (now or within ``LATERAL_HORIZON`` s), and lateral
        bands (box + the backup's sideways travel) that never close towards an AV beside
======  ==============================================================================================

:data:`CONSTRAINT_FNS` maps the letters to the functions. :func:`action_mask` ANDs the enabled ones. The backup
manoeuvre's first action (:func:`backup_action`) is legal under all of them in every state they allowed, so the AND is
never empty there; from another state (a placement, a vehicle pushed by SUMO) it falls back to (a) and (f), then (a)
alone, then to the actions least off the road, turning most towards the road direction.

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
    "TURN_RADIUS", "BACKUP_SPACING", "LATERAL_CLEARANCE", "MaskState", "constraint_a", "constraint_b", "constraint_c",
    "constraint_d", "constraint_f", "CONSTRAINT_FNS", "action_mask", "backup_action", "backup_drift", "backup_fits",
    "lateral_limits", "side_occupancy", "stop_distance", "nearest_legal",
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
#: constraint (a): spacing (m of arc) of the samples of the backup manoeuvre's straightening arc
BACKUP_SPACING = 1.5
#: constraint (f): clearance (m) kept to a vehicle that does not follow the mask (background vehicles)
LATERAL_CLEARANCE = 0.1
_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
_ACC, _STEER = ACTION_TABLE[:, 0].copy(), ACTION_TABLE[:, 1].copy()
_BETA = np.arctan(0.5 * np.tan(_STEER))
_COS_B, _SIN_B = np.cos(_BETA), np.sin(_BETA)
_YAW_GAIN = np.cos(_BETA) * np.tan(_STEER) / WHEELBASE
#: which actions brake / accelerate / steer ``[1, 23]`` (constraints (b), (d))
_BRAKES, _ACCELERATES, _STEERS = (_ACC < 0)[None], (_ACC > 0)[None], (_STEER != 0)[None]
#: turning radius of the box centre at full steering lock (m)
TURN_RADIUS = float(1.0 / _YAW_GAIN.max())
#: the smallest non-zero yaw gain (rad per m travelled) of the steering levels
_MIN_YAW_GAIN = float(np.abs(_YAW_GAIN[_YAW_GAIN != 0]).min())
_A_BRAKE = float(-_ACC.min())
#: the hardest brake (the backup manoeuvre's stop)
_HARD_BRAKE = int(np.argmin(_ACC))


def stop_distance(v, step_length: float):
    """Distance (m) to a stop from speed ``v`` braking at the hardest level in steps of ``step_length`` s, as the
    bicycle model moves (each step with the speed of its start, the last one clipped at 0): ``dt (n v - a dt n (n - 1)
    / 2)`` with ``n = ceil(v / (a dt))`` steps. One braking step shortens it by exactly the step's travel, so a stop
    that fits still fits after braking."""
    adt = _A_BRAKE * step_length
    n = np.ceil(np.asarray(v, dtype=np.float64) / adt - 1e-9)
    return np.maximum(step_length * (n * v - adt * n * (n - 1.0) / 2.0), 0.0)


def backup_drift(dev, v, step_length: float):
    """Lateral travel (m, towards the side ``dev`` points to) of the backup manoeuvre from heading deviation ``dev``
    (rad) at speed ``v``: straighten at full lock (``TURN_RADIUS (1 - cos dev)``, plus one step of drift for the
    turning lag of the discrete steps), then brake at the hardest level to a stop with the residual deviation the
    discrete steering levels cannot remove (``< v dt`` times the smallest yaw gain). It bounds the backup's real
    drift and does not grow along it (each backup step travels sideways no more than the bound falls), which is
    what makes the masks' guarantees hold step after step (:func:`backup_action`)."""
    a = np.abs(np.sin(dev))
    vdt = v * step_length
    stop = stop_distance(v, step_length)
    return TURN_RADIUS * (1.0 - np.cos(dev)) + vdt * a + stop * np.minimum(a, np.sin(vdt * _MIN_YAW_GAIN))


def _half_extent(dev, length, width):
    """Lateral half-extent (m) of a box at heading deviation ``dev`` from the road direction."""
    return 0.5 * length * np.abs(np.sin(dev)) + 0.5 * width * np.cos(dev)


@dataclass
class MaskState:
    """The live AVs (``L`` rows) and what the constraints read; the one-step prediction of every action (the bicycle
    model of :func:`drs_torchrl.envs.actions.bicycle_step`, per-action constants precomputed) is derived once.

    Attributes:
        pose: ``[L, 4]`` box centre x, y, heading, speed. length, width, lc_timer: ``[L]``.
        world: the ground-truth world (constraint (f)); road: the drivable area (constraint (a)).
        v_max, road_heading, step_length: the scenario's speed cap (m/s), road direction (rad) and step (s).
        goal_s: where the AVs arrive (m along the road direction; they leave there, so the backup manoeuvre's stop
            need not fit past it).
        group: ``[M]`` the world of each row of ``world.w`` when the rows of several worlds are stacked (one call for
            the worlds of a :class:`~drs_torchrl.envs.worlds.TiledSimulation`: every world's live AVs first, in
            order, then the other participants); constraint (f) pairs only rows of one world. ``None``: one world.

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
    goal_s: float = math.inf
    group: np.ndarray | None = None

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
        rc, rs = math.cos(self.road_heading), math.sin(self.road_heading)
        self.frame = rc, rs
        #: the predicted speed of every action (the pose prediction moves with the speed of the start of the step)
        self.vn = clip(v + _ACC * self.step_length, 0.0, self.v_max)

    @cached_property
    def beside(self) -> tuple[np.ndarray, np.ndarray]:
        """Constraint (f): which participants are beside each live AV ``[n_live, M]`` and their lateral offsets
        (:func:`_beside`), from the ground truth."""
        w, na = self.world.w, self.world.n_live
        if not na or len(w) < 2:
            return np.zeros((na, len(w)), dtype=bool), np.zeros((na, len(w)))
        return _beside(w, na, self.road_heading, self.road.lane_width, self.group)

    @cached_property
    def backups(self) -> tuple[np.ndarray, np.ndarray]:
        """Constraint (a)'s backup manoeuvres from the state each action leads to, ``(straighten, brake_now)``
        ``[L, 23]``: whether straightening at full lock then stopping fits the road (or the AV is stopped), and
        whether braking straight ahead at once does (:func:`backup_fits`)."""
        return _backup_paths(self)

    @cached_property
    def bands(self) -> dict[str, np.ndarray]:
        """Constraint (f)'s lateral bands (road frame, left positive): ``lo0, hi0 [L, 1]`` the extent of the current
        box and of the backup manoeuvre from it; ``lo, hi [L, 23]`` the same after each action, joined with the
        current box (the step sweeps from one to the other)."""
        rc, rs = self.frame
        dt, ln, wd = self.step_length, self.length[:, None], self.width[:, None]
        u0 = -self.x * rs + self.y * rc
        e0 = _half_extent(self.dev_s0, ln, wd)
        t0 = backup_drift(self.dev_s0, self.v, dt)
        lo0 = u0 - e0 - np.where(self.dev_s0 < 0, t0, 0.0)
        hi0 = u0 + e0 + np.where(self.dev_s0 > 0, t0, 0.0)
        un = -self.xn * rs + self.yn * rc
        en = _half_extent(self.dev_s, ln, wd)
        tn = backup_drift(self.dev_s, self.vn, dt)
        lo = np.minimum(u0 - e0, un - en - np.where(self.dev_s < 0, tn, 0.0))
        hi = np.maximum(u0 + e0, un + en + np.where(self.dev_s > 0, tn, 0.0))
        return {"lo0": lo0, "hi0": hi0, "lo": lo, "hi": hi}

    @cached_property
    def boxes(self) -> dict[str, np.ndarray]:
        """Constraint (a)'s boxes: corners ``px, py [L, 23, 4]`` of the predicted box and the corner offsets
        ``dl, dw [L, 1, 4]``."""
        c, sn = np.cos(self.pn)[..., None], np.sin(self.pn)[..., None]
        dl = _CORNERS[:, 0] * self.length[:, None, None]  # [L, 1, 4]
        dw = _CORNERS[:, 1] * self.width[:, None, None]
        px = self.xn[..., None] + dl * c - dw * sn  # [L, 23, 4]
        py = self.yn[..., None] + dl * sn + dw * c
        return {"px": px, "py": py, "dl": dl, "dw": dw}

    def straightened(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Corners ``[k, 23, 8]`` of the predicted boxes of AV rows ``rows`` straightened (turning back to the road
        direction at full lock shifts a box by ``R (1 - cos dev)`` sideways and ``R sin|dev|`` forwards, + one step
        of drift for the turning lag, and 5 cm) and of those ``ROAD_LOOKAHEAD`` m further along the road (the
        fallback's ranking)."""
        rh = self.road_heading
        dev = self.dev_s[rows][..., None]
        asin = np.abs(np.sin(dev))
        side = (TURN_RADIUS * (1.0 - np.cos(dev)) + self.vdt[rows][..., None] * asin + 0.05) * np.sign(dev)
        fwd = TURN_RADIUS * asin
        qx = self.boxes["px"][rows] + fwd * math.cos(rh) - side * math.sin(rh)
        qy = self.boxes["py"][rows] + fwd * math.sin(rh) + side * math.cos(rh)
        ax, ay = ROAD_LOOKAHEAD * math.cos(rh), ROAD_LOOKAHEAD * math.sin(rh)
        return np.concatenate([qx, qx + ax], -1), np.concatenate([qy, qy + ay], -1)


def backup_fits(ms: MaskState) -> np.ndarray:
    """``[L, 23]``: whether a backup manoeuvre from the state each action leads to stays on the drivable area (either
    of :attr:`MaskState.backups`)."""
    straighten, brake_now = ms.backups
    return straighten | brake_now


def _backup_paths(ms: MaskState) -> tuple[np.ndarray, np.ndarray]:
    """``(straighten, brake_now)`` ``[L, 23]``: whether the backup manoeuvre from the state each action leads to stays
    on the drivable area: straighten at full lock (its arc sampled every :data:`BACKUP_SPACING` m, the samples anchored at the arc's end so
    that the next step's arc is sampled at the same places), then brake at the hardest level to a stop (``v^2 / 2a``
    further, at least ``ROAD_LOOKAHEAD`` m, not past ``goal_s``: the AV arrives there). A state stopped after the
    action needs no manoeuvre; at low speed braking straight ahead at once is the other backup. The boxes are tested
    as their road-frame bounding boxes on :meth:`~drs_torchrl.envs.road.Road.box_fits`."""
    rc, rs = ms.frame
    dt, R = ms.step_length, TURN_RADIUS
    ln, wd = ms.length[:, None, None], ms.width[:, None, None]
    d, v = ms.dev_s, ms.vn  # [L, 23]
    sn = ms.xn * rc + ms.yn * rs
    un = -ms.xn * rs + ms.yn * rc
    sg, ad = np.sign(d), np.abs(d)
    drift = backup_drift(d, v, dt)
    s_f, u_f = sn + R * np.sin(ad), un + sg * drift
    # the arc: remaining turn phi = k * dphi (k = 0 is the straightened box), up to the predicted heading
    dphi = BACKUP_SPACING / R
    k = np.arange(int(math.ceil(float(ad.max(initial=0.0)) / dphi)) + 1)
    phi = np.minimum(k * dphi, ad[..., None])  # [L, 23, K]
    cs, ss = np.cos(phi), np.sin(phi)
    ps = s_f[..., None] - R * ss
    pu = u_f[..., None] - sg[..., None] * R * (1.0 - cs)
    hs, hu = 0.5 * (ln * cs + wd * ss), 0.5 * (ln * ss + wd * cs)
    # the stop, straight along the road from the arc's end
    stop = stop_distance(v, dt)
    s_end = np.minimum(s_f + np.maximum(stop, ROAD_LOOKAHEAD), np.maximum(ms.goal_s, s_f))
    res = np.minimum(ad, v * dt * _MIN_YAW_GAIN)  # residual heading while braking
    hu_stop = 0.5 * (ms.length[:, None] * np.sin(res) + ms.width[:, None])
    # braking straight ahead at once (the low-speed backup): the box swept along the predicted heading
    far_s, far_u = sn + stop * np.cos(d), un + stop * np.sin(d)
    h0s, h0u = 0.5 * (ln[..., 0] * np.cos(ad) + wd[..., 0] * np.sin(ad)), _half_extent(d, ln[..., 0], wd[..., 0])
    K = phi.shape[-1]
    q = np.empty((4,) + phi.shape[:-1] + (K + 2,))  # (s_lo, s_hi, u_lo, u_hi) of every sampled box
    q[0, ..., :K], q[1, ..., :K], q[2, ..., :K], q[3, ..., :K] = ps - hs, ps + hs, pu - hu, pu + hu
    half_l = 0.5 * ms.length[:, None]
    q[0, ..., K], q[1, ..., K] = s_f - half_l, s_end + half_l
    q[2, ..., K], q[3, ..., K] = u_f - hu_stop, u_f + hu_stop
    q[0, ..., K + 1], q[1, ..., K + 1] = np.minimum(sn, far_s) - h0s, np.maximum(sn, far_s) + h0s
    q[2, ..., K + 1], q[3, ..., K + 1] = np.minimum(un, far_u) - h0u, np.maximum(un, far_u) + h0u
    fits = ms.road.box_fits(*q, ms.road_heading)
    straighten = fits[..., :-1].all(-1)
    brake_now = fits[..., -1]
    return (v <= 1e-3) | straighten, brake_now


def backup_action(ms: MaskState) -> np.ndarray:
    """The first action ``[L]`` of the backup manoeuvre from each AV's current state: the steering level that brings
    the heading nearest to the road direction without turning past it, if one brings it nearer; else the hardest
    brake (hold at a stop); where straightening no longer fits the road but braking straight ahead does (slow, near
    an edge), the hardest brake. From a state the masks allow, this action is always legal under (a)-(d) and (f):
    that is the masks' guarantee (of safety, not of progress: an AV stopped at a steep angle to a near edge may have
    no way to move on). Without any (a state the masks did not allow), the fallback of :func:`action_mask` applies."""
    steer_dev = np.where(_STEERS & (ms.dev_s * ms.dev_s0 >= 0.0), ms.dev_new, np.inf)  # no overshoot
    best = steer_dev.argmin(1)
    rows = np.arange(len(best))
    nearer = steer_dev[rows, best] < ms.dev_now[:, 0] - 1e-9
    straighten, brake_now = ms.backups
    # straighten where that manoeuvre fits; where only braking straight ahead does (slow, near an edge), brake
    nearer &= straighten[rows, best] | ~brake_now[rows, _HARD_BRAKE]
    return np.where(nearer, best, np.where(ms.v[:, 0] > 1e-3, _HARD_BRAKE, HOLD))


def constraint_a(ms: MaskState) -> np.ndarray:
    """(a) off-road: the whole predicted box stays on the drivable area, and the backup manoeuvre from it (straighten
    at full lock, then stop: :func:`backup_fits`) stays on it too, so no legal action leads into a departure no later
    action can avoid (the backup's first action from a state (a) allowed is again allowed). Recovery: a box that
    already has a corner off the drivable area (only through the fallback of :func:`action_mask`) may only take
    actions that reduce its off-road extent (summed corner distances; also, by at most 2 cm, one whose extent is
    smaller after ``RECOVERY_STEPS`` steps of holding it: a turn back first swings the rear corner out a little),
    or, if none does, those that leave it least off."""
    b, road, dt = ms.boxes, ms.road, ms.step_length
    px, py, dl, dw = (b[k] for k in ("px", "py", "dl", "dw"))
    cc, cs = ms.cp, ms.sp  # cos, sin of the current headings
    dl0, dw0 = dl[:, 0], dw[:, 0]  # [L, 4]
    cx, cy = ms.x + dl0 * cc - dw0 * cs, ms.y + dl0 * cs + dw0 * cc  # the current box's corners
    # one on-road test of every predicted corner [L, A, 4] and the 4 current corners
    n = len(cx)
    on = road.on_road(np.concatenate([px.reshape(n, -1), cx], -1), np.concatenate([py.reshape(n, -1), cy], -1))
    ok_a = on[:, :-4].reshape(px.shape).all(-1) & backup_fits(ms)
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
    """(f) lateral safety, beyond the paper. (1) No heading towards a vehicle beside (now or soon,
    :func:`side_occupancy`) unless turning away from it; a deviation the steering levels cannot remove (below one
    step of the smallest level) does not count. (2) Lateral bands (:attr:`MaskState.bands`: the box and the sideways
    travel of the backup manoeuvre, :func:`backup_drift`): towards an AV beside, an AV's band may grow by at most half
    of the free gap between their bands (both may, at once), towards another vehicle beside by the gap less
    ``LATERAL_CLEARANCE``. The backup manoeuvre never grows a band, so it stays legal, and two AVs beside each other
    never close the gap between their bands: an AV squeezed between the road edge and another AV has a legal action
    that keeps off both."""
    beside, lat = ms.beside
    if not beside.any():
        return np.ones((len(ms.pose), N_ACTIONS), dtype=bool)
    side = _sides(beside, lat, ms.road.lane_width, len(ms.pose))  # (right, left)
    dev_s, dev_s0 = ms.dev_s, ms.dev_s0  # signed, left positive
    # keeping a deviation the steering levels cannot remove (no steering, below one step of the smallest level) or
    # standing still does not count as heading towards a vehicle
    residual = ~_STEERS & (ms.dev_now <= ms.v * ms.step_length * _MIN_YAW_GAIN + 1e-9)
    counts = (ms.vn > 1e-3) & ~residual
    right = (-dev_s > 1e-9) & (-dev_s >= -dev_s0 - 1e-9) & counts
    left = (dev_s > 1e-9) & (dev_s >= dev_s0 - 1e-9) & counts
    ok = ~((side[:, 0:1] & right) | (side[:, 1:2] & left))
    lim_lo, lim_hi = lateral_limits(ms)
    bd = ms.bands
    return ok & (bd["hi"] <= lim_hi + 1e-9) & (bd["lo"] >= lim_lo - 1e-9)


def lateral_limits(ms: MaskState) -> tuple[np.ndarray, np.ndarray]:
    """Constraint (f)'s band limits ``(lo, hi)``, each ``[L, 1]``: how far right / left each live AV's band may reach
    after its action (``-inf`` / ``inf`` with nothing beside on that side)."""
    w, na = ms.world.w, ms.world.n_live
    L = len(ms.pose)
    lim_lo, lim_hi = np.full((L, 1), -np.inf), np.full((L, 1), np.inf)
    beside, lat = ms.beside
    if not beside.any():
        return lim_lo, lim_hi
    rc, rs = ms.frame
    bd = ms.bands
    lo0, hi0 = bd["lo0"][:na, 0], bd["hi0"][:na, 0]
    uj = -w[:, Kin.X] * rs + w[:, Kin.Y] * rc
    ej = _half_extent(wrap(w[:, Kin.HEADING] - ms.road_heading), w[:, Kin.LENGTH], w[:, Kin.WIDTH])
    lo_j, hi_j = uj - ej, uj + ej
    lo_j[:na], hi_j[:na] = lo0, hi0  # the AVs' own bands
    is_av = np.arange(len(w)) < na
    # towards an AV beside: half the gap between the bands; towards another vehicle: the gap less the clearance
    to_left = np.where(is_av[None], 0.5 * (hi0[:, None] + lo_j[None]), lo_j[None] - LATERAL_CLEARANCE)
    to_right = np.where(is_av[None], 0.5 * (lo0[:, None] + hi_j[None]), hi_j[None] + LATERAL_CLEARANCE)
    hi_lim = np.where(beside & (lat > 0), np.maximum(hi0[:, None], to_left), np.inf).min(1)
    lo_lim = np.where(beside & (lat < 0), np.minimum(lo0[:, None], to_right), -np.inf).max(1)
    lim_lo[:na, 0], lim_hi[:na, 0] = lo_lim, hi_lim
    return lim_lo, lim_hi


#: constraint letter -> function ``(MaskState) -> legal [L, 23]``
CONSTRAINT_FNS = {"a": constraint_a, "b": constraint_b, "c": constraint_c, "d": constraint_d, "f": constraint_f}


def action_mask(ms: MaskState, live: np.ndarray, n_av: int, constraints) -> np.ndarray:
    """The action mask ``[n_av, 23]``: the AND of the enabled constraints for the live AVs (rows ``live``), only
    :data:`~drs_torchrl.envs.actions.HOLD` for the others.

    From a state the masks allowed, the backup manoeuvre's first action (:func:`backup_action`) satisfies every
    constraint, so the AND is never empty. Only from a state they did not allow (a placement, a vehicle pushed by
    SUMO) can it be: then keep (a) and (f) together if they allow something, else (a) alone (the road before the
    other constraints), else the actions whose predicted box, then straightened and look-ahead boxes, are least off
    the road; among those, the ones that turn most towards the road direction.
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
            if "f" in parts:
                both = cand & parts["f"][rows]
                cand = np.where(both.any(1, keepdims=True), both, cand)
            empty = np.flatnonzero(~cand.any(1))
            if len(empty):
                b, road = ms.boxes, ms.road
                r_ = rows[empty]
                e_box = road.off_road_distance(b["px"][r_], b["py"][r_]).sum(-1)
                e_ahead = road.off_road_distance(*ms.straightened(r_)).sum(-1)
                least = e_box <= e_box.min(1, keepdims=True) + 1e-9
                e_ahead = np.where(least, e_ahead, np.inf)
                cand[empty] = e_ahead <= e_ahead.min(1, keepdims=True) + 1e-9
        d = np.where(cand, ms.dev_new[rows], np.inf)
        ok[rows] = cand & (d <= d.min(1, keepdims=True) + 1e-9)
    mask[live] = ok
    return mask


def _beside(w: np.ndarray, na: int, road_heading: float, lane_width: float,
            group: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which participants are beside each of the ``na`` live AVs ``[na, M]`` (now or within ``LATERAL_HORIZON`` s,
    vehicles only, centres at least 0.25 lane widths to one side), and their lateral offsets ``[na, M]`` (road frame,
    left positive). Rule (1) of constraint (f) looks at those within 1.5 lane widths (:func:`side_occupancy`); the
    lateral bands at all of them (two AVs two lanes apart may both steer into the lane between)."""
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
    beside = ((closest < 0.5 * (ln[:na, None] + ln[None, :]) + LATERAL_MARGIN) & (alat >= 0.25 * lw)
              & (w[:, Kin.KIND] != NodeKind.PED)[None, :])
    beside[np.arange(na), np.arange(na)] = False
    if group is not None:  # the stacked rows of several worlds: only pairs of one world
        beside &= group[:na, None] == group[None, :]
    return beside, lat


def side_occupancy(world: World, n_rows: int, road_heading: float, lane_width: float) -> np.ndarray:
    """Constraint (f): whether a vehicle is beside each of the first ``n_rows`` live AVs (or will be within
    ``LATERAL_HORIZON`` s), per side ``[n_rows, 2]`` (right, left), in the road frame, from the ground truth."""
    w, na = world.w, world.n_live
    out = np.zeros((n_rows, 2), dtype=bool)
    if not na or len(w) < 2:
        return out
    return _sides(*_beside(w, na, road_heading, lane_width), lane_width, n_rows)


def _sides(beside: np.ndarray, lat: np.ndarray, lane_width: float, n_rows: int) -> np.ndarray:
    """Rule (1) of constraint (f): a vehicle beside within 1.5 lane widths, per side ``[n_rows, 2]`` (right, left)."""
    near = beside & (np.abs(lat) < 1.5 * lane_width)
    out = np.zeros((n_rows, 2), dtype=bool)
    out[: len(near), 0], out[: len(near), 1] = (near & (lat < 0)).any(1), (near & (lat > 0)).any(1)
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
