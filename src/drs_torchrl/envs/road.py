"""The drivable area of a scenario net: on-road tests, off-road distance and the AV road's lane index.

The drivable area is a set of oriented rectangles, one per straight lane piece open to passenger cars (contiguous
straight lanes of one edge merge into one rectangle; curved turning lanes inside junctions are left out: they bulge
past the straight lanes, and an AV on them could be trapped where the exit lanes are narrower). Built once per
net with ``sumolib`` (no SUMO process). :func:`driving_lane_widths` reads the widths of a route's driving lanes
(what :func:`~drs_torchrl.envs.scenarios.register_scenario` checks a scenario's declared lane width against).

Examples:
    >>> from drs_torchrl.envs.road import Road
    >>> from drs_torchrl.sumo_nets import net_path
    >>> road = Road.from_net(net_path("lveb"), av_edge="AB")
    >>> road.lane_width, len(road.lane_y)
    (3.2, 3)
    >>> road.on_road([20.0, 20.0], [-4.8, 30.0]).tolist()
    [True, False]
    >>> float(road.off_road_distance(20.0, 30.0)) > 0.0
    True
"""

from __future__ import annotations

import functools
import math
import os
import pathlib

import numpy as np

from drs_torchrl.envs._util import wrap

__all__ = ["Road", "driving_lane_widths", "RASTER_CELL", "RASTER_MARGIN"]

#: cell size (m) of the raster behind :meth:`Road.box_fits` (its answers are conservative by at most this much)
RASTER_CELL = 0.1
#: the raster covers the drivable area up to this far (m) beside the AV road's lanes
RASTER_MARGIN = 30.0


class Road:
    """Drivable area (rectangles ``[R, 5]``: cx, cy, heading, length, width) and the AV road's driving lanes.

    Args:
        rects: the drivable rectangles ``[R, 5]``.
        lane_y: y of the AV road's driving lanes at its start, right to left ``[L]``.
        lane_width: width of the AV road's lanes (m).

    Examples:
        >>> import numpy as np
        >>> road = Road(np.array([[0.0, 0.0, 0.0, 10.0, 4.0]]), lane_y=np.array([0.0]), lane_width=4.0)
        >>> road.on_road([0.0, 6.0], [0.0, 0.0]).tolist(), road.lane_index([1.0]).tolist()
        ([True, False], [0])
    """

    def __init__(self, rects: np.ndarray, lane_y: np.ndarray, lane_width: float) -> None:
        self.rects = r = np.asarray(rects, dtype=np.float64)
        self._fast = (r[:, 0], r[:, 1], np.cos(r[:, 2]), np.sin(r[:, 2]), 0.5 * r[:, 3] + 1e-9, 0.5 * r[:, 4] + 1e-9)
        self.lane_y = np.asarray(lane_y)
        self.lane_width = float(lane_width)
        self._rasters: dict = {}

    @classmethod
    def from_net(cls, net_file: str | pathlib.Path, av_edge: str, vclass: str = "passenger") -> "Road":
        """Read the drivable area of ``net_file`` (lanes that allow ``vclass``); the lanes of ``av_edge`` are the AV
        road's driving lanes."""
        import sumolib

        net = sumolib.net.readNet(str(net_file), withInternal=True)
        rects = []
        for edge in net.getEdges(withInternal=True):
            if edge.getFunction() in ("crossing", "walkingarea"):
                continue
            lanes = [ln for ln in edge.getLanes() if ln.allows(vclass)]
            if not lanes:
                continue
            shapes = [np.asarray(ln.getShape(), dtype=np.float64) for ln in lanes]
            idx = [ln.getIndex() for ln in lanes]
            straight = all(len(sh) == 2 for sh in shapes)
            if straight and idx == list(range(idx[0], idx[0] + len(idx))) and len(lanes) > 1:
                # contiguous straight lanes of one edge: one rectangle spanning all of them
                d = shapes[0][1] - shapes[0][0]
                h = math.atan2(d[1], d[0])
                nx, ny = -math.sin(h), math.cos(h)
                offs = [float((sh[0] - shapes[0][0]) @ (nx, ny)) for sh in shapes]
                wid = [ln.getWidth() for ln in lanes]
                lo = min(o - 0.5 * w_ for o, w_ in zip(offs, wid))
                hi = max(o + 0.5 * w_ for o, w_ in zip(offs, wid))
                mid = 0.5 * (shapes[0][0] + shapes[0][1]) + 0.5 * (lo + hi) * np.array([nx, ny])
                rects.append((mid[0], mid[1], h, float(np.hypot(*d)) + 0.5, hi - lo))
                continue
            for lane, shape in zip(lanes, shapes):
                seg = np.diff(shape, axis=0)
                heads = np.arctan2(seg[:, 1], seg[:, 0])
                if edge.getFunction() == "internal" and np.abs(wrap(heads - heads[0])).max() > 0.01:
                    continue  # a curved turning lane inside a junction (see the module doc)
                for p0, p1 in zip(shape[:-1], shape[1:]):
                    d = p1 - p0
                    ln = float(np.hypot(*d))
                    if ln < 1e-6:
                        continue
                    rects.append(((p0[0] + p1[0]) / 2, (p0[1] + p1[1]) / 2, math.atan2(d[1], d[0]), ln + 0.5, lane.getWidth()))
        first = [ln for ln in net.getEdge(av_edge).getLanes() if ln.allows(vclass)]
        lane_y = np.array([ln.getShape()[0][1] for ln in first])  # driving lanes of the AV road, right to left
        return cls(np.asarray(rects, dtype=np.float64), lane_y, float(first[0].getWidth()))

    def on_road(self, px, py) -> np.ndarray:
        """Whether points lie on a lane open to passenger cars (the drivable area)."""
        cx, cy, c, s, hl, hw = self._fast
        dx = np.asarray(px, dtype=np.float64)[..., None] - cx
        dy = np.asarray(py, dtype=np.float64)[..., None] - cy
        return ((np.abs(dx * c + dy * s) <= hl) & (np.abs(dy * c - dx * s) <= hw)).any(-1)

    def off_road_distance(self, px, py) -> np.ndarray:
        """Distance (m) of points to the drivable area: 0 exactly where :meth:`on_road` is True."""
        cx, cy, c, s, hl, hw = self._fast
        dx = np.asarray(px, dtype=np.float64)[..., None] - cx
        dy = np.asarray(py, dtype=np.float64)[..., None] - cy
        u = np.maximum(np.abs(dx * c + dy * s) - hl, 0.0)
        w = np.maximum(np.abs(dy * c - dx * s) - hw, 0.0)
        return np.sqrt(u * u + w * w).min(-1)

    def box_fits(self, s_lo, s_hi, u_lo, u_hi, heading: float = 0.0) -> np.ndarray:
        """Whether axis-aligned boxes of the road frame (``s`` along ``heading``, ``u`` to its left) lie wholly on the
        drivable area (conservative by at most :data:`RASTER_CELL` m, exact at the outer edges of an AV road along x:
        a raster of cells wholly inside a rectangle, summed once per heading, answers each box in O(1)). Boxes outside the raster (more than
        :data:`RASTER_MARGIN` m beside the lanes of an AV road along x) do not fit.

        Examples:
            >>> import numpy as np
            >>> road = Road(np.array([[50.0, 0.0, 0.0, 100.0, 6.4]]), lane_y=np.array([-1.6, 1.6]), lane_width=3.2)
            >>> road.box_fits(np.array([10.0, 10.0]), np.array([30.0, 30.0]), np.array([-3.0, 2.0]),
            ...               np.array([-1.0, 3.5])).tolist()  # the second box sticks out past y = 3.2
            [True, False]
        """
        key = round(float(heading), 9)
        ras = self._rasters.get(key)
        if ras is None:
            ras = self._rasters[key] = self._raster(float(heading))
        sat, s0, u0, ns, nu = ras
        h = RASTER_CELL
        # a box touching a cell's edge does not reach into the next cell (as on_road's tolerance)
        q = np.stack(np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (s_lo, s_hi, u_lo, u_hi))))
        q = (q - np.array([s0, s0, u0, u0]).reshape((4,) + (1,) * (q.ndim - 1))) * (1.0 / h)
        q += np.array([1e-6, -1e-6, 1e-6, -1e-6]).reshape((4,) + (1,) * (q.ndim - 2 + 1))
        i0, i1, j0, j1 = np.floor(q).astype(np.int64)
        inside = (i0 >= 0) & (j0 >= 0) & (i1 < ns) & (j1 < nu) & (i1 >= i0) & (j1 >= j0)
        a0, a1 = np.minimum(np.maximum(i0, 0), ns - 1), np.minimum(np.maximum(i1, 0), ns - 1) + 1
        b0, b1 = np.minimum(np.maximum(j0, 0), nu - 1), np.minimum(np.maximum(j1, 0), nu - 1) + 1
        count = sat[a1, b1] - sat[a0, b1] - sat[a1, b0] + sat[a0, b0]
        return inside & (count == (a1 - a0) * (b1 - b0))

    def _raster(self, heading: float):
        """The summed-area table of the drivable cells of the road frame at ``heading``: a cell counts when it lies
        wholly inside one rectangle (for a rectangle along or across the frame, exactly; else its centre inside the
        rectangle shrunk by the cell's circumradius). For a road along x the grid is aligned with the AV road's outer
        lane edges, so that the answers are exact there."""
        h, tol = RASTER_CELL, 1e-6
        c, sn = math.cos(heading), math.sin(heading)
        r = self.rects
        rs, ru = r[:, 0] * c + r[:, 1] * sn, -r[:, 0] * sn + r[:, 1] * c
        rel = r[:, 2] - heading
        rc, rsn = np.cos(rel), np.sin(rel)
        ext_s = 0.5 * (np.abs(rc) * r[:, 3] + np.abs(rsn) * r[:, 4])
        ext_u = 0.5 * (np.abs(rsn) * r[:, 3] + np.abs(rc) * r[:, 4])
        u_lo, u_hi = float((ru - ext_u).min()), float((ru + ext_u).max())
        if abs(sn) < 1e-9 and len(self.lane_y):  # a road along x: lane_y are the lanes' offsets in its frame (x c)
            lanes_u = self.lane_y * c
            u_lo, u_hi = max(u_lo, float(lanes_u.min()) - RASTER_MARGIN), min(u_hi, float(lanes_u.max()) + RASTER_MARGIN)
            edge = float(lanes_u.min()) - 0.5 * self.lane_width
            u_lo = edge - h * math.ceil((edge - u_lo) / h - tol)
        s0, u0 = float((rs - ext_s).min()) - h, u_lo - h
        ns = int(math.ceil((float((rs + ext_s).max()) + h - s0) / h))
        nu = max(int(math.ceil((u_hi + h - u0) / h)), 1)
        grid = np.zeros((ns, nu), dtype=bool)
        aligned = np.minimum(np.abs(rc), np.abs(rsn)) < 1e-9
        for k in range(len(r)):
            a0 = max(int((rs[k] - ext_s[k] - s0) / h), 0)
            a1 = min(int((rs[k] + ext_s[k] - s0) / h) + 1, ns)
            b0 = max(int((ru[k] - ext_u[k] - u0) / h), 0)
            b1 = min(int((ru[k] + ext_u[k] - u0) / h) + 1, nu)
            if a1 <= a0 or b1 <= b0:
                continue
            ds = (s0 + (np.arange(a0, a1) + 0.5) * h - rs[k])[:, None]
            du = (u0 + (np.arange(b0, b1) + 0.5) * h - ru[k])[None, :]
            if aligned[k]:  # the cell's extent inside the rectangle's
                inside = (np.abs(ds) + 0.5 * h <= ext_s[k] + tol) & (np.abs(du) + 0.5 * h <= ext_u[k] + tol)
            else:
                along, across = ds * rc[k] + du * rsn[k], du * rc[k] - ds * rsn[k]
                shrink = h / math.sqrt(2.0)
                inside = (np.abs(along) <= 0.5 * r[k, 3] - shrink) & (np.abs(across) <= 0.5 * r[k, 4] - shrink)
            grid[a0:a1, b0:b1] |= inside
        sat = np.zeros((ns + 1, nu + 1), dtype=np.int32)
        sat[1:, 1:] = grid.cumsum(0, dtype=np.int32).cumsum(1, dtype=np.int32)
        return sat, s0, u0, ns, nu

    def lane_index(self, y) -> np.ndarray:
        """Driving-lane index (0 = rightmost) of the AV road nearest to ``y``."""
        return np.abs(np.asarray(y)[..., None] - self.lane_y).argmin(-1)

    def lane_centre(self, lane) -> np.ndarray:
        """y of the centre of driving lane ``lane`` (clipped to the existing lanes)."""
        return self.lane_y[np.minimum(np.maximum(lane, 0), len(self.lane_y) - 1)]


def driving_lane_widths(net_file: str | pathlib.Path, edges, vclass: str = "passenger") -> dict[str, float]:
    """``{lane id: width (m)}`` of the lanes of ``edges`` that allow ``vclass`` (the driving lanes the env uses).

    Reads the lanes' ``width``, ``allow`` and ``disallow`` attributes with the standard library's XML parser and
    ``sumolib``'s rules (a lane without ``width`` is 3.2 m; ``disallow`` wins over ``allow``; neither allows
    every class), so it finds the lanes :meth:`Road.from_net` finds without importing ``sumolib`` (about 75 ms).
    Cached per net file (its path, size and modification time: a rebuilt net is read again), so checking a
    scenario at registration costs one parse of its net per process (under 1 ms for the shipped nets).

    Args:
        net_file: a SUMO ``.net.xml``.
        edges: edge ids (e.g. a scenario's ``av_edges``).
        vclass: the vehicle class whose lanes count.

    Raises:
        FileNotFoundError: ``net_file`` does not exist.
        ValueError: an edge is not in the net, or has no lane that allows ``vclass``.

    Examples:
        >>> from drs_torchrl.envs.road import driving_lane_widths
        >>> from drs_torchrl.sumo_nets import net_path
        >>> driving_lane_widths(net_path("rpc"), ["AB"])  # AB_0 is the parking strip (custom1 only)
        {'AB_1': 3.2, 'AB_2': 3.2}
    """
    path = pathlib.Path(net_file).resolve()
    st = os.stat(path)  # FileNotFoundError names the path
    return dict(_lane_widths(str(path), st.st_size, st.st_mtime_ns, tuple(edges), vclass))


def _allows(lane, vclass: str) -> bool:
    """Whether a ``<lane>`` element allows ``vclass`` (the rule of ``sumolib.net.lane.get_allowed``)."""
    allow, disallow = lane.get("allow"), lane.get("disallow")
    if disallow is not None:
        return disallow != "all" and vclass not in disallow.split()
    return allow is None or vclass in allow.split()


@functools.lru_cache(maxsize=64)
def _lane_widths(path: str, size: int, mtime_ns: int, edges: tuple[str, ...], vclass: str):
    from xml.etree import ElementTree

    found = {e.get("id"): e for e in ElementTree.parse(path).getroot().iterfind("edge")
             if e.get("function", "") == ""}  # the plain edges (no internal, crossing or walking-area ones)
    out = []
    for eid in edges:
        if eid not in found:
            raise ValueError(f"edge {eid!r} is not in the net {path}; its edges are {sorted(found)}")
        lanes = [(ln.get("id"), float(ln.get("width", 3.2))) for ln in found[eid].iterfind("lane")
                 if _allows(ln, vclass)]
        if not lanes:
            raise ValueError(f"edge {eid!r} of the net {path} has no lane that allows {vclass!r}")
        out += lanes
    return tuple(out)
