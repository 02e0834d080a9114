"""Surrogate safety measures under constant velocity: the one TTC implementation of drs_torchrl.

The time to collision (TTC) of two oriented boxes moving at constant velocity (no rotation) is the first time
their boxes overlap. With the separating-axis theorem, the boxes overlap at time ``t`` iff on each of the four
candidate axes (the two box axes of each participant) the projected centre distance ``s + q t`` lies within
``[-R, R]`` (``R`` the sum of projected half extents). Each axis gives an interval of ``t``; their intersection
``[t_in, t_out]`` is the overlap window, and ``TTC = max(t_in, 0)`` when ``t_out >= 0`` and ``t_in <= t_out``,
else ``inf``. This is exact for rectangles and covers following, cut-in and crossing geometries alike.

For aligned vehicles in one lane it reduces to ``bumper-to-bumper gap / closing speed``, which is what SUMO's SSM
device reports for following conflicts.

Examples:
    >>> import torch
    >>> from drs_torchrl.geometry import swept_box_ttc
    >>> z = torch.zeros(1)
    >>> # follower at x=0 doing 20 m/s, leader (centre) at x=25 doing 10 m/s, both 5 m long: gap 20 m, TTC 2 s
    >>> swept_box_ttc(z, z, z, z + 20, z + 5, z + 2, z + 25, z, z, z + 10, z + 5, z + 2)
    tensor([2.])
"""

from __future__ import annotations

import torch
from torch import Tensor

from drs_torchrl.contract import Kin

__all__ = ["swept_box_ttc", "ttc_from_kinematics"]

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
