"""Surrogate safety measures under constant velocity: the one TTC implementation of drs_torchrl.

The time to collision (TTC) of two oriented boxes moving at constant velocity (no rotation) is the first time
their boxes overlap. With the separating-axis theorem, the boxes overlap at time ``t`` iff on each of the four
candidate axes (the two box axes of each participant) the projected centre distance ``s + q t`` lies within
``[-R, R]`` (``R`` the sum of projected half extents). Each axis gives an interval of ``t``; their intersection
``[t_in, t_out]`` is the overlap window, and ``TTC = max(t_in, 0)`` when ``t_out >= 0`` and ``t_in <= t_out``,
else ``inf``. This is exact for rectangles and covers following, cut-in and crossing geometries alike.

For aligned vehicles in one lane it reduces to ``bumper-to-bumper gap / closing speed``, which is what SUMO's SSM
device reports for following conflicts.

The post-encroachment time (PET) of two crossing paths is predicted the same way, with one slab per participant.
Each participant sweeps an infinite *strip* along its heading, as wide as its box; the conflict area is the
intersection of the two strips. Participant 1's box touches the conflict area exactly when it overlaps strip 2
(its box never leaves its own strip), so its occupancy window ``[t1_in, t1_out]`` is a one-axis slab test on the
normal of strip 2 (:func:`strip_occupancy`), and symmetrically for participant 2. ``PET = t2_in - t1_out`` when 1
clears the area before 2 arrives (and vice versa); 0 when the windows overlap (both in the area at once). This is
SUMO SSM's crossing PET (a conflict area as long as the foe's width, left when the rear bumper clears it) for
participants on straight paths.

Examples:
    >>> import torch
    >>> from drs_torchrl.geometry import swept_box_ttc
    >>> z = torch.zeros(1)
    >>> # follower at x=0 doing 20 m/s, leader (centre) at x=25 doing 10 m/s, both 5 m long: gap 20 m, TTC 2 s
    >>> swept_box_ttc(z, z, z, z + 20, z + 5, z + 2, z + 25, z, z, z + 10, z + 5, z + 2)
    tensor([2.])
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import torch
from torch import Tensor

from drs_torchrl.contract import Kin

__all__ = [
    "swept_box_ttc",
    "ttc_from_kinematics",
    "strip_occupancy",
    "swept_box_pet",
    "swept_box_ttc_pet",
    "pet_from_kinematics",
    "ttc_pet_from_kinematics",
]

_EPS = 1e-9


# NumPy's Python-level wrappers (np.stack, np.clip, np.amax, np.broadcast_arrays, ...) cost several microseconds a
# call; these equivalents go straight to C (ufuncs, reductions, concatenate) for the tiny arrays of one env step.
def _np_unbind(x):
    return [x[..., i] for i in range(x.shape[-1])]


def _np_stack(arrays, axis):
    idx = (..., None) if axis == -1 else (..., None, slice(None))
    return np.concatenate([a[idx] for a in arrays], axis)


def _np_clip(x, lo, hi):
    if lo is not None:
        x = np.maximum(x, lo)
    return x if hi is None else np.minimum(x, hi)


def _np_broadcast(a, b):
    shape = np.broadcast(a, b).shape
    return (a if a.shape == shape else a + np.zeros(shape, a.dtype)), (b if b.shape == shape else b + np.zeros(
        shape, b.dtype))


#: the array functions the implementation needs, for torch tensors and for NumPy arrays (same code, two backends:
#: NumPy has a far lower per-call overhead on the tiny arrays of one env step)
_TORCH = SimpleNamespace(
    cos=torch.cos, sin=torch.sin, abs=torch.abs, sign=torch.sign, where=torch.where, stack=torch.stack,
    concat=torch.cat, minimum=torch.minimum, maximum=torch.maximum, amax=torch.amax, amin=torch.amin,
    any=lambda x, dim: x.any() if dim is None else x.any(dim),
    all=lambda x, dim: x.all() if dim is None else x.all(dim),
    broadcast=torch.broadcast_tensors, swapaxes=torch.swapaxes, full_like=torch.full_like, clip=torch.clamp,
    finfo=torch.finfo, unbind=lambda x: x.unbind(-1), astype=lambda x, like: x.to(like.dtype),
)
_NUMPY = SimpleNamespace(
    cos=np.cos, sin=np.sin, abs=np.abs, sign=np.sign, where=np.where, stack=_np_stack,
    concat=np.concatenate, minimum=np.minimum, maximum=np.maximum, amax=np.maximum.reduce, amin=np.minimum.reduce,
    any=np.logical_or.reduce, all=np.logical_and.reduce,
    broadcast=_np_broadcast, swapaxes=lambda x, a, b: x.swapaxes(a, b), full_like=np.full_like, clip=_np_clip,
    finfo=np.finfo, unbind=_np_unbind, astype=lambda x, like: x.astype(like.dtype),
)


def _ns(x) -> SimpleNamespace:
    return _NUMPY if isinstance(x, np.ndarray) else _TORCH
_FLIP = torch.tensor([-1.0, 1.0])
_STATE_COLS = int(Kin.WIDTH) + 1
assert (Kin.X, Kin.Y, Kin.HEADING, Kin.SPEED, Kin.ACCEL, Kin.LENGTH, Kin.WIDTH) == tuple(range(_STATE_COLS))


def _sat_windows(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Overlap windows of two constant-velocity boxes on the four candidate separating axes.

    ``a`` and ``b`` are broadcastable ``[..., 7]`` states in ``Kin`` column order (x, y, heading, speed, accel,
    length, width; accel unused). The axes are ``[u1, n1, u2, n2]`` (heading and normal of each box). On axis
    ``i`` the centre distance is ``dist + rate * t`` and the boxes overlap while ``|dist + rate * t| <= r``.

    Returns:
        ``(t_enter, t_exit, sin12)``: ``[..., 4]`` windows (``(-inf, inf)`` on an axis without relative motion
        that overlaps, ``(inf, -inf)`` on one that never does) and ``sin(h1 - h2)``. Axis ``n2`` (index 3) is the
        window of box 1 inside the strip swept by box 2, axis ``n1`` (index 1) that of box 2 inside the strip of
        box 1. Written as a few batched products so that the tiny per-step batches need few kernel launches.
    """
    xp = _ns(a)
    ax_a, ax_b = xp.broadcast(_box_axes(a, xp), _box_axes(b, xp))  # [..., 4]: (cos, sin, -sin, cos) each
    axes = xp.stack((ax_a, ax_b), -2)
    axes = axes.reshape(axes.shape[:-2] + (4, 2))  # [..., 4, 2]: rows u1, n1, u2, n2
    gram = axes @ xp.swapaxes(axes, -1, -2)  # [..., 4, 4] axis-by-axis cosines
    half = xp.concat(xp.broadcast(a[..., 5:7], b[..., 5:7]), -1) * 0.5  # (l1, w1, l2, w2) / 2
    r = (xp.abs(gram) @ half[..., None])[..., 0]  # summed projected half extents per axis
    rel_v = b[..., 3:4] * ax_b[..., :2] - a[..., 3:4] * ax_a[..., :2]
    sq = axes @ xp.stack((b[..., :2] - a[..., :2], rel_v), -1)  # [..., 4, 2]: distance and closing rate per axis
    dist, rate = sq[..., 0], sq[..., 1]
    static = xp.abs(rate) <= _EPS
    inv = 1.0 / xp.where(static, 1.0, rate)
    ta, tb = (r + dist) * -inv, (r - dist) * inv
    # an axis without relative motion either always overlaps (no constraint: -inf, inf) or never does (inf, -inf)
    inf = xp.full_like(dist, math.inf)
    always = xp.where(xp.abs(dist) <= r, -inf, inf)
    t_enter = xp.where(static, always, xp.minimum(ta, tb))
    t_exit = xp.where(static, -always, xp.maximum(ta, tb))
    return t_enter, t_exit, gram[..., 0, 3]


def _box_axes(state, xp):
    h = state[..., 2]
    c, s = xp.cos(h), xp.sin(h)
    return xp.stack((c, s, -s, c), -1)


def _pack(x: Tensor, y: Tensor, h: Tensor, v: Tensor, l: Tensor, w: Tensor) -> Tensor:
    x, y, h, v, l, w = torch.broadcast_tensors(x, y, h, v, l, w)
    return torch.stack((x, y, h, v, torch.zeros_like(x), l, w), -1)


def _ttc_from_windows(t_enter, t_exit):
    xp = _ns(t_enter)
    t_in, t_out = xp.amax(t_enter, -1), xp.amin(t_exit, -1)
    return xp.where((t_in > t_out) | (t_out < 0), math.inf, xp.clip(t_in, 0.0, None))


def swept_box_ttc(
    x1: Tensor, y1: Tensor, h1: Tensor, v1: Tensor, l1: Tensor, w1: Tensor,
    x2: Tensor, y2: Tensor, h2: Tensor, v2: Tensor, l2: Tensor, w2: Tensor,
) -> Tensor:
    """TTC (s) of two oriented boxes moving at constant velocity along their headings.

    All arguments broadcast against each other. ``x, y`` are box centres (m), ``h`` headings (rad, CCW from +x),
    ``v`` signed speeds (m/s), ``l, w`` lengths and widths (m).

    Returns:
        A tensor of the broadcast shape: 0 where the boxes overlap now, ``inf`` where they never will.
    """
    t_enter, t_exit, _ = _sat_windows(_pack(x1, y1, h1, v1, l1, w1), _pack(x2, y2, h2, v2, l2, w2))
    return _ttc_from_windows(t_enter, t_exit)


def ttc_from_kinematics(kinematics: Tensor, node_mask: Tensor | None | bool = None, ego_index: int = 0) -> Tensor:
    """TTC from the ego node to every node of an ego-centric kinematics tensor.

    Args:
        kinematics: ``[..., N, K]`` raw kinematics (columns :class:`drs_torchrl.contract.Kin`).
        node_mask: ``[..., N]`` bool, True for real participants; padding gets ``inf``. Defaults to
            ``kinematics[..., Kin.KIND] != 0``; ``False`` skips masking (the caller masks).
        ego_index: the ego node (0 in the contract); its own entry is ``inf``.

    Returns:
        ``[..., N]`` TTC in seconds (``inf`` when no conflict).
    """
    k = kinematics
    if node_mask is None:
        node_mask = k[..., Kin.KIND] != 0
    state = k[..., :_STATE_COLS]  # x, y, heading, speed, accel, length, width
    t_enter, t_exit, _ = _sat_windows(state[..., ego_index : ego_index + 1, :], state)
    ttc = _ttc_from_windows(t_enter, t_exit)
    if node_mask is False:  # raw values for every node, the caller masks
        return ttc
    valid = node_mask & True  # a copy, for torch and NumPy alike
    valid[..., ego_index] = False
    return _ns(ttc).where(valid, ttc, math.inf)


def strip_occupancy(
    x: Tensor, y: Tensor, h: Tensor, v: Tensor, l: Tensor, w: Tensor,
    xs: Tensor, ys: Tensor, hs: Tensor, ws: Tensor,
) -> tuple[Tensor, Tensor]:
    """Time window in which a box moving at constant velocity overlaps an infinite strip.

    The box (centre ``x, y``, heading ``h``, signed speed ``v``, length ``l``, width ``w``) moves along its heading.
    The strip is the set of points within ``ws / 2`` of the line through ``(xs, ys)`` with direction ``hs``
    (the path swept by another participant of width ``ws``). All arguments broadcast.

    Returns:
        ``(t_in, t_out)``: ``(-inf, inf)`` when the box never moves across the strip and overlaps it now,
        ``(inf, -inf)`` (an empty window) when it never overlaps it.

    Examples:
        >>> import torch
        >>> z = torch.zeros(1)
        >>> # a 4 m box 10 m south of an east-west strip of width 2, driving north at 2 m/s
        >>> t_in, t_out = strip_occupancy(z, z - 10, z + torch.pi / 2, z + 2, z + 4, z + 2, z, z, z, z + 2)
        >>> round(t_in.item(), 4), round(t_out.item(), 4)  # front reaches y=-1 after 7 m; rear clears y=1 after 13 m
        (3.5, 6.5)
    """
    nx, ny = -torch.sin(hs), torch.cos(hs)  # normal of the strip
    c, s_ = torch.cos(h), torch.sin(h)
    dist = (x - xs) * nx + (y - ys) * ny
    rate = v * (c * nx + s_ * ny)
    half = 0.5 * l * (c * nx + s_ * ny).abs() + 0.5 * w * (-s_ * nx + c * ny).abs() + 0.5 * ws
    moving = rate.abs() > _EPS
    rate_safe = torch.where(moving, rate, torch.ones_like(rate))
    ta, tb = (-half - dist) / rate_safe, (half - dist) / rate_safe
    inside = dist.abs() <= half
    inf = torch.full_like(ta, torch.inf)
    t_in = torch.where(moving, torch.minimum(ta, tb), torch.where(inside, -inf, inf))
    t_out = torch.where(moving, torch.maximum(ta, tb), torch.where(inside, inf, -inf))
    return t_in, t_out


def swept_box_pet(
    x1: Tensor, y1: Tensor, h1: Tensor, v1: Tensor, l1: Tensor, w1: Tensor,
    x2: Tensor, y2: Tensor, h2: Tensor, v2: Tensor, l2: Tensor, w2: Tensor,
    *,
    horizon: float = float("inf"),
    min_crossing_angle: float = 0.2618,
    min_speed: float = 0.1,
    crossing_only: bool = False,
) -> Tensor:
    """Predicted PET (s) of two participants on constant-velocity straight paths.

    Arguments as in :func:`swept_box_ttc` (broadcasting). Cases:

    * **Crossing paths** (both faster than ``min_speed``, headings at least ``min_crossing_angle`` rad apart, mod pi):
      the conflict area is the intersection of the two swept strips, each participant's occupancy window comes
      from :func:`strip_occupancy`, and ``PET = t_in(second) - t_out(first)``, 0 when both windows overlap.
      Conflicts already over (both have left the area) are ``inf``.
    * **Degenerate paths** (near-parallel, or a participant standing still): the conflict area is unbounded or is
      the standing participant's own box, so the only encroachment is reaching the other box: ``PET = 0`` when the
      swept boxes collide (:func:`swept_box_ttc` finite), else ``inf``. With ``crossing_only=True`` (vehicle pairs,
      whose same-direction conflicts the TTC covers) degenerate pairs are ``inf``.

    A conflict only counts when its encroachment (the later entry into the area, the collision for degenerate
    paths) starts within ``horizon`` seconds. :func:`swept_box_ttc_pet` returns the TTC of the same pairs as well,
    at almost no extra cost (both come from the same separating-axis windows).

    Returns:
        A tensor of the broadcast shape (``inf`` when no conflict).

    Examples:
        >>> import torch
        >>> z = torch.zeros(1)
        >>> # ego east at 10 m/s clears the crossing at 3.225 s; a pedestrian 8 m south at 1.5 m/s arrives at 4.5 s
        >>> swept_box_pet(z - 30, z, z, z + 10, z + 4, z + 2, z, z - 8, z + torch.pi / 2, z + 1.5, z + 0.5, z + 0.5)
        tensor([1.2750])
    """
    return swept_box_ttc_pet(
        x1, y1, h1, v1, l1, w1, x2, y2, h2, v2, l2, w2,
        horizon=horizon, min_crossing_angle=min_crossing_angle, min_speed=min_speed, crossing_only=crossing_only,
    )[1]


def swept_box_ttc_pet(
    x1: Tensor, y1: Tensor, h1: Tensor, v1: Tensor, l1: Tensor, w1: Tensor,
    x2: Tensor, y2: Tensor, h2: Tensor, v2: Tensor, l2: Tensor, w2: Tensor,
    *,
    horizon: float = float("inf"),
    min_crossing_angle: float = 0.2618,
    min_speed: float = 0.1,
    crossing_only: bool | Tensor = False,
) -> tuple[Tensor, Tensor]:
    """``(swept_box_ttc(...), swept_box_pet(...))`` of the same pairs from one separating-axis computation.

    ``crossing_only`` may also be a bool tensor broadcasting to the pairs (e.g. True for vehicle pairs, False
    for pedestrians), so that mixed participants need a single call.

    Examples:
        >>> import torch
        >>> z = torch.zeros(1)
        >>> ttc, pet = swept_box_ttc_pet(z - 30, z, z, z + 10, z + 4, z + 2, z, z - 8, z + torch.pi / 2, z + 1.5,
        ...                              z + 0.5, z + 0.5)
        >>> ttc, pet  # the pedestrian crosses 1.275 s behind the car: no collision, a PET
        (tensor([inf]), tensor([1.2750]))
    """
    return _ttc_pet_packed(
        _pack(x1, y1, h1, v1, l1, w1), _pack(x2, y2, h2, v2, l2, w2),
        horizon=horizon, min_crossing_angle=min_crossing_angle, min_speed=min_speed, crossing_only=crossing_only,
    )


def _ttc_pet_packed(
    a: Tensor, b: Tensor, *, horizon: float, min_crossing_angle: float, min_speed: float,
    crossing_only: bool | Tensor,
) -> tuple[Tensor, Tensor]:
    xp = _ns(a)
    t_enter, t_exit, sin12 = _sat_windows(a, b)
    ttc = _ttc_from_windows(t_enter, t_exit)
    # windows of box 2 inside the strip of box 1 (axis n1) and of box 1 inside the strip of box 2 (axis n2)
    w_in, w_out = t_enter[..., 1::2], t_exit[..., 1::2]  # [..., 2]: (box 2, box 1)
    # PET = max(t2_in - t1_out, t1_in - t2_out, 0): whoever comes second enters after the first has left
    pet = xp.clip(xp.amax(w_in - w_out[..., [1, 0]], -1), 0.0, None)
    dead = xp.any(w_in > w_out, -1) | (xp.amax(w_out, -1) < 0)  # no shared area, or the conflict is over
    if math.isfinite(horizon):
        dead = dead | (xp.amax(w_in, -1) > horizon)  # the encroachment starts beyond the horizon
    pet = xp.where(dead, math.inf, pet)
    # crossing paths: both moving and headings at least `min_crossing_angle` apart; else degenerate
    degenerate = (xp.abs(sin12) < math.sin(min_crossing_angle)) | (
        xp.minimum(xp.abs(a[..., 3]), xp.abs(b[..., 3])) <= min_speed)
    if crossing_only is True:
        return ttc, xp.where(degenerate, math.inf, pet)
    # degenerate paths: 0 when the swept boxes collide within the horizon, else inf (ttc is inf for no collision)
    lim = horizon if math.isfinite(horizon) else float(xp.finfo(ttc.dtype).max)
    hit = ttc <= lim
    if crossing_only is not False:  # per pair
        hit = hit & ~crossing_only
    return ttc, xp.where(degenerate & hit, 0.0, xp.where(degenerate, math.inf, pet))


def pet_from_kinematics(
    kinematics: Tensor,
    node_mask: Tensor | None = None,
    ego_index: int = 0,
    *,
    horizon: float = float("inf"),
    min_crossing_angle: float = 0.2618,
    min_speed: float = 0.1,
    crossing_only: bool = False,
) -> Tensor:
    """Predicted PET from the ego node to every node of an ego-centric kinematics tensor.

    Args:
        kinematics: ``[..., N, K]`` raw kinematics (columns :class:`drs_torchrl.contract.Kin`).
        node_mask: ``[..., N]`` bool, True for real participants; padding gets ``inf``. Defaults to
            ``kinematics[..., Kin.KIND] != 0``.
        ego_index: the ego node; its own entry is ``inf``.
        horizon, min_crossing_angle, min_speed, crossing_only: see :func:`swept_box_pet`.

    Returns:
        ``[..., N]`` PET in seconds (``inf`` when no conflict).

    Examples:
        >>> import torch
        >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
        >>> kin = torch.zeros(2, KIN_FEATURES)
        >>> kin[:, Kin.KIND] = torch.tensor([NodeKind.AV, NodeKind.PED])
        >>> kin[:, Kin.LENGTH] = kin[:, Kin.WIDTH] = torch.tensor([4.0, 0.5])
        >>> kin[0, Kin.WIDTH] = 2.0
        >>> kin[0, Kin.X], kin[0, Kin.SPEED] = -30.0, 10.0
        >>> kin[1, Kin.Y], kin[1, Kin.HEADING], kin[1, Kin.SPEED] = -8.0, torch.pi / 2, 1.5
        >>> pet_from_kinematics(kin)
        tensor([   inf, 1.2750])
    """
    return ttc_pet_from_kinematics(
        kinematics, node_mask, ego_index,
        horizon=horizon, min_crossing_angle=min_crossing_angle, min_speed=min_speed, crossing_only=crossing_only,
    )[1]


def ttc_pet_from_kinematics(
    kinematics: Tensor,
    node_mask: Tensor | None | bool = None,
    ego_index: int = 0,
    *,
    horizon: float = float("inf"),
    min_crossing_angle: float = 0.2618,
    min_speed: float = 0.1,
    crossing_only: bool | Tensor = False,
) -> tuple[Tensor, Tensor]:
    """``(ttc_from_kinematics(...), pet_from_kinematics(...))`` from one separating-axis computation.

    ``crossing_only`` may be a ``[..., N]`` bool tensor (per node), see :func:`swept_box_ttc_pet`.
    ``node_mask=False`` skips masking (the ego's and padding entries are then meaningless; the caller masks).
    ``kinematics`` may also be a NumPy array (then so are the results): the same code, with NumPy's much lower
    per-call overhead on the tiny arrays of a single env step.

    Examples:
        >>> import torch
        >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
        >>> kin = torch.zeros(2, KIN_FEATURES)
        >>> kin[:, Kin.KIND], kin[:, Kin.LENGTH], kin[:, Kin.WIDTH] = float(NodeKind.AV), 4.5, 1.8
        >>> kin[0, Kin.SPEED], kin[1, Kin.X], kin[1, Kin.SPEED] = 20.0, 14.5, 10.0  # 10 m gap, closing 10 m/s
        >>> ttc_pet_from_kinematics(kin)
        (tensor([inf, 1.]), tensor([inf, 0.]))
    """
    k = kinematics
    state = k[..., :_STATE_COLS]  # x, y, heading, speed, accel, length, width
    ttc, pet = _ttc_pet_packed(
        state[..., ego_index : ego_index + 1, :], state,
        horizon=horizon, min_crossing_angle=min_crossing_angle, min_speed=min_speed, crossing_only=crossing_only,
    )
    if node_mask is False:  # raw values for every node, the caller masks (used by the risk annotator)
        return ttc, pet
    if node_mask is None:
        node_mask = k[..., Kin.KIND] != 0
    valid = node_mask & True  # a copy, for torch and NumPy alike
    valid[..., ego_index] = False
    xp = _ns(ttc)
    return xp.where(valid, ttc, math.inf), xp.where(valid, pet, math.inf)
