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

import torch
from torch import Tensor

from drs_torchrl.contract import Kin

__all__ = ["swept_box_ttc", "ttc_from_kinematics", "strip_occupancy", "swept_box_pet", "pet_from_kinematics"]

_EPS = 1e-9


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
    c1, s1, c2, s2 = torch.cos(h1), torch.sin(h1), torch.cos(h2), torch.sin(h2)
    dx, dy = x2 - x1, y2 - y1
    dvx, dvy = v2 * c2 - v1 * c1, v2 * s2 - v1 * s1
    # the four candidate separating axes: (c1, s1), (-s1, c1), (c2, s2), (-s2, c2)
    ax = torch.stack(torch.broadcast_tensors(c1, -s1, c2, -s2), dim=-1)
    ay = torch.stack(torch.broadcast_tensors(s1, c1, s2, c2), dim=-1)
    u1 = lambda a_x, a_y: (0.5 * l1).unsqueeze(-1) * (c1.unsqueeze(-1) * a_x + s1.unsqueeze(-1) * a_y).abs() + (
        0.5 * w1
    ).unsqueeze(-1) * (-s1.unsqueeze(-1) * a_x + c1.unsqueeze(-1) * a_y).abs()
    u2 = lambda a_x, a_y: (0.5 * l2).unsqueeze(-1) * (c2.unsqueeze(-1) * a_x + s2.unsqueeze(-1) * a_y).abs() + (
        0.5 * w2
    ).unsqueeze(-1) * (-s2.unsqueeze(-1) * a_x + c2.unsqueeze(-1) * a_y).abs()
    r = u1(ax, ay) + u2(ax, ay)
    s = dx.unsqueeze(-1) * ax + dy.unsqueeze(-1) * ay
    q = dvx.unsqueeze(-1) * ax + dvy.unsqueeze(-1) * ay
    moving = q.abs() > _EPS
    q_safe = torch.where(moving, q, torch.ones_like(q))
    ta, tb = (-r - s) / q_safe, (r - s) / q_safe
    t_enter = torch.where(moving, torch.minimum(ta, tb), torch.full_like(q, -torch.inf))
    t_exit = torch.where(moving, torch.maximum(ta, tb), torch.full_like(q, torch.inf))
    # an axis with no relative motion either always overlaps (no constraint) or never does
    never = (~moving) & (s.abs() > r)
    t_in = t_enter.amax(-1)
    t_out = t_exit.amin(-1)
    hit = (~never.any(-1)) & (t_in <= t_out) & (t_out >= 0)
    return torch.where(hit, t_in.clamp_min(0.0), torch.full_like(t_in, torch.inf))


def ttc_from_kinematics(kinematics: Tensor, node_mask: Tensor | None = None, ego_index: int = 0) -> Tensor:
    """TTC from the ego node to every node of an ego-centric kinematics tensor.

    Args:
        kinematics: ``[..., N, K]`` raw kinematics (columns :class:`drs_torchrl.contract.Kin`).
        node_mask: ``[..., N]`` bool, True for real participants; padding gets ``inf``. Defaults to
            ``kinematics[..., Kin.KIND] != 0``.
        ego_index: the ego node (0 in the contract); its own entry is ``inf``.

    Returns:
        ``[..., N]`` TTC in seconds (``inf`` when no conflict).
    """
    k = kinematics
    if node_mask is None:
        node_mask = k[..., Kin.KIND] != 0
    ego = k[..., ego_index : ego_index + 1, :]
    col = lambda t, c: t[..., c]
    ttc = swept_box_ttc(
        col(ego, Kin.X), col(ego, Kin.Y), col(ego, Kin.HEADING), col(ego, Kin.SPEED),
        col(ego, Kin.LENGTH), col(ego, Kin.WIDTH),
        col(k, Kin.X), col(k, Kin.Y), col(k, Kin.HEADING), col(k, Kin.SPEED), col(k, Kin.LENGTH), col(k, Kin.WIDTH),
    )
    valid = node_mask.clone()
    valid[..., ego_index] = False
    return torch.where(valid, ttc, torch.full_like(ttc, torch.inf))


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
    ttc: Tensor | None = None,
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
    paths) starts within ``horizon`` seconds. ``ttc`` may pass an already computed :func:`swept_box_ttc` of the
    same pairs (it is only needed for degenerate paths) to save recomputing it.

    Returns:
        A tensor of the broadcast shape (``inf`` when no conflict).

    Examples:
        >>> import torch
        >>> z = torch.zeros(1)
        >>> # ego east at 10 m/s clears the crossing at 3.225 s; a pedestrian 8 m south at 1.5 m/s arrives at 4.5 s
        >>> swept_box_pet(z - 30, z, z, z + 10, z + 4, z + 2, z, z - 8, z + torch.pi / 2, z + 1.5, z + 0.5, z + 0.5)
        tensor([1.2750])
    """
    t1_in, t1_out = strip_occupancy(x1, y1, h1, v1, l1, w1, x2, y2, h2, w2)
    t2_in, t2_out = strip_occupancy(x2, y2, h2, v2, l2, w2, x1, y1, h1, w1)
    inf = torch.full_like(t1_in, torch.inf)
    first_1 = t1_out <= t2_in  # 1 clears the area before 2 arrives
    first_2 = t2_out <= t1_in
    gap = torch.where(first_1, t2_in - t1_out, torch.where(first_2, t1_in - t2_out, torch.zeros_like(t1_in)))
    t_enc = torch.maximum(t1_in, t2_in)  # the encroachment: the second participant entering the area
    empty = (t1_in > t1_out) | (t2_in > t2_out)
    over = torch.maximum(t1_out, t2_out) < 0
    pet_cross = torch.where(empty | over | (t_enc > horizon), inf, gap)

    moving = (v1.abs() > min_speed) & (v2.abs() > min_speed)
    crossing = moving & (torch.sin(h1 - h2).abs() >= math.sin(min_crossing_angle))
    if crossing_only:
        pet_degen = inf
    else:
        if ttc is None:
            ttc = swept_box_ttc(x1, y1, h1, v1, l1, w1, x2, y2, h2, v2, l2, w2)
        pet_degen = torch.where(torch.isfinite(ttc) & (ttc <= horizon), torch.zeros_like(ttc), inf)
    return torch.where(crossing, pet_cross, pet_degen)


def pet_from_kinematics(
    kinematics: Tensor,
    node_mask: Tensor | None = None,
    ego_index: int = 0,
    *,
    horizon: float = float("inf"),
    min_crossing_angle: float = 0.2618,
    min_speed: float = 0.1,
    crossing_only: bool = False,
    ttc: Tensor | None = None,
) -> Tensor:
    """Predicted PET from the ego node to every node of an ego-centric kinematics tensor.

    Args:
        kinematics: ``[..., N, K]`` raw kinematics (columns :class:`drs_torchrl.contract.Kin`).
        node_mask: ``[..., N]`` bool, True for real participants; padding gets ``inf``. Defaults to
            ``kinematics[..., Kin.KIND] != 0``.
        ego_index: the ego node; its own entry is ``inf``.
        horizon, min_crossing_angle, min_speed, crossing_only: see :func:`swept_box_pet`.
        ttc: optional ``[..., N]`` output of :func:`ttc_from_kinematics` on the same tensor, reused for degenerate
            paths instead of being recomputed.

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
    k = kinematics
    if node_mask is None:
        node_mask = k[..., Kin.KIND] != 0
    ego = k[..., ego_index : ego_index + 1, :]
    col = lambda t, c: t[..., c]
    pet = swept_box_pet(
        col(ego, Kin.X), col(ego, Kin.Y), col(ego, Kin.HEADING), col(ego, Kin.SPEED),
        col(ego, Kin.LENGTH), col(ego, Kin.WIDTH),
        col(k, Kin.X), col(k, Kin.Y), col(k, Kin.HEADING), col(k, Kin.SPEED), col(k, Kin.LENGTH), col(k, Kin.WIDTH),
        horizon=horizon, min_crossing_angle=min_crossing_angle, min_speed=min_speed, crossing_only=crossing_only,
        ttc=ttc,
    )
    valid = node_mask.clone()
    valid[..., ego_index] = False
    return torch.where(valid, pet, torch.full_like(pet, torch.inf))
