"""Oriented boxes in the plane (numpy, vectorised): corners, pairwise overlap, points in boxes, line of sight.

A box is given by its centre ``(x, y)``, heading ``h`` (rad, counter-clockwise from +x), length ``l`` (along the
heading) and width ``w``. Every function broadcasts over leading dimensions, so all AV-vs-participant pairs of a
step are tested in one call without a Python loop over pairs.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.geometry import boxes_overlap, box_corners
    >>> # two 4 x 2 boxes, 3.9 m apart along x: they overlap; 4.1 m apart: they do not
    >>> boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, np.array([3.9, 4.1]), 0.0, 0.0, 4.0, 2.0).tolist()
    [True, False]
    >>> box_corners(0.0, 0.0, 0.0, 4.0, 2.0).round(1).tolist()
    [[2.0, 1.0], [-2.0, 1.0], [-2.0, -1.0], [2.0, -1.0]]
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_corners", "boxes_overlap", "points_in_boxes", "segments_hit_boxes"]

_CORNER_SIGNS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])


def box_corners(x, y, h, l, w) -> np.ndarray:
    """Corners of oriented boxes, counter-clockwise starting front-left.

    Returns:
        ``[..., 4, 2]`` array (x, y) of the broadcast shape of the inputs.
    """
    x, y, h, l, w = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, h, l, w)))
    c, s = np.cos(h)[..., None], np.sin(h)[..., None]
    fl = _CORNER_SIGNS[:, 0] * l[..., None]  # longitudinal offsets [..., 4]
    fw = _CORNER_SIGNS[:, 1] * w[..., None]  # lateral offsets [..., 4]
    cx = x[..., None] + fl * c - fw * s
    cy = y[..., None] + fl * s + fw * c
    return np.stack([cx, cy], axis=-1)


def _half_extent(l, w, c, s, ax, ay):
    """Projected half extent of a box (heading cos ``c``, sin ``s``) on the axis (ax, ay)."""
    return 0.5 * l * np.abs(c * ax + s * ay) + 0.5 * w * np.abs(-s * ax + c * ay)


def boxes_overlap(x1, y1, h1, l1, w1, x2, y2, h2, l2, w2) -> np.ndarray:
    """Whether oriented boxes overlap (separating-axis theorem on the four box axes).

    All arguments broadcast; typical use is ``[A, 1]`` against ``[1, M]`` for every AV-participant pair. Touching
    boxes (zero gap) count as overlapping.

    Returns:
        bool array of the broadcast shape.
    """
    x1, y1, h1, l1, w1, x2, y2, h2, l2, w2 = (np.asarray(a, dtype=np.float64) for a in (x1, y1, h1, l1, w1, x2, y2, h2, l2, w2))
    c1, s1, c2, s2 = np.cos(h1), np.sin(h1), np.cos(h2), np.sin(h2)
    dx, dy = x2 - x1, y2 - y1
    sep = None
    for ax, ay in ((c1, s1), (-s1, c1), (c2, s2), (-s2, c2)):
        r = _half_extent(l1, w1, c1, s1, ax, ay) + _half_extent(l2, w2, c2, s2, ax, ay)
        out = np.abs(dx * ax + dy * ay) > r + 1e-9
        sep = out if sep is None else (sep | out)
    return ~sep


def points_in_boxes(px, py, bx, by, bh, bl, bw) -> np.ndarray:
    """Whether points ``(px, py)`` lie inside (or on the border of) oriented boxes; all arguments broadcast."""
    dx, dy = np.asarray(px, dtype=np.float64) - bx, np.asarray(py, dtype=np.float64) - by
    c, s = np.cos(bh), np.sin(bh)
    u = dx * c + dy * s
    v = -dx * s + dy * c
    return (np.abs(u) <= 0.5 * np.asarray(bl) + 1e-9) & (np.abs(v) <= 0.5 * np.asarray(bw) + 1e-9)


def segments_hit_boxes(ax_, ay_, bx_, by_, cx, cy, ch, cl, cw) -> np.ndarray:
    """Whether segments from ``(ax_, ay_)`` to ``(bx_, by_)`` pass through oriented boxes (Liang-Barsky slab test).

    Used for line of sight: a participant is occluded when the segment from the viewer to it crosses the box of a
    parked vehicle. All arguments broadcast (e.g. viewers ``[A, 1, 1]``, targets ``[1, M, 1]``, boxes ``[1, 1, P]``).

    Returns:
        bool array of the broadcast shape, True where the segment intersects the box interior or border.
    """
    c, s = np.cos(ch), np.sin(ch)
    # segment end points in the box frame
    ex0, ey0, ex1, ey1 = ax_ - cx, ay_ - cy, bx_ - cx, by_ - cy
    ux0, uy0 = ex0 * c + ey0 * s, ey0 * c - ex0 * s
    ux1, uy1 = ex1 * c + ey1 * s, ey1 * c - ex1 * s
    t0, t1 = 0.0, 1.0
    for p0, p1, half in ((ux0, ux1, 0.5 * np.asarray(cl)), (uy0, uy1, 0.5 * np.asarray(cw))):
        d = p1 - p0
        # a segment parallel to the slab gets a tiny slope: its entry/exit times go to -/+ huge when it lies
        # inside the slab and both to the same side (empty intersection) when it lies outside
        d = np.where(d == 0, 1e-12, d)
        ta = (-half - p0) / d
        tb = (half - p0) / d
        t0 = np.maximum(t0, np.minimum(ta, tb))
        t1 = np.minimum(t1, np.maximum(ta, tb))
    return t0 <= t1
