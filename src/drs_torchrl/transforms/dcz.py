"""The multi-agent dynamic conflict zone (DCZ) as a TorchRL transform: TTC, PET, hazard events and risk(s).

Everything is computed from the environment's raw kinematics ``("agents", "observation", "kinematics")``
``[*B, A, N, K]`` (columns :class:`drs_torchrl.contract.Kin`, node 0 = the ego AV of each agent's view) in one
vectorised pass over batch, agents and nodes. The formulas and defaults are documented in ``docs/risk.md``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from drs_torchrl.contract import EVENT_NAMES, Keys, Kin, NodeKind
from drs_torchrl.geometry import ttc_from_kinematics, ttc_pet_from_kinematics
from drs_torchrl.geometry.surrogate import _ns

__all__ = ["DCZRiskAnnotator", "EVENT_FEATURES", "HazardEvent", "LowTTCActionMask", "default_hazard_events",
           "forbidden_under_low_ttc", "mask_low_ttc"]

NestedKey = str | tuple[str, ...]


def forbidden_under_low_ttc(action_table: Tensor) -> Tensor:
    """Actions that constraint (e) forbids while the TTC is low: every acceleration and the plain hold.

    Args:
        action_table: ``[n_actions, 2]`` (longitudinal acceleration m/s^2, steering rad) per action.

    Returns:
        ``[n_actions]`` bool, True for ``accel > 0`` and for ``accel == 0 and steering == 0`` (hold). Braking and the
        steering actions (evasive manoeuvres at zero acceleration) stay allowed.

    Examples:
        >>> import torch
        >>> table = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.1]])
        >>> forbidden_under_low_ttc(table)
        tensor([ True,  True, False, False])
    """
    if isinstance(action_table, Tensor):
        table = action_table.detach().to(torch.float32).clone()
    else:
        table = torch.tensor(action_table, dtype=torch.float32)
    if table.ndim != 2 or table.shape[-1] != 2:
        raise ValueError(f"action_table must have shape [n_actions, 2] (accel, steering), got {tuple(table.shape)}.")
    accel, steer = table[:, 0], table[:, 1]
    return (accel > 0) | ((accel == 0) & (steer == 0))


#: Per-node features a hazard event is a box constraint on, all in the ego's road frame: ``lon`` (m ahead along the
#: road, centre to centre), ``abs_lat`` (|m| from the ego lane centre), ``accel`` (m/s^2), ``on_road`` (1 on the
#: carriageway), ``v_toward`` (m/s towards the ego lane centre, now or after the cut-in lookahead).
EVENT_FEATURES = ("lon", "abs_lat", "accel", "on_road", "v_toward")
_TINY = 1e-6  # "strictly ahead"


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


def default_hazard_events(*, lane_width: float = 3.2, lead_decel_threshold: float = -4.0, lead_range: float = 50.0,
                          ped_range: float = 30.0, ped_lateral_range: float = 6.0, cut_in_range: float = 30.0,
                          cut_in_lateral_range: float = 4.8, cut_in_min_offset: float = 0.3,
                          cut_in_lat_speed: float = 0.3) -> tuple[HazardEvent, ...]:
    """The three events of the paper (:data:`drs_torchrl.contract.EVENT_NAMES`) from the annotator's parameters."""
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


def mask_low_ttc(action_mask, ttc, threshold: float, forbidden):
    """Constraint (e) on NumPy arrays or tensors: drop the ``forbidden`` actions where ``ttc < threshold``.

    ``action_mask`` ``[..., n_actions]`` bool, ``ttc`` ``[..., 1]``, ``forbidden`` ``[n_actions]`` bool (same
    backend). Rows that would lose their last legal action keep the original mask.
    """
    if action_mask.shape[-1] != forbidden.shape[0]:
        raise ValueError(f"action mask has {action_mask.shape[-1]} actions but the action table has "
                         f"{forbidden.shape[0]}; pass the env's action_table.")
    new = action_mask & ~((ttc < threshold) & forbidden)
    xp = _ns(new)
    return xp.where(xp.any(new, -1)[..., None], new, action_mask)


def _node_roles(xp, kind, node_mask):
    """``(real, is_ped, is_veh)`` ``[..., N]`` masks: real non-ego nodes, pedestrians among them, vehicles."""
    real = kind != NodeKind.PAD
    real[..., 0] = False  # the ego itself
    if node_mask is not None:
        real = real & node_mask
    is_ped = real & (kind == NodeKind.PED)
    return real, is_ped, real ^ is_ped


def _longitudinal(xp, x, y, heading, road_heading, road_dir):
    """``(lon, h0)``: node offsets ahead of the ego (m) in the road frame (or the ego's own, ``road_heading=None``)."""
    dx, dy = x - x[..., :1], y - y[..., :1]
    if road_heading is None:
        h0 = heading[..., :1]
        return dx * xp.cos(h0) + dy * xp.sin(h0), h0
    return dx * road_dir[0] + dy * road_dir[1], road_heading


def _front_ttc(xp, ttc_veh, lon, front_only: bool):
    """``[..., 1]`` TTC constraint (e) looks at: the vehicles ahead of the ego (``front_only``) or all of them."""
    return xp.amin(xp.where(lon > 0, ttc_veh, math.inf) if front_only else ttc_veh, -1)[..., None]


def _table_or_default(action_table):
    if action_table is None:
        from drs_torchrl.envs.actions import ACTION_TABLE as action_table  # envs is a lower room
    return forbidden_under_low_ttc(action_table)


def _via_numpy(t: Tensor) -> bool:
    """CPU tensors without gradient go through NumPy views (far less per-call overhead on the tiny arrays of a step)."""
    return t.device.type == "cpu" and not t.requires_grad and t.dtype in (torch.float32, torch.float64)


class LowTTCActionMask(Transform):
    """Constraint (e) of the paper as its own transform: no accelerating or holding under a low TTC.

    While the TTC to a vehicle ahead of the ego (``front_only``; any vehicle otherwise) is below ``threshold``, the
    actions of :func:`forbidden_under_low_ttc` leave the action mask; braking and steering stay legal, and a row
    that would become all-False is left as it was. The TTC is computed from the raw kinematics as in
    :class:`DCZRiskAnnotator` (which applies the same rule itself when given ``ttc_mask_threshold``, from the TTCs it
    has already computed); so ``[DCZRiskAnnotator(), LowTTCActionMask(1.2)]`` masks exactly as
    ``[DCZRiskAnnotator(ttc_mask_threshold=1.2)]``.

    Args:
        threshold: TTC (s) under which the constraint applies.
        front_only: only vehicles whose centre is ahead of the ego (in the road frame) count.
        road_heading: heading (rad) of the road frame, as :class:`DCZRiskAnnotator`'s.
        action_table: ``[n_actions, 2]`` (accel, steering); default ``drs_torchrl.envs.actions.ACTION_TABLE``.
        kinematics_key, node_mask_key, action_mask_key: TensorDict keys (defaults from ``contract.Keys``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.contract import KIN_FEATURES, N_ACTIONS, Kin, NodeKind
        >>> from drs_torchrl.transforms import LowTTCActionMask
        >>> kin = torch.zeros(1, 2, KIN_FEATURES)  # 1 agent, 2 nodes: a stopped car 10 m ahead at 15 m/s: TTC 0.37 s
        >>> kin[..., Kin.LENGTH], kin[..., Kin.WIDTH], kin[..., Kin.KIND] = 4.5, 1.8, NodeKind.AV
        >>> kin[0, 0, Kin.SPEED], kin[0, 1, Kin.X] = 15.0, 10.0
        >>> td = TensorDict({"agents": {"observation": {"kinematics": kin}, "action_mask": torch.ones(1, N_ACTIONS, dtype=torch.bool)}})
        >>> LowTTCActionMask(1.2)(td)["agents", "action_mask"][0, 0].item()  # hold is forbidden
        False
    """

    def __init__(self, threshold: float = 1.2, *, front_only: bool = True, road_heading: float | None = 0.0,
                 action_table: Tensor | None = None, kinematics_key: NestedKey = Keys.kinematics,
                 node_mask_key: NestedKey = Keys.node_mask, action_mask_key: NestedKey = Keys.action_mask) -> None:
        super().__init__(in_keys=[kinematics_key, node_mask_key, action_mask_key], out_keys=[action_mask_key])
        if not threshold > 0:
            raise ValueError(f"threshold must be > 0 (s), got {threshold!r}.")
        self.threshold, self.front_only = float(threshold), bool(front_only)
        self.road_heading = None if road_heading is None else float(road_heading)
        rh = 0.0 if self.road_heading is None else self.road_heading
        self._road_dir = (math.cos(rh), math.sin(rh))
        self.kinematics_key, self.node_mask_key, self.action_mask_key = kinematics_key, node_mask_key, action_mask_key
        self.register_buffer("forbidden", _table_or_default(action_table))

    def ttc(self, kin, node_mask=None):
        """``[..., 1]`` TTC (s) the constraint judges, from ``[..., N, K]`` kinematics (NumPy or torch)."""
        xp = _ns(kin)
        col = xp.unbind(kin)
        _, _, is_veh = _node_roles(xp, col[Kin.KIND], node_mask)
        ttc_veh = xp.where(is_veh, ttc_from_kinematics(kin, False), math.inf)
        lon, _ = _longitudinal(xp, col[Kin.X], col[Kin.Y], col[Kin.HEADING], self.road_heading, self._road_dir)
        return _front_ttc(xp, ttc_veh, lon, self.front_only)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        kin = tensordict.get(self.kinematics_key)
        mask = tensordict.get(self.node_mask_key, None)
        amask = tensordict.get(self.action_mask_key)
        if _via_numpy(kin):
            with np.errstate(all="ignore"):
                k = kin.numpy()
                ttc = self.ttc(k, None if mask is None else mask.numpy())
                ttc = np.where(np.isfinite(k).all(axis=(-2, -1))[..., None], ttc, 0.0)  # fail safe, as the annotator
                new = torch.from_numpy(np.ascontiguousarray(
                    mask_low_ttc(amask.numpy(), ttc, self.threshold, self.forbidden.numpy())))
        else:
            with torch.inference_mode():
                ttc = self.ttc(kin, mask)
                ttc = torch.where(torch.isfinite(kin).flatten(-2).all(-1)[..., None], ttc, 0.0)
                new = mask_low_ttc(amask, ttc, self.threshold, self.forbidden.to(amask.device)).clone()
        tensordict.set(self.action_mask_key, new)
        return tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(threshold={self.threshold}, front_only={self.front_only})"


class DCZRiskAnnotator(Transform):
    """Annotates every agent and step with the DCZ risk of the paper, plus its TTC, PET and event diagnostics.

    Per agent (ego node 0 of its ego-centric view) it computes:

    * ``ttc``: the minimum over vehicle nodes (AVs and BVs) of the exact swept oriented-box TTC
      (:func:`drs_torchrl.geometry.ttc_from_kinematics`), ``inf`` when no vehicle is on a collision course;
    * ``pet``: the minimum over pedestrian nodes of the predicted PET of the two constant-velocity paths
      (:func:`drs_torchrl.geometry.pet_from_kinematics`) whose encroachment starts within ``pet_horizon``; with
      ``vehicle_pet=True`` vehicles on crossing paths join the minimum;
    * ``events``: ``[..., E]`` bool indicators, by default the 3 of :data:`drs_torchrl.contract.EVENT_NAMES`:
      ``lead_braking`` (a vehicle ahead in the ego lane, within ``lead_range``, accelerating at or below
      ``lead_decel_threshold``), ``ped_on_road`` (a pedestrian on the carriageway, ahead within ``ped_range`` and
      laterally within ``ped_lateral_range``), ``cut_in`` (a vehicle ahead within ``cut_in_range``, off the ego lane
      centre by ``cut_in_min_offset`` to ``cut_in_lateral_range``, moving towards it at ``cut_in_lat_speed`` or more,
      now or after ``cut_in_lookahead`` s of its current yaw rate);
    * ``risk`` in ``[w0, 1]``: ``lambda1 * TTC_norm + lambda2 * PET_norm + lambda3 * sum_k beta_k * event_k``, with
      ``TTC_norm = min(1, ttc_scale / TTC)`` if ``TTC <= tau_v2v`` (the interaction is in the DCZ) else 0, and
      ``PET_norm = min(1, pet_scale / PET)`` if ``PET <= tau_v2p`` else 0; so free driving sits exactly at ``w0``.

    With ``ttc_mask_threshold`` set, it also applies constraint (e) to the action mask: while the TTC to a vehicle
    ahead of the ego (or any vehicle, ``mask_front_only=False``) is below the threshold, accelerating and holding
    are forbidden (:func:`forbidden_under_low_ttc`); braking and steering stay legal, and a mask that would become
    all-False is left as it was. This is the rule of :class:`LowTTCActionMask` (the constraint on its own, for
    pipelines that want it as a separate transform), applied here to the TTCs already computed.

    The events are :class:`HazardEvent` specs (default: :func:`default_hazard_events` of the parameters below, the
    three of ``EVENT_NAMES``); pass ``events=`` (and one ``beta`` per event) to add or replace one.

    It works on reset and step inside an env (also in ``ParallelEnv`` workers) and offline through ``forward`` on
    any batch holding the kinematics (e.g. a replay-buffer sample of shape ``[B, A, N, K]``).

    Args:
        tau_v2v: TTC threshold (s) of DCZ membership for vehicle interactions.
        tau_v2p: PET threshold (s) of DCZ membership for pedestrian interactions.
        ttc_scale: TTC (s) at and below which ``TTC_norm`` is 1.
        pet_scale: PET (s) at and below which ``PET_norm`` is 1.
        lambdas: ``(lambda1, lambda2, lambda3)`` weights of the TTC, PET and event terms.
        betas: per-event weights ``beta_k``, one per event, in the order of ``events``.
        w0: the risk floor, in ``[0, 1)``.
        pet_horizon: only PET conflicts whose encroachment starts within this many seconds count.
        vehicle_pet: also take the PET of vehicles on crossing paths (intersections) into ``pet``.
        min_crossing_angle: heading difference (rad) above which two paths count as crossing for PET.
        lane_width: lane width (m) used to decide "in the ego lane" from ``Kin.LAT_OFFSET``.
        road_heading: heading (rad) of the road frame in which the env measures ``Kin.LAT_OFFSET`` (0: roads along
            +x, as in every MASCS scenario); "ahead" and lateral speeds are taken in this frame, so an ego that is
            itself steering does not see straight-driving neighbours as cutting in. ``None`` uses each ego's own
            heading instead.
        lead_decel_threshold: acceleration (m/s^2, negative) at or below which a lead vehicle brakes hard.
        lead_range: longitudinal range (m, centre to centre) of the lead-braking event.
        ped_range: longitudinal range (m) of the pedestrian-on-road event.
        ped_lateral_range: lateral range (m) from the ego lane centre of the pedestrian-on-road event.
        cut_in_range: longitudinal range (m) of the cut-in event.
        cut_in_lateral_range: largest lateral offset (m) from the ego lane centre of a cut-in vehicle.
        cut_in_min_offset: smallest lateral offset (m): a vehicle already centred in the ego lane is not cutting in.
        cut_in_lat_speed: lateral speed (m/s) towards the ego lane centre that counts as cutting in.
        cut_in_lookahead: seconds of the vehicle's current yaw rate applied to its heading for the predicted
            lateral speed (so a car that starts turning out of a parking lane counts early).
        events: the hazard events (:class:`HazardEvent`); ``None`` = :func:`default_hazard_events` of the
            ``lane_width``, ``lead_*``, ``ped_*`` and ``cut_in_*`` arguments (which are ignored otherwise, except
            ``cut_in_lookahead``, which defines ``v_toward``).
        ttc_mask_threshold: TTC (s) under which constraint (e) applies; ``None`` disables masking.
        mask_front_only: constraint (e) only looks at vehicles whose centre is ahead of the ego.
        action_table: ``[n_actions, 2]`` (accel, steering) table; defaults to
            ``drs_torchrl.envs.actions.ACTION_TABLE`` when masking is enabled.
        kinematics_key, node_mask_key, action_mask_key, risk_key, ttc_key, pet_key, events_key: TensorDict keys
            (defaults from :class:`drs_torchrl.contract.Keys`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
        >>> from drs_torchrl.transforms import DCZRiskAnnotator
        >>> kin = torch.zeros(2, 3, KIN_FEATURES)  # 2 agents, 3 nodes
        >>> kin[..., Kin.LENGTH], kin[..., Kin.WIDTH] = 4.5, 1.8
        >>> kin[:, :2, Kin.KIND] = NodeKind.AV
        >>> kin[:, 0, Kin.SPEED] = 15.0
        >>> kin[0, 1, Kin.X], kin[0, 1, Kin.SPEED] = 19.5, 5.0  # agent 0: a slow vehicle 15 m ahead: TTC 1.5 s
        >>> kin[1, 1, Kin.X], kin[1, 1, Kin.SPEED] = 100.0, 15.0  # agent 1: free driving
        >>> td = TensorDict({"agents": {"observation": {"kinematics": kin, "node_mask": kin[..., Kin.KIND] > 0}}})
        >>> td = DCZRiskAnnotator()(td)
        >>> td["agents", "ttc"].squeeze(-1), td["agents", "risk"].squeeze(-1)
        (tensor([1.5000,    inf]), tensor([0.6667, 0.1000]))
    """

    def __init__(
        self,
        *,
        tau_v2v: float = 3.0,
        tau_v2p: float = 2.0,
        ttc_scale: float = 1.0,
        pet_scale: float = 0.5,
        lambdas: Sequence[float] = (1.0, 1.0, 0.5),
        betas: Sequence[float] = (1.0, 1.0, 0.7),
        w0: float = 0.1,
        pet_horizon: float = 5.0,
        vehicle_pet: bool = False,
        min_crossing_angle: float = 0.2618,
        lane_width: float = 3.2,
        road_heading: float | None = 0.0,
        lead_decel_threshold: float = -4.0,
        lead_range: float = 50.0,
        ped_range: float = 30.0,
        ped_lateral_range: float = 6.0,
        cut_in_range: float = 30.0,
        cut_in_lateral_range: float = 4.8,
        cut_in_min_offset: float = 0.3,
        cut_in_lat_speed: float = 0.3,
        cut_in_lookahead: float = 0.5,
        events: Sequence[HazardEvent] | None = None,
        ttc_mask_threshold: float | None = None,
        mask_front_only: bool = True,
        action_table: Tensor | None = None,
        kinematics_key: NestedKey = Keys.kinematics,
        node_mask_key: NestedKey = Keys.node_mask,
        action_mask_key: NestedKey = Keys.action_mask,
        risk_key: NestedKey = Keys.risk,
        ttc_key: NestedKey = Keys.ttc,
        pet_key: NestedKey = Keys.pet,
        events_key: NestedKey = Keys.events,
    ) -> None:
        super().__init__(in_keys=[kinematics_key, node_mask_key], out_keys=[risk_key, ttc_key, pet_key, events_key])
        for name, val in (("tau_v2v", tau_v2v), ("tau_v2p", tau_v2p), ("ttc_scale", ttc_scale),
                          ("pet_scale", pet_scale), ("pet_horizon", pet_horizon), ("lane_width", lane_width)):
            if not val > 0:
                raise ValueError(f"{name} must be > 0, got {val!r}.")
        if not 0.0 <= w0 < 1.0:
            raise ValueError(f"w0 (the risk floor) must lie in [0, 1), got {w0!r}.")
        if len(lambdas) != 3 or any(lam < 0 for lam in lambdas):
            raise ValueError(f"lambdas must be 3 non-negative weights (TTC, PET, events), got {tuple(lambdas)!r}.")
        if events is None:
            events = default_hazard_events(
                lane_width=lane_width, lead_decel_threshold=lead_decel_threshold, lead_range=lead_range,
                ped_range=ped_range, ped_lateral_range=ped_lateral_range, cut_in_range=cut_in_range,
                cut_in_lateral_range=cut_in_lateral_range, cut_in_min_offset=cut_in_min_offset,
                cut_in_lat_speed=cut_in_lat_speed)
        self.events = tuple(events)
        self.event_names = tuple(e.name for e in self.events)
        if not self.events or len(set(self.event_names)) != len(self.events):
            raise ValueError(f"events must be a non-empty sequence of HazardEvent with distinct names, got "
                             f"{self.event_names!r}.")
        if len(betas) != len(self.events) or any(b < 0 for b in betas):
            raise ValueError(f"betas must be {len(self.events)} non-negative weights for {self.event_names}, got "
                             f"{tuple(betas)!r}.")
        if lead_decel_threshold >= 0:
            raise ValueError(f"lead_decel_threshold is an acceleration and must be < 0, got {lead_decel_threshold!r}.")
        if ttc_mask_threshold is not None and not ttc_mask_threshold > 0:
            raise ValueError(f"ttc_mask_threshold must be > 0 or None (disabled), got {ttc_mask_threshold!r}.")
        self.tau_v2v, self.tau_v2p = float(tau_v2v), float(tau_v2p)
        self.ttc_scale, self.pet_scale = float(ttc_scale), float(pet_scale)
        self.lambdas = tuple(float(x) for x in lambdas)
        self.w0 = float(w0)
        self.pet_horizon, self.vehicle_pet, self.min_crossing_angle = float(pet_horizon), bool(vehicle_pet), float(
            min_crossing_angle)
        self.lane_width = float(lane_width)
        self.road_heading = None if road_heading is None else float(road_heading)
        self.lead_decel_threshold, self.lead_range = float(lead_decel_threshold), float(lead_range)
        self.ped_range, self.ped_lateral_range = float(ped_range), float(ped_lateral_range)
        self.cut_in_range, self.cut_in_lateral_range = float(cut_in_range), float(cut_in_lateral_range)
        self.cut_in_min_offset, self.cut_in_lat_speed = float(cut_in_min_offset), float(cut_in_lat_speed)
        self.cut_in_lookahead = float(cut_in_lookahead)
        self.ttc_mask_threshold = None if ttc_mask_threshold is None else float(ttc_mask_threshold)
        self.mask_front_only = bool(mask_front_only)
        self.kinematics_key, self.node_mask_key, self.action_mask_key = kinematics_key, node_mask_key, action_mask_key
        self.risk_key, self.ttc_key, self.pet_key, self.events_key = risk_key, ttc_key, pet_key, events_key
        self.register_buffer("betas", torch.tensor([float(b) for b in betas]))
        # constants of the vectorised computation
        l1, l2, l3 = self.lambdas
        self.register_buffer("_weights", torch.tensor([l1, l2] + [l3 * float(b) for b in betas]), persistent=False)
        self.register_buffer("_scales", torch.tensor([self.ttc_scale, self.pet_scale]), persistent=False)
        self.register_buffer("_taus", torch.tensor([self.tau_v2v, self.tau_v2p]), persistent=False)
        rh = 0.0 if self.road_heading is None else self.road_heading
        self._road_dir_f = (math.cos(rh), math.sin(rh))
        boxes = [e.box() for e in self.events]  # per event: bounds on EVENT_FEATURES
        self.register_buffer("_event_lo", torch.tensor([lo for lo, _ in boxes]), persistent=False)
        self.register_buffer("_event_hi", torch.tensor([hi for _, hi in boxes]), persistent=False)
        self._event_kind = [int(e.kind == "pedestrian") for e in self.events]  # index into (is_veh, is_ped)
        if self.ttc_mask_threshold is not None:
            self.register_buffer("forbidden", _table_or_default(action_table))
        else:
            self.forbidden = None

    # ------------------------------------------------------------------ computation
    def annotate(self, kinematics: Tensor, node_mask: Tensor | None = None) -> dict[str, Tensor]:
        """Computes all DCZ quantities from a kinematics tensor (no TensorDict needed).

        Args:
            kinematics: ``[..., N, K]`` raw kinematics, node 0 the ego.
            node_mask: ``[..., N]`` bool (defaults to ``kind != 0``); padding never counts.

        Returns:
            A dict with ``risk``, ``ttc``, ``pet`` (``[..., 1]`` float), ``events`` (``[..., 3]`` bool) and the
            per-node ``ttc_nodes``, ``pet_nodes`` (``[..., N]``) and ``mask_ttc`` (``[..., 1]``, the TTC constraint
            (e) looks at).
        """
        return self._compute(kinematics, node_mask)

    def _compute(
        self, kin: Tensor, mask: Tensor | None, action_mask: Tensor | None = None, keys: Sequence[str] | None = None,
    ) -> dict[str, Tensor]:
        """Runs :meth:`_annotate` (and constraint (e) if ``action_mask`` is given) and returns torch tensors.

        CPU tensors that need no gradient go through NumPy views of the same memory: the arrays of one env step are
        tiny, so the cost is per-call overhead, which NumPy has far less of than torch. Other tensors (other devices)
        run the same code on torch, in inference mode, and are cloned out of it so that they behave as ordinary
        tensors downstream (e.g. alpha inside a loss). ``keys`` restricts the returned entries.
        """
        if _via_numpy(kin):
            with np.errstate(all="ignore"):  # inf - inf in windows that the masks discard anyway
                out = self._annotate(kin.numpy(), None if mask is None else mask.numpy())
                self._fail_safe(out, ~np.isfinite(kin.numpy()).all(axis=(-2, -1)))
                if action_mask is not None:
                    out["action_mask"] = self._mask_e(action_mask.numpy(), out["mask_ttc"])
            return {key: torch.from_numpy(np.ascontiguousarray(out[key])) for key in (keys or out)}
        with torch.inference_mode():
            out = self._annotate(kin, mask)
            self._fail_safe(out, ~torch.isfinite(kin).flatten(-2).all(-1))
            if action_mask is not None:
                out["action_mask"] = self._mask_e(action_mask, out["mask_ttc"])
        return {key: out[key].clone() for key in (keys or out)}

    def _fail_safe(self, out: dict, bad) -> None:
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

    def _consts(self, ref) -> dict:
        """The constant arrays of the computation, cached per backend, dtype and device."""
        numpy = isinstance(ref, np.ndarray)
        key = ("numpy", ref.dtype) if numpy else (ref.dtype, ref.device)
        cache = self.__dict__.setdefault("_const_cache", {})
        if key not in cache:
            names = ("_weights", "_scales", "_taus", "_event_lo", "_event_hi")
            cache[key] = {n: getattr(self, n).numpy().astype(ref.dtype) if numpy else getattr(self, n).to(ref)
                          for n in names}
            if self.forbidden is not None:
                cache[key]["forbidden"] = self.forbidden.numpy() if numpy else self.forbidden.to(ref.device)
        return cache[key]

    def _annotate(self, k, node_mask) -> dict:
        """The whole DCZ computation on a torch tensor or a NumPy array ``[..., N, K]`` (same code, both backends)."""
        xp = _ns(k)
        c = self._consts(k)
        col = xp.unbind(k)  # views of the Kin columns
        x, y, heading, speed, accel = col[Kin.X], col[Kin.Y], col[Kin.HEADING], col[Kin.SPEED], col[Kin.ACCEL]
        kind, on_road, yaw_rate, lat = col[Kin.KIND], col[Kin.ON_ROAD], col[Kin.YAW_RATE], col[Kin.LAT_OFFSET]
        real, is_ped, is_veh = _node_roles(xp, kind, node_mask)

        # one separating-axis pass gives the TTC and the PET to every node; vehicle pairs only keep crossing PETs
        if self.vehicle_pet or bool(xp.any(is_ped, None)):
            ttc_all, pet_all = ttc_pet_from_kinematics(
                k, False, horizon=self.pet_horizon, min_crossing_angle=self.min_crossing_angle, crossing_only=is_veh)
            pet_nodes = xp.where(real if self.vehicle_pet else is_ped, pet_all, math.inf)
        else:  # no pedestrian in any view: PET is inf everywhere, only the TTC is needed
            ttc_all = ttc_from_kinematics(k, False)
            pet_nodes = xp.full_like(ttc_all, math.inf)
        ttc_veh = xp.where(is_veh, ttc_all, math.inf)
        tp = xp.stack((xp.amin(ttc_veh, -1), xp.amin(pet_nodes, -1)), -1)  # [..., 2]: min TTC, min PET

        # hazard events, each a box constraint on per-node features (EVENT_FEATURES) in the ego's road frame
        lon, h0 = _longitudinal(xp, x, y, heading, self.road_heading, self._road_dir_f)
        rel_h = heading - h0
        # lateral speed towards the ego lane centre, now or after `cut_in_lookahead` s of the current yaw rate
        sin_h = xp.sin(xp.stack((rel_h, rel_h + yaw_rate * self.cut_in_lookahead), -1))
        v_toward = xp.amax(sin_h * (speed * -xp.sign(lat))[..., None], -1)
        feats = xp.stack((lon, xp.abs(lat), accel, on_road, v_toward), -1)[..., None, :]  # [..., N, 1, 5]
        inside = xp.all((feats >= c["_event_lo"]) & (feats <= c["_event_hi"]), -1)  # [..., N, E]
        events = xp.any(inside & xp.stack((is_veh, is_ped), -1)[..., self._event_kind], -2)

        risk = self._risk(tp, events, c)
        mask_ttc = _front_ttc(xp, ttc_veh, lon, self.mask_front_only)
        return {"risk": risk, "ttc": tp[..., :1], "pet": tp[..., 1:], "events": events, "ttc_nodes": ttc_veh,
                "pet_nodes": pet_nodes, "mask_ttc": mask_ttc}

    def _risk(self, tp, events, c):
        xp = _ns(tp)
        norm = xp.clip(c["_scales"] / tp, None, 1.0)  # TTC_norm, PET_norm ...
        norm = xp.where(tp > c["_taus"], 0.0, norm)  # ... only inside the DCZ
        terms = xp.concat((norm, xp.astype(events, tp)), -1)
        return xp.clip((terms @ c["_weights"])[..., None], self.w0, 1.0)

    def risk_from(self, ttc: Tensor, pet: Tensor, events: Tensor) -> Tensor:
        """``risk = clip(lambda1 * TTC_norm + lambda2 * PET_norm + lambda3 * sum_k beta_k * event_k, w0, 1)``.

        ``TTC_norm = min(1, ttc_scale / TTC)`` where ``TTC <= tau_v2v`` else 0 (likewise for PET).

        Args:
            ttc: ``[..., 1]`` min TTC (s). pet: ``[..., 1]`` min PET (s). events: ``[..., 3]`` indicators.

        Returns:
            ``[..., 1]`` risk in ``[w0, 1]``.
        """
        tp = _ns(ttc).concat((ttc, pet), -1)
        return self._risk(tp, events, self._consts(tp))

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        kin = tensordict.get(self.kinematics_key, None)
        if kin is None:
            raise KeyError(
                f"DCZRiskAnnotator needs the raw kinematics {self.kinematics_key!r} ([..., A, N, K], see "
                "drs_torchrl.contract.Kin) in the tensordict, which has none. Apply it to the output of a MASCS env "
                "(make_env(..., transforms=[DCZRiskAnnotator()])) or a batch collected from one, or pass "
                "kinematics_key= naming the entry that holds them."
            )
        mask = tensordict.get(self.node_mask_key, None)
        action_mask = tensordict.get(self.action_mask_key, None) if self.forbidden is not None else None
        keys = ("risk", "ttc", "pet", "events") + (("action_mask",) if action_mask is not None else ())
        out = self._compute(kin, mask, action_mask, keys)
        tensordict.set(self.risk_key, out["risk"])
        tensordict.set(self.ttc_key, out["ttc"])
        tensordict.set(self.pet_key, out["pet"])
        tensordict.set(self.events_key, out["events"])
        if action_mask is not None:
            tensordict.set(self.action_mask_key, out["action_mask"])
        return tensordict

    def apply_action_mask(self, action_mask: Tensor, ttc: Tensor) -> Tensor:
        """Constraint (e): forbid accelerating and holding where ``ttc < ttc_mask_threshold``.

        Args:
            action_mask: ``[..., n_actions]`` bool legal actions. ttc: ``[..., 1]`` TTC (s) it is judged on.

        Returns:
            The new mask; rows that would lose their last legal action keep the original mask.
        """
        if self.forbidden is None:
            raise RuntimeError("apply_action_mask needs ttc_mask_threshold set at construction.")
        return self._mask_e(action_mask, ttc)

    def _mask_e(self, action_mask, ttc):
        return mask_low_ttc(action_mask, ttc, self.ttc_mask_threshold, self._consts(ttc)["forbidden"])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Annotates an offline batch (e.g. a replay-buffer sample) holding the kinematics key."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        kin_spec = observation_spec[self.kinematics_key]
        lead = kin_spec.shape[:-2]  # batch dims + agent dim
        dev = kin_spec.device
        observation_spec[self.risk_key] = Bounded(low=self.w0, high=1.0, shape=(*lead, 1), dtype=torch.float32,
                                                  device=dev)
        observation_spec[self.ttc_key] = Unbounded(shape=(*lead, 1), dtype=torch.float32, device=dev)
        observation_spec[self.pet_key] = Unbounded(shape=(*lead, 1), dtype=torch.float32, device=dev)
        observation_spec[self.events_key] = Binary(n=len(self.events), shape=(*lead, len(self.events)),
                                                   dtype=torch.bool, device=dev)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(tau_v2v={self.tau_v2v}, tau_v2p={self.tau_v2p}, lambdas={self.lambdas}, "
                f"betas={tuple(self.betas.tolist())}, w0={self.w0}, ttc_mask_threshold={self.ttc_mask_threshold})")
