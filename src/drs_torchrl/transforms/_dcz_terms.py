"""The terms of the DCZ risk as small typed configs: the TTC term, the PET term and the hazard events.

:class:`DCZRiskAnnotator <drs_torchrl.transforms.DCZRiskAnnotator>` combines them as
``risk = clip(lambda1 * TTC_norm + lambda2 * PET_norm + lambda3 * sum_k beta_k * event_k, w0, 1)``; each config says
how one term is measured (:class:`TTCTerm`, :class:`PETTerm`, :class:`HazardEvent`), the annotator holds their
weights. The flat keyword arguments of the annotator (``tau_v2v=``, ``pet_horizon=``, ``lead_range=``, ...) map onto
these fields (:data:`TERM_ARGUMENTS`), so a recipe's ``risk.*`` overrides keep working. Also here: the per-node
helpers the annotator and :class:`~drs_torchrl.transforms.LowTTCActionMask` share, and the lookup of the road
(lane width, heading) of the env a transform is attached to.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from drs_torchrl._checks import missing_key, wrong_dtype, wrong_shape
from drs_torchrl.contract import EVENT_NAMES, KIN_FEATURES, NODE_FEATURES, NodeKind
from drs_torchrl.geometry.surrogate import _ns

__all__ = ["EVENT_FEATURES", "HazardEvent", "PETTerm", "TERM_ARGUMENTS", "TTCTerm", "default_hazard_events"]

#: Per-node features a hazard event is a box constraint on, all in the ego's road frame: ``lon`` (m ahead along the
#: road, centre to centre), ``abs_lat`` (|m| from the ego lane centre), ``accel`` (m/s^2), ``on_road`` (1 on the
#: carriageway), ``v_toward`` (m/s towards the ego lane centre, now or after the cut-in lookahead).
EVENT_FEATURES = ("lon", "abs_lat", "accel", "on_road", "v_toward")
_TINY = 1e-6  # "strictly ahead"

#: The MASCS road the annotator falls back to when it is not attached to an env of a registered scenario.
DEFAULT_LANE_WIDTH = 3.2
DEFAULT_ROAD_HEADING = 0.0
#: ``lane_width=`` / ``road_heading=`` value meaning "the parent env's scenario's" (the annotator's default).
FROM_ENV = "env"


def _positive(owner: str, **values: float) -> None:
    for name, val in values.items():
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not val > 0:
            raise ValueError(f"{owner}: {name} must be a number > 0, got {val!r}.")


@dataclass(frozen=True)
class TTCTerm:
    """The TTC term of the DCZ risk (vehicle interactions): ``TTC_norm = min(1, scale / TTC)`` if ``TTC <= tau``.

    ``TTC`` is the minimum over vehicle nodes (AVs and BVs) of the exact swept oriented-box TTC
    (:func:`drs_torchrl.geometry.ttc_from_kinematics`); outside the DCZ (``TTC > tau``) the term is 0.

    Args:
        tau: TTC threshold (s) of DCZ membership (the paper's ``tau_V2V``; flat argument ``tau_v2v``).
        scale: TTC (s) at and below which ``TTC_norm`` is 1 (``c_TTC``; flat argument ``ttc_scale``).

    Raises:
        ValueError: a threshold or scale that is not a positive number.

    Examples:
        >>> from drs_torchrl.transforms import DCZRiskAnnotator, TTCTerm
        >>> TTCTerm(tau=4.0).norm(2.0), TTCTerm().norm(0.5), TTCTerm().norm(3.5)
        (0.5, 1.0, 0.0)
        >>> DCZRiskAnnotator(ttc=TTCTerm(tau=4.0)).tau_v2v
        4.0
        >>> TTCTerm(tau=0)
        Traceback (most recent call last):
        ...
        ValueError: TTCTerm: tau must be a number > 0, got 0.
    """

    tau: float = 3.0
    scale: float = 1.0

    def __post_init__(self) -> None:
        _positive("TTCTerm", tau=self.tau, scale=self.scale)

    def norm(self, ttc: float) -> float:
        """``TTC_norm`` of one TTC (s), as the annotator computes it."""
        return 0.0 if ttc > self.tau else min(1.0, self.scale / ttc) if ttc > 0 else 1.0


@dataclass(frozen=True)
class PETTerm:
    """The PET term of the DCZ risk (pedestrians): ``PET_norm = min(1, scale / PET)`` if ``PET <= tau``.

    ``PET`` is the minimum over pedestrian nodes (and, with ``vehicle_pet``, vehicles on crossing paths) of the
    predicted post-encroachment time of the two constant-velocity paths
    (:func:`drs_torchrl.geometry.pet_from_kinematics`) whose encroachment starts within ``horizon``.

    Args:
        tau: PET threshold (s) of DCZ membership (``tau_V2P``; flat argument ``tau_v2p``).
        scale: PET (s) at and below which ``PET_norm`` is 1 (``c_PET``; flat argument ``pet_scale``).
        horizon: only conflicts whose encroachment starts within this many seconds count (``pet_horizon``).
        vehicle_pet: vehicles on crossing paths (intersections) join the minimum.
        min_crossing_angle: heading difference (rad) above which two paths count as crossing.

    Raises:
        ValueError: a threshold, scale or horizon that is not a positive number, or a negative angle.

    Examples:
        >>> from drs_torchrl.transforms import DCZRiskAnnotator, PETTerm
        >>> PETTerm().norm(1.0), PETTerm().norm(2.5)
        (0.5, 0.0)
        >>> ann = DCZRiskAnnotator(pet=PETTerm(vehicle_pet=True, horizon=3.0))
        >>> ann.vehicle_pet, ann.pet_horizon, ann.tau_v2p
        (True, 3.0, 2.0)
    """

    tau: float = 2.0
    scale: float = 0.5
    horizon: float = 5.0
    vehicle_pet: bool = False
    min_crossing_angle: float = 0.2618

    def __post_init__(self) -> None:
        _positive("PETTerm", tau=self.tau, scale=self.scale, horizon=self.horizon)
        if not self.min_crossing_angle >= 0:
            raise ValueError(f"PETTerm: min_crossing_angle must be >= 0 (rad), got {self.min_crossing_angle!r}.")
        object.__setattr__(self, "vehicle_pet", bool(self.vehicle_pet))

    def norm(self, pet: float) -> float:
        """``PET_norm`` of one PET (s), as the annotator computes it."""
        return 0.0 if pet > self.tau else min(1.0, self.scale / pet) if pet > 0 else 1.0


@dataclass(frozen=True)
class HazardEvent:
    """One hazard event of the DCZ risk: fires for an agent when some node of kind ``kind`` lies inside ``bounds``.

    Args:
        name: the event's name (its column of ``events``, in the order the annotator is given the events).
        kind: ``"vehicle"`` (AVs and background vehicles) or ``"pedestrian"``.
        bounds: ``{feature: (low, high)}`` inclusive bounds on :data:`EVENT_FEATURES`; a missing feature is free.

    Examples:
        >>> from drs_torchrl.transforms import DCZRiskAnnotator, HazardEvent, default_hazard_events
        >>> stopped = HazardEvent("stopped_ahead", "vehicle", {"lon": (1e-6, 40.0), "abs_lat": (0.0, 1.6)})
        >>> ann = DCZRiskAnnotator(events=(*default_hazard_events(), stopped), betas=(1.0, 1.0, 0.7, 0.5))
        >>> ann.event_names
        ('lead_braking', 'ped_on_road', 'cut_in', 'stopped_ahead')
    """

    name: str
    kind: str
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in ("vehicle", "pedestrian"):
            raise ValueError(f"HazardEvent {self.name!r}: kind must be 'vehicle' or 'pedestrian', got {self.kind!r}.")
        unknown = set(self.bounds) - set(EVENT_FEATURES)
        if unknown:
            raise ValueError(f"HazardEvent {self.name!r}: unknown features {sorted(unknown)}; use {EVENT_FEATURES}.")

    def box(self) -> tuple[list[float], list[float]]:
        """``(low, high)`` per feature of :data:`EVENT_FEATURES` (``-inf``/``inf`` where free)."""
        lo = [float(self.bounds.get(f, (-math.inf, math.inf))[0]) for f in EVENT_FEATURES]
        hi = [float(self.bounds.get(f, (-math.inf, math.inf))[1]) for f in EVENT_FEATURES]
        return lo, hi


def default_hazard_events(*, lane_width: float = DEFAULT_LANE_WIDTH, lead_decel_threshold: float = -4.0,
                          lead_range: float = 50.0, ped_range: float = 30.0, ped_lateral_range: float = 6.0,
                          cut_in_range: float = 30.0, cut_in_lateral_range: float = 4.8,
                          cut_in_min_offset: float = 0.3, cut_in_lat_speed: float = 0.3) -> tuple[HazardEvent, ...]:
    """The three events of the paper (:data:`drs_torchrl.contract.EVENT_NAMES`) from the annotator's parameters.

    Raises:
        ValueError: ``lead_decel_threshold`` is not negative (it is an acceleration), or ``lane_width`` is not > 0.

    Examples:
        >>> from drs_torchrl.transforms import default_hazard_events
        >>> lead = default_hazard_events(lane_width=3.5)[0]
        >>> lead.name, lead.bounds["abs_lat"][1]
        ('lead_braking', 1.75)
    """
    _positive("default_hazard_events", lane_width=lane_width)
    if not lead_decel_threshold < 0:
        raise ValueError(f"lead_decel_threshold is an acceleration and must be < 0, got {lead_decel_threshold!r}.")
    return (
        HazardEvent("lead_braking", "vehicle", {"lon": (_TINY, lead_range), "abs_lat": (-math.inf, 0.5 * lane_width),
                                                "accel": (-math.inf, lead_decel_threshold)}),
        HazardEvent("ped_on_road", "pedestrian", {"lon": (_TINY, ped_range), "abs_lat": (-math.inf, ped_lateral_range),
                                                  "on_road": (0.5, math.inf)}),
        HazardEvent("cut_in", "vehicle", {"lon": (_TINY, cut_in_range),
                                          "abs_lat": (cut_in_min_offset, cut_in_lateral_range),
                                          "v_toward": (cut_in_lat_speed, math.inf)}),
    )


if tuple(e.name for e in default_hazard_events()) != EVENT_NAMES:  # pragma: no cover - guards a contract change
    raise RuntimeError("default_hazard_events() must list the events of contract.EVENT_NAMES, in that order")

#: The annotator's flat keyword arguments that configure a term: ``name -> (term, field)``; ``"events"`` fields are
#: the keyword arguments of :func:`default_hazard_events` (used when ``events`` is not given).
TERM_ARGUMENTS: dict[str, tuple[str, str]] = {
    "tau_v2v": ("ttc", "tau"), "ttc_scale": ("ttc", "scale"),
    "tau_v2p": ("pet", "tau"), "pet_scale": ("pet", "scale"), "pet_horizon": ("pet", "horizon"),
    "vehicle_pet": ("pet", "vehicle_pet"), "min_crossing_angle": ("pet", "min_crossing_angle"),
    **{name: ("events", name) for name in ("lead_decel_threshold", "lead_range", "ped_range", "ped_lateral_range",
                                           "cut_in_range", "cut_in_lateral_range", "cut_in_min_offset",
                                           "cut_in_lat_speed")},
}


def resolve_terms(ttc: TTCTerm | None, pet: PETTerm | None, flat: Mapping[str, Any],
                  owner: str = "DCZRiskAnnotator") -> tuple[TTCTerm, PETTerm, dict[str, Any]]:
    """``(ttc, pet, event_kwargs)`` from the term objects and the flat arguments (:data:`TERM_ARGUMENTS`).

    Raises:
        TypeError: an unknown flat argument, or a term of the wrong type.
        ValueError: a flat argument given together with the term object it belongs to.
    """
    unknown = sorted(set(flat) - set(TERM_ARGUMENTS))
    if unknown:
        raise TypeError(f"{owner}: unknown argument(s) {unknown}; the term arguments are {sorted(TERM_ARGUMENTS)} "
                        "(or ttc=TTCTerm(...), pet=PETTerm(...), events=[HazardEvent(...), ...]).")
    given = {"ttc": ttc, "pet": pet}
    for name, cls in (("ttc", TTCTerm), ("pet", PETTerm)):
        if given[name] is not None and not isinstance(given[name], cls):
            raise TypeError(f"{owner}: {name}= must be a {cls.__name__}, got {given[name]!r}.")
    parts: dict[str, dict[str, Any]] = {"ttc": {}, "pet": {}, "events": {}}
    names: dict[str, list[str]] = {"ttc": [], "pet": [], "events": []}
    for name, value in flat.items():
        term, fld = TERM_ARGUMENTS[name]
        if given.get(term) is not None:
            cls = type(given[term]).__name__
            raise ValueError(f"{owner}: {name}={value!r} and {term}={given[term]!r} both set the {term.upper()} term; "
                             f"pass {term}={cls}({fld}={value!r}, ...) alone.")
        parts[term][fld] = value
        names[term].append(f"{name}={value!r}")
    out = {}
    for term, cls in (("ttc", TTCTerm), ("pet", PETTerm)):
        try:
            out[term] = given[term] or cls(**parts[term])
        except (TypeError, ValueError) as e:  # name the flat argument the user wrote, not only the field
            raise ValueError(f"{owner}: {', '.join(names[term])}: {e}") from None
    return out["ttc"], out["pet"], parts["events"]


def attached_env(transform: Any) -> Any:
    """The container ``transform`` is attached to (its env or a ``Compose`` inside one), else None."""
    ref = transform.__dict__.get("_container")
    return ref() if ref is not None else None


def road_of_env(env: Any) -> tuple[float, float] | None:
    """``(lane_width, road_heading)`` of the registered scenario a MASCS env runs, else None.

    ``env`` is a transform's container (a ``TransformedEnv`` or a ``Compose`` inside one) or the env itself.
    """
    from torchrl.envs import EnvBase

    seen = 0
    while env is not None and not isinstance(env, EnvBase) and seen < 32:  # Compose -> its container
        env, seen = getattr(env, "container", None), seen + 1
    base = getattr(env, "base_env", env)
    name = getattr(base, "scenario", None)
    if not isinstance(name, str):
        return None
    from drs_torchrl.envs.scenarios import get_scenario, scenario_names  # envs is a lower room

    if name not in scenario_names():
        return None
    spec = get_scenario(name)
    return float(spec.lane_width), float(spec.road_heading)


def node_roles(xp, kind, node_mask):
    """``(real, is_ped, is_veh)`` ``[..., N]`` masks: real non-ego nodes, pedestrians among them, vehicles."""
    real = kind != NodeKind.PAD
    real[..., 0] = False  # the ego itself
    if node_mask is not None:
        real = real & node_mask
    is_ped = real & (kind == NodeKind.PED)
    return real, is_ped, real ^ is_ped


def longitudinal(xp, x, y, heading, road_heading, road_dir):
    """``(lon, h0)``: node offsets ahead of the ego (m) in the road frame (or the ego's own, ``road_heading=None``)."""
    dx, dy = x - x[..., :1], y - y[..., :1]
    if road_heading is None:
        h0 = heading[..., :1]
        return dx * xp.cos(h0) + dy * xp.sin(h0), h0
    return dx * road_dir[0] + dy * road_dir[1], road_heading


def front_ttc(xp, ttc_veh, lon, front_only: bool):
    """``[..., 1]`` TTC constraint (e) looks at: the vehicles ahead of the ego (``front_only``) or all of them."""
    return xp.amin(xp.where(lon > 0, ttc_veh, math.inf) if front_only else ttc_veh, -1)[..., None]


def check_kinematics(owner: str, tensordict, key, node_mask_key) -> tuple[Tensor, Tensor | None]:
    """The raw kinematics ``[..., A, N, KIN_FEATURES]`` at ``key`` and the node mask ``[..., A, N]`` (or ``None``) at
    ``node_mask_key``, checked on their shapes and dtypes only (no tensor pass: this runs on every env step)."""
    kin = tensordict.get(key, None)
    if kin is None:
        raise missing_key(
            owner, "raw kinematics", key, "They are [..., A, N, K] (see drs_torchrl.contract.Kin): apply it to the "
            "output of a MASCS env (make_env(..., transforms=[...])) or a batch collected from one, or pass "
            "kinematics_key= naming the entry that holds them.")
    if kin.ndim < 3 or kin.shape[-1] != KIN_FEATURES:
        hint = (f" A width of {NODE_FEATURES} is the normalised node features (Keys.nodes), not the raw kinematics."
                if kin.shape[-1:] == (NODE_FEATURES,) else "")
        raise wrong_shape(owner, "raw kinematics", key, kin.shape,
                          f"[..., A, N, {KIN_FEATURES}] (agents, nodes, the {KIN_FEATURES} columns of "
                          f"drs_torchrl.contract.Kin)", f"Pass kinematics_key= naming the env's raw kinematics "
                          f"(default Keys.kinematics), with the agent dim kept.{hint}")
    if not kin.is_floating_point():
        raise wrong_dtype(owner, "raw kinematics", key, kin.dtype, "a floating-point dtype",
                          "The kinematics are SI positions, speeds and sizes; write them as float32 (kin.float()).")
    mask = tensordict.get(node_mask_key, None)
    if mask is not None and mask.shape != kin.shape[:-1]:
        raise wrong_shape(owner, "node mask", node_mask_key, mask.shape,
                          f"{tuple(kin.shape[:-1])}, the kinematics' [..., A, N]",
                          "Write one flag per node of each agent's view, as the env does, or pass node_mask_key= "
                          "naming the mask of these kinematics.")
    return kin, mask


def check_action_mask(owner: str, action_mask: Tensor, key, n_actions: int) -> None:
    """A bool ``[..., n_actions]`` action mask at ``key`` (shape and dtype only)."""
    if action_mask.dtype != torch.bool:
        raise wrong_dtype(owner, "action mask", key, action_mask.dtype, "torch.bool (True = legal action)",
                          "Write the env's mask as bool (mask.bool()), or pass action_mask_key= naming it.")
    if action_mask.ndim == 0 or action_mask.shape[-1] != n_actions:
        raise wrong_shape(owner, "action mask", key, action_mask.shape,
                          f"[..., {n_actions}] (one flag per action of the action table)",
                          "Pass the env's action_table= (its action count must match the mask's), or point "
                          "action_mask_key= at the env's mask.")


def via_numpy(t: Tensor) -> bool:
    """CPU tensors without gradient go through NumPy views (far less per-call overhead on the tiny arrays of a step)."""
    return t.device.type == "cpu" and not t.requires_grad and t.dtype in (torch.float32, torch.float64)


def fail_safe(out: dict, bad) -> None:
    """Agents whose kinematics hold NaN/inf get the highest risk (1) and a zero mask TTC, with a warning.

    Non-finite kinematics are a bug upstream (the env never writes them); the agent is treated as in danger, so
    the AlphaScheduler gives it the safety policy and constraint (e) forbids accelerating, instead of a NaN or a
    low risk.
    """
    if not bad.any():
        return
    xp = _ns(out["risk"])
    b = bad[..., None]
    out["risk"] = xp.where(b, 1.0, out["risk"])
    out["mask_ttc"] = xp.where(b, 0.0, out["mask_ttc"])
    warnings.warn(f"DCZRiskAnnotator: {int(bad.sum())} agent view(s) with NaN/inf kinematics; their risk is set "
                  "to 1 (fail safe). Check the env or the transform that wrote the kinematics.", RuntimeWarning,
                  stacklevel=4)
