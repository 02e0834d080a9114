"""What the AVs observe and what the rewards need, computed from one :class:`~drs_torchrl.envs.world.World`.

* :func:`neighbour_features`: gap / relative speed to the nearest participant in each of six neighbour slots, the
  front gap of the following-distance reward and the leading obstacle of the avoidance reward.
* :func:`perception`: graph adjacency and what each AV senses (range + line of sight past parked vehicles; the
  union over the AVs for ``obs_mode="fused"``).
* :func:`graph_views`: the ego-centric graph views ``nodes``, ``adjacency``, ``node_mask``, ``kinematics``.
* :func:`conflicts`: the per-AV conflict the safety reward of the next transition is computed from.

All functions return values (no state).

Observations are ego-centric per AV (node 0 = the viewing AV, then the other AVs, BVs, pedestrians, then padding):

* ``nodes`` f32 ``[A, N, 24]``, every entry in ``[-1, 1]``: ``(x - x_ego)/100, (y - y_ego)/100`` (clipped),
  ``heading/pi`` (wrapped to ``[-pi, pi)``), ``speed/20`` (clipped), lane one-hot (3: the
  participant's driving lane counted from the right, lanes beyond the third map to the third; zeros off the driving
  lanes), type one-hot (AV, BV, pedestrian), then for vehicles ``(gap/50, clip((v_j - v)/20))`` to the nearest participant
  in each of front, rear, left-front, left-rear, right-front, right-rear within 50 m (defaults 1 and 0);
  pedestrians keep zeros there; then (beyond the paper's 22, see :class:`~drs_torchrl.contract.NodeFeat`) the
  longitudinal acceleration / 10 m/s^2 (clipped; vehicles: brake lights / V2V) and, for AVs, the lateral offset of
  the box centre from the centre of the nearest driving lane / lane width.
* ``adjacency`` f32 ``[A, N, N]``: 1 between participants at most ``SENSING_RANGE`` apart, and between all AVs (V2V);
  symmetric, **no self loops** (add them in the GCN).
* ``node_mask`` bool ``[A, N]``; ``kinematics`` f32 ``[A, N, KIN_FEATURES]`` (columns of :class:`~drs_torchrl.contract.Kin`,
  SI units, world frame); ``action_mask`` bool ``[A, 23]``.

Sensing: an AV perceives participants within ``SENSING_RANGE`` whose line of sight (centre to centre) is not blocked
by a parked vehicle's box. ``obs_mode="local"``: the own perception only; ``"fused"``: the union over all live AVs
(V2V), all live AVs always included.

Examples:
    >>> import numpy as np
    >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
    >>> w = np.zeros((2, KIN_FEATURES))
    >>> w[:, Kin.LENGTH], w[:, Kin.WIDTH], w[:, Kin.ON_ROAD] = 4.5, 1.8, 1.0
    >>> w[:, Kin.KIND] = NodeKind.AV, NodeKind.BV
    >>> w[1, Kin.X] = 24.5  # a BV 20 m (bumper to bumper) ahead
    >>> nb = neighbour_features(w, lane_width=3.2)
    >>> nb.features.shape, nb.front_gap.tolist(), nb.obstacle["gap"].tolist()
    ((2, 12), [20.0, inf], [20.0, inf])
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from drs_torchrl.contract import KIN_FEATURES, NODE_FEATURES, PAPER_NODE_FEATURES, PED_FEATURES, Kin, NodeFeat, NodeKind
from drs_torchrl.envs._util import clip, wrap
from drs_torchrl.geometry.boxes import segments_hit_boxes
from drs_torchrl.geometry.surrogate import swept_box_ttc

__all__ = [
    "SENSING_RANGE", "POS_SCALE", "SPEED_SCALE", "ACCEL_SCALE", "Neighbours", "neighbour_features", "perception",
    "graph_views", "conflicts",
]

#: sensing range (m): perception, adjacency and the neighbour features
SENSING_RANGE = 50.0
#: feature scales: relative positions by twice the sensing range (fused views reach past one AV's range), speeds
POS_SCALE, SPEED_SCALE, ACCEL_SCALE = 2.0 * SENSING_RANGE, 20.0, 10.0
_SIX = np.arange(6)


class Neighbours(NamedTuple):
    """Result of :func:`neighbour_features` (all rows of the world).

    Attributes:
        features: ``[M, 12]`` (``None`` with ``slots=False``) (gap / SENSING_RANGE, clipped dv / SPEED_SCALE) for front, rear, left-front, left-rear,
            right-front, right-rear (defaults 1 and 0).
        front_gap: ``[M]`` bumper gap (m) to the participant in front (``inf`` without one).
        obstacle: the leading obstacle of the avoidance reward, ``{"gap", "closing", "lat"}`` each ``[M]``.

    Examples:
        >>> import numpy as np
        >>> nb = neighbour_features(np.zeros((0, 11)), lane_width=3.2)  # nobody on the road
        >>> nb.features.shape, nb.front_gap.shape
        ((0, 12), (0,))
    """

    features: np.ndarray
    front_gap: np.ndarray
    obstacle: dict[str, np.ndarray]


def neighbour_features(w: np.ndarray, lane_width: float, n_rows: int | None = None, slots: bool = True,
                       group: np.ndarray | None = None) -> Neighbours:
    """Neighbour slots, front gap and leading obstacle of every participant of the kinematics ``w [M, K]``, or of
    its first ``n_rows`` rows only (against all participants; e.g. the live AVs, what the rewards read);
    ``slots=False`` leaves the six neighbour slots out (``features`` is then ``None``: the front gap and the
    obstacle alone, what the rewards read between the sub-steps of a decision). ``group`` ``[M]``: the world of each
    row when several worlds' rows are stacked (:class:`~drs_torchrl.envs.worlds.TiledSimulation`); a row's
    neighbours are then only rows of its world.

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
        >>> w = np.zeros((3, KIN_FEATURES))
        >>> w[:, Kin.LENGTH], w[:, Kin.WIDTH], w[:, Kin.ON_ROAD], w[:, Kin.X] = 4.5, 1.8, 1.0, (0.0, 24.5, 60.0)
        >>> full, first = neighbour_features(w, 3.2), neighbour_features(w, 3.2, n_rows=1)
        >>> first.features.shape, bool((first.features == full.features[:1]).all()), first.front_gap.tolist()
        ((1, 12), True, [20.0])
        >>> neighbour_features(w, 3.2, n_rows=1, slots=False).front_gap.tolist()
        [20.0]
    """
    m = len(w)
    n = m if n_rows is None else min(int(n_rows), m)
    if m == 0 or n == 0:  # nobody on the road / no rows asked for
        return Neighbours(np.zeros((0, 12)) if slots else None, np.zeros(0),
                          {"gap": np.zeros(0), "closing": np.zeros(0), "lat": np.zeros(0)})
    x, y, h, v, ln = w[:, Kin.X], w[:, Kin.Y], w[:, Kin.HEADING], w[:, Kin.SPEED], w[:, Kin.LENGTH]
    xr, yr, hr = x[:n, None], y[:n, None], h[:n, None]
    c, s = np.cos(hr), np.sin(hr)
    dx, dy = x[None, :] - xr, y[None, :] - yr
    lon = dx * c + dy * s
    lat = -dx * s + dy * c
    gap = np.abs(lon) - 0.5 * (ln[:n, None] + ln[None, :])
    lw = lane_width
    alat = np.abs(lat)
    cand = (w[:, Kin.ON_ROAD] > 0)[None, :] & ~np.eye(n, m, dtype=bool) & (gap < SENSING_RANGE)
    if group is not None:
        cand &= group[:n, None] == group[None, :]
    ok = cand & (alat < 1.5 * lw)
    ahead = lon > 0
    gap_c = clip(gap, 0.0, SENSING_RANGE)
    ar = np.arange(n)
    if slots:
        # neighbour category of every pair: 0 front, 1 rear, 2 left-front, 3 left-rear, 4 right-front, 5 right-rear
        side = np.where(alat < 0.5 * lw, 0, np.where(lat > 0, 1, 2))
        cat = 2 * side + (~ahead)
        dv = v[None, :] * np.cos(h[None, :] - hr) - v[:n, None]
        g6 = np.full((n, 6, m), np.inf)
        ri, ci = np.nonzero(ok)
        g6[ri, cat[ri, ci], ci] = gap_c[ri, ci]
        j = g6.argmin(2)  # [n, 6]
        best = g6[ar[:, None], _SIX[None, :], j]
        has = np.isfinite(best)
        feats = np.empty((n, 12))
        feats[:, 0::2] = np.where(has, best, SENSING_RANGE) / SENSING_RANGE
        feats[:, 1::2] = clip(np.where(has, dv[ar[:, None], j], 0.0) / SPEED_SCALE, -1.0, 1.0)
        j0, has0 = j[:, 0], has[:, 0]
    else:  # the front slot (category 0) alone
        gf = np.where(ok & ahead & (alat < 0.5 * lw), gap_c, np.inf)
        j0 = gf.argmin(1)
        has0 = np.isfinite(gf[ar, j0])
        feats = None
    front_gap = np.where(has0, np.maximum(gap[ar, j0], 0.0), np.inf)
    # leading obstacle (avoidance reward): nearest participant ahead overlapping the row's corridor
    wd = w[:, Kin.WIDTH]
    corridor = cand & ahead & (alat < 0.5 * (wd[:n, None] + wd[None, :]) + 0.5)
    g = np.where(corridor, gap_c, np.inf)
    jo = g.argmin(1)
    og = g[ar, jo]
    fin = np.isfinite(og)
    dvo = dv[ar, jo] if slots else v[jo] * np.cos(h[jo] - h[:n]) - v[:n]
    obstacle = {"gap": og, "closing": np.where(fin, -dvo, 0.0), "lat": np.where(fin, lat[ar, jo], 0.0)}
    return Neighbours(feats, front_gap, obstacle)


def perception(w: np.ndarray, n_live: int, parked: np.ndarray, obs_mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dist [M, M], adjacency [M, M], visible [n_live, M])`` of the world ``w`` whose first ``n_live`` rows are the
    live AVs: adjacency links participants at most ``SENSING_RANGE`` apart and all AVs (V2V), without self loops;
    an AV senses participants within range whose centre-to-centre line of sight no parked box blocks (``"local"``),
    or what any live AV senses (``"fused"``, all live AVs always included)."""
    na, m = n_live, len(w)
    x, y = w[:, Kin.X], w[:, Kin.Y]
    dist = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    adj = dist <= SENSING_RANGE
    adj[:na, :na] = True
    np.fill_diagonal(adj, False)
    sensed = dist[:na] <= SENSING_RANGE
    if parked.any() and na:
        pk = np.flatnonzero(parked)
        hit = segments_hit_boxes(
            x[:na, None, None], y[:na, None, None], x[None, :, None], y[None, :, None],
            x[pk][None, None], y[pk][None, None], w[pk, Kin.HEADING][None, None], w[pk, Kin.LENGTH][None, None],
            w[pk, Kin.WIDTH][None, None],
        )
        hit &= pk[None, None, :] != np.arange(m)[None, :, None]  # a box does not hide itself
        sensed &= ~hit.any(-1)
    if na:
        sensed[:, :na] |= np.eye(na, dtype=bool)
    if obs_mode == "fused" and na:
        vis = np.broadcast_to(sensed.any(0), (na, m)).copy()
        vis[:, :na] = True
    else:
        vis = sensed
    return dist, adj, vis


def node_features(w: np.ndarray, lane: np.ndarray, n_live: int, neighbour: np.ndarray, lane_offset: np.ndarray) -> np.ndarray:
    """The view-independent node features ``[M, NODE_FEATURES]`` (relative position columns 0, 1 left at 0);
    ``lane_offset`` is the live AVs' signed offset from their lane centre in lane widths ``[n_live]``."""
    m = len(w)
    kind = w[:, Kin.KIND].astype(np.int64)
    base = np.zeros((m, NODE_FEATURES))
    base[:, 2] = wrap(w[:, Kin.HEADING]) / np.pi
    base[:, 3] = clip(w[:, Kin.SPEED] / SPEED_SCALE, 0.0, 1.0)
    on_lane = lane >= 0
    base[np.flatnonzero(on_lane), 4 + clip(lane[on_lane], 0, 2)] = 1.0
    base[np.arange(m), 7 + clip(kind - 1, 0, 2)] = 1.0
    veh = kind != NodeKind.PED
    base[veh, PED_FEATURES:PAPER_NODE_FEATURES] = neighbour[veh]
    # beyond the paper: longitudinal acceleration (brake lights / V2V) and, for AVs, the lane-centre offset
    base[veh, NodeFeat.ACCEL] = clip(w[veh, Kin.ACCEL] / ACCEL_SCALE, -1.0, 1.0)
    if n_live:
        base[:n_live, NodeFeat.LANE_OFFSET] = clip(lane_offset, -1.0, 1.0)
    return base


def graph_views(w, base, dist, adj, vis, live, n_av: int, max_nodes: int, lane_centre) -> dict[str, np.ndarray]:
    """Gather one ego-centric view per live AV: ego first, then the other visible participants in world order (AVs,
    BVs, pedestrians), the nearest ones when a view overflows ``max_nodes``; rows of finished AVs stay zero.

    ``lane_centre`` is the y of each live AV's lane centre ``[n_live]`` (the kinematics' lateral offsets).
    """
    A, N, m, na = n_av, max_nodes, len(w), len(live)
    x, y = w[:, Kin.X], w[:, Kin.Y]
    nodes = np.zeros((A, N, NODE_FEATURES), dtype=np.float32)
    adjv = np.zeros((A, N, N), dtype=np.float32)
    nmask = np.zeros((A, N), dtype=bool)
    kin = np.zeros((A, N, KIN_FEATURES), dtype=np.float32)
    if na:
        big = m + 1
        key = np.where(vis, np.arange(m)[None, :], big).astype(np.float64)
        if vis.sum(1).max() > N:  # keep the nearest participants when a view overflows max_nodes
            order = np.argsort(np.where(vis, dist[:na], np.inf), axis=1, kind="stable")
            rank = np.empty_like(order)
            np.put_along_axis(rank, order, np.arange(m)[None, :].repeat(na, 0), axis=1)
            key = np.where(rank < N, key, big)
        key[np.arange(na), np.arange(na)] = -1
        g = np.argsort(key, axis=1, kind="stable")[:, :N]  # [na, <=N]
        valid = key[np.arange(na)[:, None], g] < big
        nn = g.shape[1]
        gi = np.where(valid, g, 0)
        feat = base[gi]  # [na, nn, NODE_FEATURES]
        ego = np.arange(na)
        feat[..., 0] = clip((x[gi] - x[ego][:, None]) / POS_SCALE, -1.0, 1.0)
        feat[..., 1] = clip((y[gi] - y[ego][:, None]) / POS_SCALE, -1.0, 1.0)
        feat *= valid[..., None]
        nodes[live, :nn] = feat
        a = adj[gi[:, :, None], gi[:, None, :]] & valid[:, :, None] & valid[:, None, :]
        adjv[live, :nn, :nn] = a
        nmask[live, :nn] = valid
        k = w[gi].copy()
        k[..., Kin.LAT_OFFSET] = k[..., Kin.Y] - lane_centre[:, None]
        k[:, 0, Kin.LAT_OFFSET] = 0.0
        k *= valid[..., None]
        kin[live, :nn] = k
    return {"nodes": nodes, "adjacency": adjv, "node_mask": nmask, "kinematics": kin}


def conflicts(w: np.ndarray, n_live: int, live: np.ndarray, n_av: int, safety_kind: str, obstacle=None,
              ttc: bool = False) -> dict[str, np.ndarray]:
    """The conflict of each AV the safety reward needs (ground truth, not the view), ``{"ttc", "gap", "closing",
    "lat"}`` each ``[n_av]`` (defaults inf, inf, 0, 0).

    ``"avoid"``: the leading ``obstacle`` of :func:`neighbour_features`. ``"brake"`` (only with ``ttc=True``: the
    search runs only when an AV brakes): the participant within ``SENSING_RANGE`` with the smallest swept-box TTC
    (:func:`~drs_torchrl.geometry.swept_box_ttc`).
    """
    A, na = n_av, n_live
    out = {"ttc": np.full(A, np.inf), "gap": np.full(A, np.inf), "closing": np.zeros(A), "lat": np.zeros(A)}
    rows = live
    if not na or len(w) < 2:
        return out
    if safety_kind == "avoid":
        for k in ("gap", "closing", "lat"):
            out[k][rows] = obstacle[k][:na]
        return out
    if not ttc:
        return out
    d = np.hypot(w[:na, None, Kin.X] - w[None, :, Kin.X], w[:na, None, Kin.Y] - w[None, :, Kin.Y])
    if not (d[:, na:] <= SENSING_RANGE).any() and na < 2:
        return out
    t = torch.from_numpy(w)
    e, o = t[:na, None], t[None, :]
    tt_ = swept_box_ttc(
        e[..., Kin.X], e[..., Kin.Y], e[..., Kin.HEADING], e[..., Kin.SPEED], e[..., Kin.LENGTH], e[..., Kin.WIDTH],
        o[..., Kin.X], o[..., Kin.Y], o[..., Kin.HEADING], o[..., Kin.SPEED], o[..., Kin.LENGTH], o[..., Kin.WIDTH],
    ).numpy()
    tt_[np.arange(na), np.arange(na)] = np.inf
    tt_[d > SENSING_RANGE] = np.inf
    j = tt_.argmin(1)
    tt = tt_[np.arange(na), j]
    ex, ey, eh, ev, el = (w[:na, c] for c in (Kin.X, Kin.Y, Kin.HEADING, Kin.SPEED, Kin.LENGTH))
    dx, dy = w[j, Kin.X] - ex, w[j, Kin.Y] - ey
    lon = dx * np.cos(eh) + dy * np.sin(eh)
    lat = -dx * np.sin(eh) + dy * np.cos(eh)
    out["ttc"][rows] = tt
    out["gap"][rows] = np.maximum(np.abs(lon) - 0.5 * (el + w[j, Kin.LENGTH]), 0.0)
    out["closing"][rows] = ev - w[j, Kin.SPEED] * np.cos(w[j, Kin.HEADING] - eh)
    out["lat"][rows] = lat
    return out
