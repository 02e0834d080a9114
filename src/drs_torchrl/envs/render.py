"""Top-down matplotlib rendering of a MASCS scene: road from the SUMO net, participants as oriented boxes.

The road (vehicle lanes, parking strips, sidewalks, crossings, walking areas and junction areas) is read from the
``.net.xml`` with sumolib and drawn once per renderer; each frame then only redraws the participants (oriented
boxes coloured by kind, a heading tick, AV labels) and, optionally, their trajectories over the episode. Frames
have a fixed pixel size so that they can be stacked into videos.

The participant records are those of :meth:`drs_torchrl.envs.core.MASCSSimulation.participants` (its
``{"participants": {...}, ...}`` wrapper is accepted as is): a mapping from participant id to a mapping with ``kind``
(:class:`~drs_torchrl.contract.NodeKind` code or name, e.g. ``2`` or ``"BV"``), ``x``, ``y`` (box centre, m),
``heading`` (rad, counter-clockwise from +x), ``length`` and ``width`` (m), and optionally ``parked`` (bool).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from drs_torchrl.contract import NodeKind

__all__ = [
    "KIND_COLOURS",
    "PARKED_COLOUR",
    "TopDownRenderer",
    "box_corners",
    "participant_colour",
    "render_rgb",
    "save_png",
]

#: Fill colour of each participant kind (RGB hex); tests and docs rely on these being distinct.
KIND_COLOURS: dict[int, str] = {
    int(NodeKind.AV): "#1f5fd6",
    int(NodeKind.BV): "#f28e1c",
    int(NodeKind.PED): "#d62728",
}
#: Fill colour of parked vehicles (BVs with ``parked=True``).
PARKED_COLOUR = "#b8926a"
_KIND_LABELS = {int(NodeKind.AV): "AV", int(NodeKind.BV): "background vehicle", int(NodeKind.PED): "pedestrian"}
_KIND_ALIASES = {
    "av": NodeKind.AV,
    "ego": NodeKind.AV,
    "bv": NodeKind.BV,
    "vehicle": NodeKind.BV,
    "parked": NodeKind.BV,
    "ped": NodeKind.PED,
    "pedestrian": NodeKind.PED,
    "person": NodeKind.PED,
}
_ROAD = {
    "background": "#e4ebdc",
    "vehicle": "#4d4d4d",
    "parking": "#6f6f6f",
    "walk": "#c9c9c4",
    "crossing": "#f2f2f2",
    "junction": "#4d4d4d",
    "marking": "#ffffff",
}
_MIN_DRAW_SIZE = 0.9  # m: pedestrians are drawn at least this big so that they stay visible


def _kind_code(kind: Any) -> int:
    if isinstance(kind, str):
        try:
            return int(_KIND_ALIASES[kind.lower()])
        except KeyError:
            raise ValueError(f"Unknown participant kind {kind!r}; expected one of {sorted(_KIND_ALIASES)} or a NodeKind code.") from None
    code = int(kind)
    if code not in KIND_COLOURS:
        raise ValueError(f"Unknown participant kind code {code}; expected one of {sorted(KIND_COLOURS)} (contract.NodeKind).")
    return code


def participant_colour(record: Mapping[str, Any]) -> str:
    """Fill colour (hex) of one participant record: :data:`PARKED_COLOUR` if parked, else its kind's colour.

    Examples:
        >>> participant_colour({"kind": "BV", "parked": True}) == PARKED_COLOUR
        True
    """
    return PARKED_COLOUR if bool(record.get("parked", False)) else KIND_COLOURS[_kind_code(record["kind"])]


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Corners ``[P, 4, 2]`` of oriented boxes (centre, heading rad CCW from +x, length along the heading).

    Examples:
        >>> import numpy as np
        >>> box_corners(np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([4.0]), np.array([2.0]))[0]
        array([[ 2.,  1.],
               [-2.,  1.],
               [-2., -1.],
               [ 2., -1.]])
    """
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = 0.5 * np.asarray(length, float), 0.5 * np.asarray(width, float)
    local = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])  # front-left, rear-left, rear-right, front-right
    lx = local[None, :, 0] * hl[:, None]
    ly = local[None, :, 1] * hw[:, None]
    xs = np.asarray(x, float)[:, None] + lx * c[:, None] - ly * s[:, None]
    ys = np.asarray(y, float)[:, None] + lx * s[:, None] + ly * c[:, None]
    return np.stack([xs, ys], axis=-1)


def _offset_polyline(shape: np.ndarray, half_width: float) -> np.ndarray:
    """Polygon of a lane: its centre line offset by +-half_width (vertex normals averaged over adjacent segments)."""
    seg = np.diff(shape, axis=0)
    seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
    normals = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    vert = np.vstack([normals[:1], normals[:-1] + normals[1:], normals[-1:]])
    vert /= np.maximum(np.linalg.norm(vert, axis=1, keepdims=True), 1e-9)
    left = shape + half_width * vert
    right = shape - half_width * vert
    return np.vstack([left, right[::-1]])


def _unwrap(participants: Mapping[str, Any]) -> Mapping[str, Mapping[str, Any]]:
    """Accept both ``{id: record}`` and the core's ``{"participants": {id: record}, "t": ..., ...}``."""
    inner = participants.get("participants") if isinstance(participants, Mapping) else None
    return inner if isinstance(inner, Mapping) else participants


def _participant_arrays(participants: Mapping[str, Mapping[str, Any]]) -> dict[str, np.ndarray]:
    ids = list(participants)
    rec = [participants[i] for i in ids]
    return {
        "ids": np.array(ids, dtype=object),
        "kind": np.array([_kind_code(r["kind"]) for r in rec], dtype=np.int64),
        "x": np.array([float(r["x"]) for r in rec]),
        "y": np.array([float(r["y"]) for r in rec]),
        "heading": np.array([float(r["heading"]) for r in rec]),
        "length": np.array([float(r["length"]) for r in rec]),
        "width": np.array([float(r["width"]) for r in rec]),
        "parked": np.array([bool(r.get("parked", False)) for r in rec], dtype=bool),
    }


class TopDownRenderer:
    """Draws frames of one SUMO net; keeps the road artists and the trajectories recorded so far.

    Args:
        net_file: the scenario's ``.net.xml``.
        size: frame size in pixels ``(width, height)``; every frame of a renderer has this size.
        dpi: matplotlib resolution (only scales line widths and fonts relative to the frame).
        margin: metres of road shown around the participants and trajectories when ``bounds`` is not given.
        bounds: fixed view ``(xmin, ymin, xmax, ymax)`` in metres; by default each frame fits the participants.
        title: text drawn in the top-left corner of every frame (e.g. the scenario name).

    Examples:
        >>> from drs_torchrl.envs.render import TopDownRenderer
        >>> from drs_torchrl.sumo_nets.build import net_path
        >>> r = TopDownRenderer(net_path("lveb"), size=(400, 160))
        >>> scene = {"av_0": {"kind": 1, "x": 20.0, "y": -4.8, "heading": 0.0, "length": 5.0, "width": 1.8},
        ...          "bv_0": {"kind": 2, "x": 35.0, "y": -4.8, "heading": 0.0, "length": 5.0, "width": 1.8}}
        >>> r.record(scene)
        >>> r.draw(scene).shape
        (160, 400, 3)
        >>> r.close()
    """

    def __init__(
        self,
        net_file: str | Path,
        *,
        size: tuple[int, int] = (1200, 450),
        dpi: int = 100,
        margin: float = 15.0,
        bounds: tuple[float, float, float, float] | None = None,
        title: str | None = None,
    ) -> None:
        import sumolib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        net_file = Path(net_file)
        if not net_file.is_file():
            raise FileNotFoundError(f"SUMO net {net_file} does not exist; build the nets with `python -m drs_torchrl.sumo_nets.build`.")
        width_px, height_px = int(size[0]), int(size[1])
        if width_px < 16 or height_px < 16:
            raise ValueError(f"size={size} is too small: give at least 16 x 16 pixels.")
        self.net_file = net_file
        self.size = (width_px, height_px)
        self.margin = float(margin)
        self.bounds = bounds
        self.title = title
        self._net = sumolib.net.readNet(str(net_file), withInternal=True, withPedestrianConnections=True)
        self._fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi, facecolor=_ROAD["background"])
        self._canvas = FigureCanvasAgg(self._fig)
        self._ax = self._fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self._ax.set_facecolor(_ROAD["background"])
        self._ax.set_axis_off()
        self._ax.set_aspect("equal", adjustable="datalim")
        self._draw_road()
        self._dynamic: list[Any] = []
        self._trajectories: dict[str, list[tuple[float, float]]] = {}
        self._traj_kind: dict[str, int] = {}

    # ------------------------------------------------------------------ road
    def _draw_road(self) -> None:
        from matplotlib.collections import LineCollection, PolyCollection

        polys: dict[str, list[np.ndarray]] = {k: [] for k in ("junction", "vehicle", "parking", "walk", "crossing")}
        markings: list[np.ndarray] = []
        for node in self._net.getNodes():
            shape = np.asarray(node.getShape(), float)
            if len(shape) >= 3:
                polys["junction"].append(shape)
        for edge in self._net.getEdges(withInternal=True):
            function = edge.getFunction()
            lanes = edge.getLanes()
            vehicle_lanes = []
            for lane in lanes:
                shape = np.asarray(lane.getShape(), float)
                if len(shape) < 2:
                    continue
                allowed = set(lane.getPermissions())
                if function == "walkingarea":
                    polys["walk"].append(shape)
                    continue
                poly = _offset_polyline(shape, 0.5 * lane.getWidth())
                if function == "crossing":
                    polys["crossing"].append(poly)
                elif allowed == {"pedestrian"}:
                    polys["walk"].append(poly)
                elif "passenger" in allowed:
                    polys["vehicle"].append(poly)
                    vehicle_lanes.append((shape, lane.getWidth()))
                else:
                    polys["parking"].append(poly)
            if function != "internal":
                # dashed separators between neighbouring vehicle lanes (lanes are ordered right to left)
                for shape, width in vehicle_lanes[:-1]:
                    markings.append(_offset_polyline(shape, 0.5 * width)[: len(shape)])
        order = ("junction", "walk", "parking", "vehicle", "crossing")
        for z, key in enumerate(order):
            if polys[key]:
                coll = PolyCollection(
                    polys[key],
                    facecolors=_ROAD[key],
                    edgecolors="#bbbbbb" if key == "crossing" else "none",
                    hatch="||" if key == "crossing" else None,
                    linewidths=0.3,
                    zorder=z,
                )
                self._ax.add_collection(coll)
        if markings:
            self._ax.add_collection(
                LineCollection(markings, colors=_ROAD["marking"], linewidths=0.8, linestyles=(0, (4, 6)), zorder=len(order))
            )
        (xmin, ymin), (xmax, ymax) = self._net.getBBoxXY()
        self._net_bounds = (xmin, ymin, xmax, ymax)

    # ------------------------------------------------------------------ trajectories
    def reset(self) -> None:
        """Forget the recorded trajectories (call at the start of an episode)."""
        self._trajectories.clear()
        self._traj_kind.clear()

    def record(self, participants: Mapping[str, Mapping[str, Any]]) -> None:
        """Append the current centre of every participant to its trajectory."""
        participants = _unwrap(participants)
        for pid, rec in participants.items():
            self._trajectories.setdefault(pid, []).append((float(rec["x"]), float(rec["y"])))
            self._traj_kind[pid] = _kind_code(rec["kind"])

    def load_trajectories(self, trajectories: Mapping[str, Any], kinds: Mapping[str, Any]) -> None:
        """Replace the recorded trajectories: id -> ``[T, 2]`` centres, with each id's kind in ``kinds``."""
        self.reset()
        for pid, pts in trajectories.items():
            arr = np.asarray(pts, float)
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise ValueError(f"trajectory of {pid!r} has shape {arr.shape}; expected [T, 2] (x, y) centres.")
            if pid not in kinds:
                raise KeyError(f"no kind given for trajectory {pid!r}; pass kinds={{id: kind}} for every trajectory.")
            self._trajectories[pid] = [tuple(p) for p in arr]
            self._traj_kind[pid] = _kind_code(kinds[pid])

    @property
    def trajectory_kinds(self) -> dict[str, int]:
        """Kind code of every recorded trajectory."""
        return dict(self._traj_kind)

    @property
    def trajectories(self) -> dict[str, np.ndarray]:
        """Recorded trajectories: participant id -> ``[T, 2]`` centres."""
        return {pid: np.asarray(pts) for pid, pts in self._trajectories.items()}

    # ------------------------------------------------------------------ frames
    def draw(
        self,
        participants: Mapping[str, Mapping[str, Any]],
        *,
        trajectories: bool = True,
        title: str | None = None,
    ) -> np.ndarray:
        """Render one frame and return it as an RGB array ``[H, W, 3]`` uint8."""
        self._draw_dynamic(participants, trajectories=trajectories, title=title)
        self._canvas.draw()
        return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()

    def save(
        self,
        path: str | Path,
        participants: Mapping[str, Mapping[str, Any]],
        *,
        trajectories: bool = True,
        title: str | None = None,
    ) -> Path:
        """Render one frame and write it as a PNG (parent folders are created). Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._draw_dynamic(participants, trajectories=trajectories, title=title)
        self._fig.savefig(path, format="png", facecolor=self._fig.get_facecolor())
        return path

    def data_to_pixel(self, x: float, y: float) -> tuple[int, int]:
        """Pixel ``(row, col)`` of world point ``(x, y)`` in the last frame drawn."""
        px, py = self._ax.transData.transform((x, y))
        return int(round(self.size[1] - py)), int(round(px))

    def close(self) -> None:
        self._fig.clear()

    def _draw_dynamic(self, participants: Mapping[str, Mapping[str, Any]], *, trajectories: bool, title: str | None) -> None:
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.patches import Patch

        participants = _unwrap(participants)
        for artist in self._dynamic:
            artist.remove()
        self._dynamic = []
        ax = self._ax
        base_z = 10
        pts_for_view: list[np.ndarray] = []
        if trajectories and self._trajectories:
            for is_av in (False, True):  # AV trajectories drawn last (on top) and thicker
                lines, colours = [], []
                for pid, pts in self._trajectories.items():
                    if (self._traj_kind[pid] == int(NodeKind.AV)) != is_av:
                        continue
                    arr = np.asarray(pts)
                    pts_for_view.append(arr)
                    if len(arr) >= 2:
                        lines.append(arr)
                        colours.append(KIND_COLOURS[self._traj_kind[pid]])
                if lines:
                    coll = LineCollection(lines, colors=colours, linewidths=2.0 if is_av else 1.2, alpha=0.8,
                                          zorder=base_z + (0.5 if is_av else 0))
                    ax.add_collection(coll)
                    self._dynamic.append(coll)
        kinds_present: list[int] = []
        any_parked = False
        if participants:
            p = _participant_arrays(participants)
            draw_len = np.maximum(p["length"], _MIN_DRAW_SIZE)
            draw_wid = np.maximum(p["width"], _MIN_DRAW_SIZE)
            corners = box_corners(p["x"], p["y"], p["heading"], draw_len, draw_wid)
            pts_for_view.append(corners.reshape(-1, 2))
            colours = [PARKED_COLOUR if parked else KIND_COLOURS[k] for k, parked in zip(p["kind"], p["parked"])]
            boxes = PolyCollection(list(corners), facecolors=colours, edgecolors="#111111", linewidths=0.4, zorder=base_z + 1)
            ax.add_collection(boxes)
            self._dynamic.append(boxes)
            # heading ticks on vehicles: from the centre to the middle of the front edge
            veh = p["kind"] != int(NodeKind.PED)
            if veh.any():
                front = 0.5 * (corners[veh, 0] + corners[veh, 3])
                centre = np.stack([p["x"][veh], p["y"][veh]], axis=1)
                ticks = LineCollection(np.stack([0.5 * (centre + front), front], axis=1), colors="#111111", linewidths=1.0, zorder=base_z + 2)
                ax.add_collection(ticks)
                self._dynamic.append(ticks)
            for pid, kind, x, y, w in zip(p["ids"], p["kind"], p["x"], p["y"], draw_wid):
                if kind == int(NodeKind.AV):
                    txt = ax.text(x, y + 0.6 * w + 0.8, str(pid), ha="center", va="bottom", fontsize=7, color=KIND_COLOURS[kind], zorder=base_z + 3,
                                  bbox={"facecolor": "white", "alpha": 0.75, "edgecolor": "none", "pad": 1.0})
                    self._dynamic.append(txt)
            kinds_present = sorted(set(int(k) for k in p["kind"][~p["parked"]]))
            any_parked = bool(p["parked"].any())
        if participants:
            handles = [Patch(facecolor=KIND_COLOURS[k], edgecolor="#111111", label=_KIND_LABELS[k]) for k in kinds_present]
            if any_parked:
                handles.append(Patch(facecolor=PARKED_COLOUR, edgecolor="#111111", label="parked vehicle"))
            leg = ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.85)
            self._dynamic.append(leg)
        text = title if title is not None else self.title
        if text:
            t = ax.text(0.01, 0.98, text, transform=ax.transAxes, ha="left", va="top", fontsize=8, zorder=base_z + 4,
                        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
            self._dynamic.append(t)
        self._set_view(pts_for_view)

    def _set_view(self, pts: list[np.ndarray]) -> None:
        if self.bounds is not None:
            xmin, ymin, xmax, ymax = self.bounds
        elif pts:
            allpts = np.vstack(pts)
            xmin, ymin = allpts.min(axis=0) - self.margin
            xmax, ymax = allpts.max(axis=0) + self.margin
        else:
            xmin, ymin, xmax, ymax = self._net_bounds
        # equal aspect at a fixed frame size: grow the short side of the view around its centre
        w, h = max(xmax - xmin, 1.0), max(ymax - ymin, 1.0)
        target = self.size[0] / self.size[1]
        if w / h < target:
            w = h * target
        else:
            h = w / target
        cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
        self._ax.set_xlim(cx - 0.5 * w, cx + 0.5 * w)
        self._ax.set_ylim(cy - 0.5 * h, cy + 0.5 * h)


def render_rgb(
    net_file: str | Path,
    participants: Mapping[str, Mapping[str, Any]],
    trajectories: Mapping[str, np.ndarray] | None = None,
    kinds: Mapping[str, Any] | None = None,
    **renderer_kwargs: Any,
) -> np.ndarray:
    """One-shot RGB frame ``[H, W, 3]`` uint8 of ``participants`` and optional id -> ``[T, 2]`` trajectories.

    ``kinds`` gives the kind of trajectories whose participant is no longer in ``participants``.
    """
    participants = _unwrap(participants)
    renderer = TopDownRenderer(net_file, **renderer_kwargs)
    try:
        _load_trajectories(renderer, participants, trajectories, kinds)
        return renderer.draw(participants, trajectories=trajectories is not None)
    finally:
        renderer.close()


def save_png(
    path: str | Path,
    net_file: str | Path,
    participants: Mapping[str, Mapping[str, Any]],
    trajectories: Mapping[str, np.ndarray] | None = None,
    kinds: Mapping[str, Any] | None = None,
    **renderer_kwargs: Any,
) -> Path:
    """One-shot PNG of ``participants`` (and optional trajectories) written to ``path``; returns the path."""
    participants = _unwrap(participants)
    title = renderer_kwargs.pop("title", None)
    renderer = TopDownRenderer(net_file, title=title, **renderer_kwargs)
    try:
        _load_trajectories(renderer, participants, trajectories, kinds)
        return renderer.save(path, participants, trajectories=trajectories is not None)
    finally:
        renderer.close()


def _load_trajectories(renderer: TopDownRenderer, participants: Mapping[str, Mapping[str, Any]],
                       trajectories: Mapping[str, np.ndarray] | None, kinds: Mapping[str, Any] | None) -> None:
    if not trajectories:
        return
    all_kinds = {pid: rec["kind"] for pid, rec in participants.items()}
    all_kinds.update(kinds or {})
    renderer.load_trajectories(trajectories, all_kinds)
