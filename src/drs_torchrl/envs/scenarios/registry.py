"""The one scenario registry: a frozen :class:`ScenarioSpec` per scenario, registered with
:func:`register_scenario` and read with :func:`get_scenario` (no SUMO process needed).

Everything that used to be listed per scenario in several places (the scenario names, classes, nets, netconvert
options, evaluation-seed offsets) is derived from these specs. The evaluation seeds of a scenario are
``EVAL_BASE + spec.eval_offset + k`` (``k < 10_000``); training seeds (:func:`train_seed`) are below ``EVAL_BASE``.

Examples:
    >>> from drs_torchrl.envs.scenarios import get_scenario, scenario_names
    >>> spec = get_scenario("opi")
    >>> spec.lane_width, spec.road_heading, spec.horizon, spec.step_length, spec.av_route, spec.av_vtype
    (3.2, 0.0, 300, 0.1, 'r_main', 'av')
    >>> get_scenario("ij").eval_offset, scenario_names()[:4]
    (30000, ('lveb', 'opi', 'rpc', 'ij'))
    >>> eval_seeds("rpc", 2)
    (1020000, 1020001)
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field
from types import MappingProxyType
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Mapping

from drs_torchrl.sumo_nets import NETS_DIR, SOURCES_DIR

if TYPE_CHECKING:  # pragma: no cover
    from drs_torchrl.envs.scenarios.base import Scenario

__all__ = [
    "ScenarioSpec", "register_scenario", "unregister_scenario", "get_scenario", "scenario_names", "shipped_net",
    "check_lane_width", "eval_seeds", "train_seed", "EVAL_BASE", "EVAL_RANGE",
]

#: evaluation seeds start here; training seeds are below
EVAL_BASE = 1_000_000
#: evaluation seeds per scenario (``eval_offset`` values must be this far apart)
EVAL_RANGE = 10_000
#: how far (m) a declared lane width may be from the net's (netconvert writes widths to 0.01 m)
LANE_WIDTH_TOL = 0.005


@dataclass(frozen=True)
class ScenarioSpec:
    """Everything about a scenario that is not its behaviour (that is the :class:`~.base.Scenario` subclass).

    Attributes:
        name: registry key (``MASCSSimulation(name)``).
        scenario: the :class:`~.base.Scenario` subclass (sampling, insertion, triggers).
        net_file: the built SUMO ``.net.xml``.
        additional_files: SUMO additionals (vehicle/person types, routes) loaded with the net.
        lane_width: width (m) of the AV road's lanes: the DCZ annotator, its hazard events and the recipes read it;
            it must be the width of the driving lanes of ``net_file`` (what the env drives in), which
            :func:`register_scenario` checks (:func:`check_lane_width`).
        horizon: default episode length (simulation steps).
        eval_offset: the evaluation seeds are ``EVAL_BASE + eval_offset + k``; a multiple of ``EVAL_RANGE``,
            unique per scenario.
        road_heading: direction of the AV road (rad, CCW from +x).
        step_length: SUMO step length ``dt`` (s).
        av_route: route the AVs (and the main-road BVs) are inserted on.
        av_vtype, bv_vtype, parked_vtype, ped_vtype: SUMO type ids of AVs, background vehicles, parked cars and
            pedestrians (defined in ``additional_files``).
        defaults: the scenario's randomisation ranges ``(lo, hi)`` and fixed parameters (read-only).
        net_sources: folder with ``<name>.nod.xml``, ``<name>.edg.xml`` (and optionally ``<name>.con.xml``) that
            :func:`drs_torchrl.sumo_nets.build.build_net` builds ``net_file`` from; ``None``: no sources.
        netconvert_options: extra netconvert options of this net.

    Examples:
        >>> import pathlib
        >>> from drs_torchrl.envs.scenarios import LVEB, ScenarioSpec
        >>> spec = ScenarioSpec(name="demo", scenario=LVEB, net_file=pathlib.Path("demo.net.xml"),
        ...                     additional_files=(), lane_width=3.5, horizon=100, eval_offset=990_000)
        >>> spec.av_route, spec.step_length, dict(spec.defaults)
        ('r_main', 0.1, {})
    """

    name: str
    scenario: type["Scenario"]
    net_file: pathlib.Path
    additional_files: tuple[pathlib.Path, ...]
    lane_width: float
    horizon: int
    eval_offset: int
    road_heading: float = 0.0
    step_length: float = 0.1
    av_route: str = "r_main"
    av_vtype: str = "av"
    bv_vtype: str = "bv"
    parked_vtype: str = "parked"
    ped_vtype: str = "ped"
    defaults: Mapping[str, Any] = field(default_factory=dict)
    net_sources: pathlib.Path | None = None
    netconvert_options: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "net_file", pathlib.Path(self.net_file))
        object.__setattr__(self, "additional_files", tuple(pathlib.Path(p) for p in self.additional_files))
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))
        if self.net_sources is not None:
            object.__setattr__(self, "net_sources", pathlib.Path(self.net_sources))
        if self.eval_offset % EVAL_RANGE or not 0 <= self.eval_offset < EVAL_BASE:
            raise ValueError(f"eval_offset must be a multiple of {EVAL_RANGE} in [0, {EVAL_BASE}), got {self.eval_offset}")


_REGISTRY: dict[str, ScenarioSpec] = {}
#: the class attributes :func:`register_scenario` overwrote, per scenario name: ``(cls, {attr: old value})``, an
#: attribute the class did not define itself as ``_UNSET`` (restored by :func:`unregister_scenario`)
_BOUND: dict[str, tuple[type, dict[str, Any]]] = {}
_UNSET = object()
#: what :func:`register_scenario` writes on the scenario class
_BOUND_ATTRS = ("spec", "name", "horizon", "road_heading", "defaults")


def shipped_net(name: str, netconvert_options: tuple[str, ...] = ()) -> dict[str, Any]:
    """The net fields of a scenario shipped in :mod:`drs_torchrl.sumo_nets` (folder ``<name>/``).

    The built net and the additionals are the package's; ``net_sources`` is the scenario's folder in the
    repository's top-level ``sumo_nets/`` (``None`` in an install without the source tree, e.g. from a wheel).

    Examples:
        >>> from drs_torchrl.envs.scenarios import shipped_net
        >>> f = shipped_net("opi", ("--walkingareas", "true"))
        >>> f["net_file"].name, [p.name for p in f["additional_files"]], f["netconvert_options"]
        ('opi.net.xml', ['vtypes.add.xml', 'opi.add.xml'], ('--walkingareas', 'true'))
    """
    d = NETS_DIR / name
    return dict(net_file=d / f"{name}.net.xml", additional_files=(NETS_DIR / "vtypes.add.xml", d / f"{name}.add.xml"),
                net_sources=SOURCES_DIR / name if SOURCES_DIR is not None else None,
                netconvert_options=tuple(netconvert_options))


def check_lane_width(spec: ScenarioSpec, net_file: str | pathlib.Path | None = None) -> None:
    """Check that the lane width ``spec`` declares is the width of its net's driving lanes.

    The declared ``spec.lane_width`` is what the DCZ annotator and its hazard events measure lanes in; the env (its
    road, masks and observations, :meth:`~drs_torchrl.envs.road.Road.from_net`) reads the net's. The driving
    lanes are the lanes of the scenario's AV route (``spec.scenario.av_edges``) open to passenger cars (a
    parking strip or sidewalk does not count); every one must be ``spec.lane_width`` wide (to 0.01 m).
    :func:`register_scenario` calls this when the net is built; a simulation calls it when it loads its net.

    Args:
        spec: the scenario.
        net_file: the net to check (default ``spec.net_file``; ``MASCSSimulation(net_file=...)`` passes its own).

    Raises:
        ValueError: a driving lane of another width (the message names both widths and the fix), or an AV-route
            edge missing from the net.
        FileNotFoundError: the net does not exist.

    Examples:
        >>> import dataclasses
        >>> from drs_torchrl.envs.scenarios import check_lane_width, get_scenario
        >>> check_lane_width(get_scenario("rpc"))  # 3.2 m declared, 3.2 m lanes: silent
        >>> check_lane_width(dataclasses.replace(get_scenario("rpc"), lane_width=3.5))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: scenario 'rpc' declares lane_width=3.5 m, but the driving lanes of its net rpc.net.xml ...
    """
    from drs_torchrl.envs.road import driving_lane_widths  # the road module needs sumolib only when called

    net = pathlib.Path(net_file) if net_file is not None else spec.net_file
    widths = driving_lane_widths(net, spec.scenario.av_edges)
    if all(abs(w - spec.lane_width) <= LANE_WIDTH_TOL for w in widths.values()):
        return
    by_width: dict[float, list[str]] = {}
    for lane, w in widths.items():
        by_width.setdefault(w, []).append(lane)
    found = ", ".join(f"{w:g} m ({', '.join(lanes)})" for w, lanes in by_width.items())
    if len(by_width) == 1:
        (w,) = by_width
        fix = (f"declare lane_width={w:g} in its ScenarioSpec, or give those lanes width=\"{spec.lane_width:g}\" in "
               f"the net's sources and rebuild it (python -m drs_torchrl.sumo_nets.build)")
    else:
        fix = (f"give the AV route's driving lanes one width (width=\"{spec.lane_width:g}\" in the net's sources) "
               f"and rebuild the net (python -m drs_torchrl.sumo_nets.build)")
    raise ValueError(
        f"scenario {spec.name!r} declares lane_width={spec.lane_width:g} m, but the driving lanes of its net "
        f"{net.name} (AV-route edges {tuple(spec.scenario.av_edges)}, lanes open to passenger cars) are {found} "
        f"wide: the DCZ annotator and its hazard events would measure lanes in {spec.lane_width:g} m while the env "
        f"drives in the net's. Fix: {fix}. (net: {net})")


def register_scenario(spec: ScenarioSpec, *, replace: bool = False) -> ScenarioSpec:
    """Register ``spec`` (and bind it to its class: ``cls.spec``, and ``cls.name``, ``cls.horizon``,
    ``cls.road_heading``, ``cls.defaults`` from the spec); returns it. :func:`unregister_scenario` undoes both.

    The declared ``lane_width`` is checked against the driving lanes of ``net_file`` (:func:`check_lane_width`;
    one parse of each net per process, about 1 ms for the shipped nets, plus ``sumolib``'s import the first time).
    A net that is not built yet (e.g. one :func:`drs_torchrl.sumo_nets.build.build_net` builds from
    ``net_sources`` after registration) is checked when a simulation loads it.

    Raises:
        ValueError: the name is taken by a different spec (unless ``replace``), the evaluation seeds overlap
            another scenario's, the class is already bound to another registered scenario, or the declared lane
            width is not the net's (the message names both and the fix).

    Examples:
        >>> from drs_torchrl.envs.scenarios import get_scenario, register_scenario
        >>> register_scenario(get_scenario("lveb")) is get_scenario("lveb")  # re-registering the same spec is a no-op
        True
    """
    old = _REGISTRY.get(spec.name)
    if old is not None and old != spec and not replace:
        raise ValueError(f"scenario {spec.name!r} is already registered (pass replace=True to replace it)")
    clash = [s.name for s in _REGISTRY.values() if s.name != spec.name and s.eval_offset == spec.eval_offset]
    if clash:
        raise ValueError(f"eval_offset {spec.eval_offset} of {spec.name!r} is taken by {clash[0]!r}")
    if spec.net_file.is_file():
        check_lane_width(spec)
    cls = spec.scenario
    bound = cls.__dict__.get("spec")
    if bound is not None and bound.name != spec.name and bound.name in _REGISTRY:
        raise ValueError(f"{cls.__name__} is already registered as {bound.name!r}; subclass it for a second scenario")
    if old is not None and old is not spec:
        _unbind(spec.name)  # replace=True: the old spec's class gets its attributes back first
    if spec.name not in _BOUND:
        _BOUND[spec.name] = (cls, {a: cls.__dict__.get(a, _UNSET) for a in _BOUND_ATTRS})
    for attr, value in zip(_BOUND_ATTRS, (spec, spec.name, spec.horizon, spec.road_heading, spec.defaults)):
        setattr(cls, attr, value)
    _REGISTRY[spec.name] = spec
    return spec


def _unbind(name: str) -> None:
    """Gives the class bound to ``name`` back the attributes it had before :func:`register_scenario`."""
    cls, saved = _BOUND.pop(name, (None, {}))
    for attr, value in saved.items():
        if value is _UNSET:
            if attr in cls.__dict__:
                delattr(cls, attr)
        else:
            setattr(cls, attr, value)


def unregister_scenario(name: str) -> None:
    """Remove ``name`` from the registry (e.g. a scenario a test registered) and give its class back the
    attributes :func:`register_scenario` overwrote (``spec``, ``name``, ``horizon``, ``road_heading``,
    ``defaults``); unknown names are ignored.

    Examples:
        >>> from drs_torchrl.envs.scenarios import scenario_names, unregister_scenario
        >>> unregister_scenario("not-registered"); len(scenario_names()) >= 4
        True
    """
    if _REGISTRY.pop(name, None) is not None:
        _unbind(name)


def get_scenario(name: str) -> ScenarioSpec:
    """The registered spec of ``name``.

    Raises:
        ValueError: ``name`` is not registered.

    Examples:
        >>> from drs_torchrl.envs.scenarios import get_scenario
        >>> get_scenario("lveb").scenario.__name__, get_scenario("lveb").net_file.name
        ('LVEB', 'lveb.net.xml')
    """
    spec = _REGISTRY.get(name) if isinstance(name, str) else None
    if spec is None:
        raise ValueError(f"unknown scenario {name!r}; expected one of {scenario_names()}")
    return spec


def scenario_names() -> tuple[str, ...]:
    """Names of every registered scenario, in registration order (the four MASCS scenarios first).

    Examples:
        >>> from drs_torchrl.envs.scenarios import scenario_names
        >>> scenario_names()[:4]
        ('lveb', 'opi', 'rpc', 'ij')
    """
    return tuple(_REGISTRY)


class _Names(Sequence):
    """Read-only, live tuple-like view of the registered scenario names (compares equal to the tuple)."""

    def __getitem__(self, i):
        return scenario_names()[i]

    def __len__(self) -> int:
        return len(scenario_names())

    def __eq__(self, other: object) -> bool:
        return tuple(self) == (tuple(other) if isinstance(other, (Sequence, _Names)) and not isinstance(other, str)
                               else other)

    def __hash__(self) -> int:
        return hash(tuple(self))

    def __repr__(self) -> str:
        return repr(tuple(self))


class _LiveMapping(Mapping):
    """Read-only, live ``{name: value(name)}`` over the registered scenarios (later registrations appear,
    unregistered ones go)."""

    def __init__(self, value: Callable[[str], Any]) -> None:
        self._value = value

    def __getitem__(self, name: str) -> Any:
        try:
            get_scenario(name)
        except ValueError:
            raise KeyError(name) from None
        return self._value(name)

    def __iter__(self):
        return iter(scenario_names())

    def __len__(self) -> int:
        return len(scenario_names())

    def __repr__(self) -> str:
        return repr(dict(self))


def eval_seeds(scenario: str, n: int = 200) -> tuple[int, ...]:
    """The fixed evaluation seeds of ``scenario``: ``EVAL_BASE + eval_offset + k`` for ``k < n``
    (``1_000_000 + 10_000 * index + k`` for the four MASCS scenarios).

    Training seeds (see :func:`train_seed`) are always below 1_000_000, so the two sets are disjoint.

    Examples:
        >>> from drs_torchrl.envs.scenarios import eval_seeds
        >>> eval_seeds("opi", 3)
        (1010000, 1010001, 1010002)
    """
    offset = get_scenario(scenario).eval_offset
    if not 0 < n <= EVAL_RANGE:
        raise ValueError(f"n must be in 1..{EVAL_RANGE}, got {n}")
    return tuple(EVAL_BASE + offset + k for k in range(n))


def train_seed(seed: int) -> int:
    """Map any integer to a training seed (``seed mod 1_000_000``), disjoint from :func:`eval_seeds`.

    Examples:
        >>> from drs_torchrl.envs.scenarios import train_seed
        >>> train_seed(1_000_007)
        7
    """
    return int(seed) % EVAL_BASE
