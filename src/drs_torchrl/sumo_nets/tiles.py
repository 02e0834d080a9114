"""K disjoint copies ("worlds") of a scenario's net in one SUMO net, for many worlds in one SUMO process (issue 27).

:func:`tiled_net` builds, with SUMO's own netconvert, one ``.net.xml`` holding ``k`` copies of a net: world ``w``
has every edge and junction id prefixed with ``w<w>_`` (internal lanes ``:w<w>_C_0_0``) and every coordinate
shifted by ``(0, w * spacing)``. Each copy is written as plain XML by ``netconvert -s NET --prefix w<w>_ --offset.y
DY``; one more netconvert merges the ``k`` plain-XML sets into the tiled net with the scenario's netconvert options
(walking areas for IJ). The scenario's additional files are tiled alongside: vehicle / pedestrian types are shared
by every world (kept as they are), routes are copied per world with prefixed ids and edges (``r_main`` of world 3 is
``w3_r_main`` over ``w3_WC w3_CE``).

The result is cached under a user cache folder (default ``~/.cache/drs_torchrl/tiles``, or
``$XDG_CACHE_HOME/drs_torchrl/tiles``, or ``$DRS_TORCHRL_TILE_CACHE``; ``cache_dir=`` overrides them all), keyed by
a hash of the net's bytes, the additional files' bytes, ``k``, the spacing, the netconvert options and the SUMO
version, so a second call with the same inputs runs no netconvert. Nothing is written inside the package and
nothing is downloaded.

Examples:
    >>> import shutil, tempfile
    >>> from drs_torchrl.sumo_nets.tiles import tiled_net
    >>> cache = tempfile.mkdtemp()
    >>> tn = tiled_net("lveb", 3, cache_dir=cache)
    >>> tn.k, tn.spacing, tn.offsets[2], tn.prefix(2) + "AB", tn.world_id(1, ":A_0_0")
    (3, 1100.0, (0.0, 2200.0), 'w2_AB', ':w1_A_0_0')
    >>> [p.name for p in tn.additional_files], tn.cached
    (['vtypes.add.xml', 'lveb.add.xml'], False)
    >>> tiled_net("lveb", 3, cache_dir=cache).cached  # the same inputs: read from the cache, no netconvert
    True
    >>> tn.world_of(120.0, 2195.2), tn.world_of(120.0, 600.0)  # a point between two worlds belongs to none
    (2, -1)
    >>> shutil.rmtree(cache)
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pathlib
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass

__all__ = ["TiledNet", "tiled_net", "world_prefix", "default_cache_dir", "net_bounds", "MIN_GAP", "DEFAULT_GAP"]

#: default free gap (m) in y between the bounding boxes of two neighbouring worlds
DEFAULT_GAP = 1000.0
#: smallest gap (m) :func:`tiled_net` accepts: far beyond the distance at which ``moveToXY`` maps a vehicle to a lane
MIN_GAP = 200.0
#: bump when the layout of a cache entry changes
_FORMAT = 1
#: additional-file elements shared by every world (written once, ids unchanged)
_SHARED = {"vType", "vTypeDistribution"}
#: netconvert runs of this process (the tests read it to tell a cache hit from a build)
netconvert_runs = 0


def world_prefix(w: int) -> str:
    """The id prefix of world ``w``: ``"w<w>_"`` (internal ids keep their leading ``:``: ``:w<w>_C_0_0``).

    Examples:
        >>> world_prefix(0), world_prefix(12)
        ('w0_', 'w12_')
    """
    return f"w{int(w)}_"


def default_cache_dir() -> pathlib.Path:
    """Where tiled nets are cached: ``$DRS_TORCHRL_TILE_CACHE``, else ``$XDG_CACHE_HOME/drs_torchrl/tiles``, else
    ``~/.cache/drs_torchrl/tiles``."""
    env = os.environ.get("DRS_TORCHRL_TILE_CACHE")
    if env:
        return pathlib.Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME")
    return (pathlib.Path(base).expanduser() if base else pathlib.Path.home() / ".cache") / "drs_torchrl" / "tiles"


def net_bounds(net_file: str | pathlib.Path) -> tuple[float, float, float, float]:
    """``(xmin, ymin, xmax, ymax)`` of every lane and junction shape of a ``.net.xml`` (wider than the net's
    ``convBoundary``, which holds only the node positions: LVEB's lanes lie at y < 0 of its nodes' y = 0)."""
    xs, ys = [], []
    for _, el in ET.iterparse(str(net_file)):
        if el.tag in ("lane", "junction", "crossing", "walkingArea") and el.get("shape"):
            for pt in el.get("shape").split():
                x, y = pt.split(",")[:2]
                xs.append(float(x))
                ys.append(float(y))
    if not xs:
        raise ValueError(f"{net_file} has no lane or junction shapes: not a SUMO .net.xml?")
    return min(xs), min(ys), max(xs), max(ys)


@dataclass(frozen=True)
class TiledNet:
    """One net of ``k`` disjoint worlds (see the module doc).

    Attributes:
        net_file: the tiled ``.net.xml``.
        additional_files: the additionals to load with it (shared types first, then the tiled routes), in the order
            of the scenario's own.
        k: number of worlds.
        spacing: y distance (m) between the origins of neighbouring worlds.
        offsets: ``(dx, dy)`` of each world: add it to a world-0 coordinate to get world ``w``'s.
        bounds: ``(xmin, ymin, xmax, ymax)`` of world 0 (its lane and junction shapes); world ``w``'s is shifted by
            ``offsets[w]``.
        source: the net the worlds are copies of.
        cached: True when this call found the net in the cache (no netconvert run).
    """

    net_file: pathlib.Path
    additional_files: tuple[pathlib.Path, ...]
    k: int
    spacing: float
    offsets: tuple[tuple[float, float], ...]
    bounds: tuple[float, float, float, float]
    source: pathlib.Path
    cached: bool = False

    @staticmethod
    def prefix(w: int) -> str:
        """The id prefix of world ``w`` (:func:`world_prefix`)."""
        return world_prefix(w)

    def world_id(self, w: int, sumo_id: str) -> str:
        """World ``w``'s id of a world-0-free id of the source net (edge, lane, junction, route; ``:``-internal
        ids get the prefix after the colon)."""
        if not 0 <= int(w) < self.k:
            raise ValueError(f"world {w} is outside 0..{self.k - 1} of this {self.k}-world net")
        p = world_prefix(w)
        return ":" + p + sumo_id[1:] if sumo_id.startswith(":") else p + sumo_id

    def world_bounds(self, w: int) -> tuple[float, float, float, float]:
        """World ``w``'s bounding box ``(xmin, ymin, xmax, ymax)``."""
        dx, dy = self.offsets[w]
        x0, y0, x1, y1 = self.bounds
        return x0 + dx, y0 + dy, x1 + dx, y1 + dy

    def world_of(self, x: float, y: float, margin: float = 0.0) -> int:
        """The world whose bounding box (grown by ``margin`` m) holds ``(x, y)``; -1 when none does."""
        x0, y0, x1, y1 = self.bounds
        w = int(round((y - 0.5 * (y0 + y1)) / self.spacing)) if self.spacing > 0 else 0
        if 0 <= w < self.k:
            bx0, by0, bx1, by1 = self.world_bounds(w)
            if bx0 - margin <= x <= bx1 + margin and by0 - margin <= y <= by1 + margin:
                return w
        return -1


def _netconvert() -> pathlib.Path:
    import sumo

    exe = pathlib.Path(sumo.SUMO_HOME) / "bin" / "netconvert"
    if not exe.exists():
        raise FileNotFoundError(f"netconvert not found at {exe}; install the 'eclipse-sumo' pip package")
    return exe


def _sumo_version() -> str:
    try:
        from importlib.metadata import version

        return version("eclipse-sumo")
    except Exception:  # noqa: BLE001 - no distribution metadata: the binary's own banner
        out = subprocess.run([str(_netconvert()), "--version"], capture_output=True, text=True).stdout
        return out.splitlines()[0] if out else "unknown"


def _run(cmd: list[str], what: str) -> None:
    global netconvert_runs
    netconvert_runs += 1
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(_netconvert().parents[1]))
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed ({what}, rc={res.returncode}):\n{res.stderr[-2000:]}")


def _resolve(scenario_or_net, additional_files):
    """``(net file, additional files, netconvert options, label)`` of a scenario name or a net path."""
    p = pathlib.Path(scenario_or_net)
    if isinstance(scenario_or_net, str) and not scenario_or_net.endswith(".xml") and p.parent == pathlib.Path("."):
        from drs_torchrl.envs.scenarios import get_scenario, scenario_names

        if scenario_or_net not in scenario_names():
            raise ValueError(f"unknown scenario {scenario_or_net!r}; expected one of {sorted(scenario_names())} "
                             "or the path of a .net.xml")
        spec = get_scenario(scenario_or_net)
        net, adds, opts, label = spec.net_file, spec.additional_files, tuple(spec.netconvert_options), spec.name
    else:
        net, adds, opts, label = p, (), None, p.name.split(".")[0]
    if additional_files is not None:
        adds = tuple(additional_files)
    net = pathlib.Path(net)
    if not net.is_file():
        raise FileNotFoundError(f"net file {net} does not exist (rebuild the scenario nets with "
                                "`python -m drs_torchrl.sumo_nets.build`, or pass an existing .net.xml)")
    for a in adds:
        if not pathlib.Path(a).is_file():
            raise FileNotFoundError(f"additional file {a} does not exist")
    if opts is None:  # a bare net file: keep its walking areas if it has any
        opts = ("--walkingareas", "true") if b'function="walkingarea"' in net.read_bytes() else ()
    return net, tuple(pathlib.Path(a) for a in adds), opts, label


def _tile_additional(src: pathlib.Path, dst: pathlib.Path, k: int) -> None:
    """Write ``src`` for ``k`` worlds: shared elements (types) once, routes once per world with prefixed ids."""
    root = ET.parse(src).getroot()
    out = ET.Element(root.tag, root.attrib)
    shared = [el for el in root if el.tag in _SHARED]
    other = [el for el in root if el.tag not in _SHARED and isinstance(el.tag, str)]
    bad = sorted({el.tag for el in other} - {"route"})
    if bad:
        raise ValueError(f"{src}: cannot tile additional elements {bad} (only vType, vTypeDistribution and route "
                         "are supported)")
    out.extend(shared)
    for w in range(k):
        p = world_prefix(w)
        for el in other:
            e = ET.SubElement(out, el.tag, dict(el.attrib))
            e.set("id", p + el.get("id"))
            e.set("edges", " ".join(p + x for x in el.get("edges", "").split()))
    ET.indent(out)
    ET.ElementTree(out).write(dst, encoding="UTF-8", xml_declaration=True)


def tiled_net(scenario_name_or_net_file: str | os.PathLike, k: int, *, spacing: float | None = None,
              cache_dir: str | os.PathLike | None = None,
              additional_files: tuple[str | os.PathLike, ...] | None = None) -> TiledNet:
    """One SUMO net holding ``k`` disjoint copies of a scenario's net, built with netconvert and cached.

    Args:
        scenario_name_or_net_file: a registered scenario (its net, its additionals and its netconvert options) or
            the path of a ``.net.xml`` (no additionals; walking areas kept if it has any).
        k: number of worlds, >= 1.
        spacing: y distance (m) between the origins of neighbouring worlds; default the net's height plus
            :data:`DEFAULT_GAP` (1 km), rounded up to 100 m. Must leave at least :data:`MIN_GAP` between the worlds'
            bounding boxes.
        cache_dir: cache folder (default :func:`default_cache_dir`).
        additional_files: replaces the scenario's additionals (vTypes are shared, routes tiled).

    Returns:
        The :class:`TiledNet`: the net path, the tiled additionals, the per-world offsets and the id prefixes.

    Raises:
        ValueError: ``k`` < 1 or not an integer, an unknown scenario, a spacing too small, an additional element
            that cannot be tiled.
        FileNotFoundError: the net or an additional file does not exist.
        RuntimeError: netconvert failed.

    Examples:
        >>> import shutil, tempfile
        >>> cache = tempfile.mkdtemp()
        >>> tn = tiled_net("ij", 2, cache_dir=cache)
        >>> tn.spacing, tn.offsets, tn.world_bounds(1)[1] - tn.world_bounds(0)[3] >= 1000
        (1300.0, ((0.0, 0.0), (0.0, 1300.0)), True)
        >>> shutil.rmtree(cache)
        >>> tiled_net("ij", 0)
        Traceback (most recent call last):
        ...
        ValueError: k must be an integer >= 1 (the number of worlds), got 0
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be an integer >= 1 (the number of worlds), got {k!r}")
    net, adds, opts, label = _resolve(scenario_name_or_net_file, additional_files)
    bounds = net_bounds(net)
    height = bounds[3] - bounds[1]
    if spacing is None:
        spacing = float(math.ceil((height + DEFAULT_GAP) / 100.0) * 100.0)
    spacing = float(spacing)
    if not math.isfinite(spacing) or spacing - height < MIN_GAP:
        raise ValueError(f"spacing={spacing} m leaves {spacing - height:.1f} m between worlds of a net {height:.1f} m "
                         f"high; it must leave at least {MIN_GAP} m (default: height + {DEFAULT_GAP} m)")
    h = hashlib.sha256()
    for part in (net.read_bytes(), *(a.read_bytes() for a in adds)):
        h.update(hashlib.sha256(part).digest())
    h.update(json.dumps([_FORMAT, k, spacing, list(opts), [a.name for a in adds], _sumo_version()]).encode())
    key = h.hexdigest()[:20]
    root = pathlib.Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    entry = root / f"{label}-k{k}-{key}"
    offsets = tuple((0.0, w * spacing) for w in range(k))
    out_net = entry / f"{label}.tiled.net.xml"
    out_adds = tuple(entry / a.name for a in adds)

    def result(cached: bool) -> TiledNet:
        return TiledNet(out_net, out_adds, k, spacing, offsets, bounds, net, cached)

    if (entry / "meta.json").is_file() and out_net.is_file() and all(a.is_file() for a in out_adds):
        return result(True)
    root.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{label}-k{k}-", dir=root))
    try:
        exe = str(_netconvert())
        for w in range(k):
            _run([exe, "-s", str(net), "--prefix", world_prefix(w), "--offset.x", "0", "--offset.y", f"{w * spacing}",
                  "--offset.disable-normalization", "true", *opts, "--plain-output-prefix", str(tmp / f"w{w}")],
                 f"world {w} of {label}")
        parts = {kind: ",".join(str(tmp / f"w{w}.{kind}.xml") for w in range(k)) for kind in ("nod", "edg", "con", "tll")}
        _run([exe, "--node-files", parts["nod"], "--edge-files", parts["edg"], "--connection-files", parts["con"],
              "--tllogic-files", parts["tll"], "--offset.disable-normalization", "true", "--no-turnarounds", "true",
              "--no-internal-links", "false", *opts, "--output-file", str(tmp / out_net.name)], f"merge of {k} worlds")
        for w in range(k):
            for kind in ("nod", "edg", "con", "tll"):
                (tmp / f"w{w}.{kind}.xml").unlink(missing_ok=True)
            (tmp / f"w{w}.netccfg").unlink(missing_ok=True)
        for a in adds:
            if {el.tag for el in ET.parse(a).getroot() if isinstance(el.tag, str)} <= _SHARED:
                shutil.copyfile(a, tmp / a.name)
            else:
                _tile_additional(a, tmp / a.name, k)
        (tmp / "meta.json").write_text(json.dumps({
            "source": str(net), "k": k, "spacing": spacing, "bounds": bounds, "netconvert_options": list(opts),
            "additional_files": [str(a) for a in adds], "sumo": _sumo_version(), "format": _FORMAT}, indent=1))
        if entry.exists() and not (entry / "meta.json").is_file():
            shutil.rmtree(entry, ignore_errors=True)  # a broken entry (an interrupted copy): replace it
        try:
            os.replace(tmp, entry)  # atomic; a concurrent builder that won leaves its (identical) entry
        except OSError:
            if not (entry / "meta.json").is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return result(False)
