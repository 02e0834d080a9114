"""The multi-agent dynamic conflict zone (DCZ) as a TorchRL transform: TTC, PET, hazard events and risk(s).

Everything is computed from the environment's raw kinematics ``("agents", "observation", "kinematics")``
``[*B, A, N, K]`` (columns :class:`drs_torchrl.contract.Kin`, node 0 = the ego AV of each agent's view) in one
vectorised pass over batch, agents and nodes. The formulas and defaults are documented in ``docs/risk.md``.

The room is split by concern: the terms' typed configs (:class:`TTCTerm`, :class:`PETTerm`, :class:`HazardEvent`)
live in :mod:`drs_torchrl.transforms._dcz_terms`, constraint (e) on its own (:class:`LowTTCActionMask`) in
:mod:`drs_torchrl.transforms._ttc_mask`; both are re-exported here and from :mod:`drs_torchrl.transforms`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from drs_torchrl.contract import Keys, Kin
from drs_torchrl.geometry import ttc_from_kinematics, ttc_pet_from_kinematics
from drs_torchrl.geometry.surrogate import _ns
from drs_torchrl.transforms._dcz_terms import (
    DEFAULT_LANE_WIDTH,
    DEFAULT_ROAD_HEADING,
    EVENT_FEATURES,
    FROM_ENV,
    TERM_ARGUMENTS,
    HazardEvent,
    attached_env,
    check_action_mask,
    check_kinematics,
    PETTerm,
    TTCTerm,
    default_hazard_events,
    fail_safe,
    front_ttc,
    longitudinal,
    node_roles,
    resolve_terms,
    road_of_env,
    via_numpy,
)
from drs_torchrl.transforms._ttc_mask import (
    LowTTCActionMask,
    _table_or_default,
    forbidden_under_low_ttc,
    mask_low_ttc,
)

__all__ = ["DCZRiskAnnotator", "EVENT_FEATURES", "HazardEvent", "LowTTCActionMask", "PETTerm", "TERM_ARGUMENTS",
           "TTCTerm", "default_hazard_events", "forbidden_under_low_ttc", "mask_low_ttc"]

NestedKey = str | tuple[str, ...]


class DCZRiskAnnotator(Transform):
    """Annotates every agent and step with the DCZ risk of the paper, plus its TTC, PET and event diagnostics.

    Per agent (ego node 0 of its ego-centric view) it computes:

    * ``ttc``: the minimum over vehicle nodes (AVs and BVs) of the exact swept oriented-box TTC
      (:func:`drs_torchrl.geometry.ttc_from_kinematics`), ``inf`` when no vehicle is on a collision course;
    * ``pet``: the minimum over pedestrian nodes of the predicted PET of the two constant-velocity paths
      (:func:`drs_torchrl.geometry.pet_from_kinematics`) whose encroachment starts within ``pet.horizon``; with
      ``pet.vehicle_pet`` vehicles on crossing paths join the minimum;
    * ``events``: ``[..., E]`` bool indicators, by default the 3 of :data:`drs_torchrl.contract.EVENT_NAMES`:
      ``lead_braking`` (a vehicle ahead in the ego lane, within ``lead_range``, accelerating at or below
      ``lead_decel_threshold``), ``ped_on_road`` (a pedestrian on the carriageway, ahead within ``ped_range`` and
      laterally within ``ped_lateral_range``), ``cut_in`` (a vehicle ahead within ``cut_in_range``, off the ego lane
      centre by ``cut_in_min_offset`` to ``cut_in_lateral_range``, moving towards it at ``cut_in_lat_speed`` or more,
      now or after ``cut_in_lookahead`` s of its current yaw rate);
    * ``risk`` in ``[w0, 1]``: ``lambda1 * TTC_norm + lambda2 * PET_norm + lambda3 * sum_k beta_k * event_k``, with
      ``TTC_norm = min(1, ttc.scale / TTC)`` if ``TTC <= ttc.tau`` (the interaction is in the DCZ) else 0, and
      ``PET_norm = min(1, pet.scale / PET)`` if ``PET <= pet.tau`` else 0; so free driving sits exactly at ``w0``.

    The terms are small typed configs: :class:`TTCTerm`, :class:`PETTerm` and the :class:`HazardEvent` specs
    (default: :func:`default_hazard_events`, the three of ``EVENT_NAMES``; pass ``events=`` and one ``beta`` per
    event to add or replace one). The flat arguments of earlier versions (``tau_v2v=``, ``pet_horizon=``,
    ``lead_range=``, ... :data:`~drs_torchrl.transforms.TERM_ARGUMENTS`) still work and fill those configs, so
    ``risk.tau_v2v=4`` in a recipe does what it did; one given with the config object it belongs to is refused.

    The road frame (``lane_width``, ``road_heading``) follows the env: left unset (``"env"``), the annotator reads
    them from the registered scenario of the env it is attached to (its parent, when it is appended to a
    ``TransformedEnv``: ``make_env(scenario, transforms=[DCZRiskAnnotator()])``), and falls back to the MASCS road
    (3.2 m lanes along +x) offline or on an env of no registered scenario. An explicit value wins, even one that
    differs from the env's.

    With ``ttc_mask_threshold`` set, it also applies constraint (e) to the action mask: while the TTC to a vehicle
    ahead of the ego (or any vehicle, ``mask_front_only=False``) is below the threshold, accelerating and holding
    are forbidden (:func:`forbidden_under_low_ttc`); braking and steering stay legal, and a mask that would become
    all-False is left as it was. This is the rule of :class:`LowTTCActionMask` (the constraint on its own, for
    pipelines that want it as a separate transform), applied here to the TTCs already computed.

    It works on reset and step inside an env (also in ``ParallelEnv`` workers) and offline through ``forward`` on
    any batch holding the kinematics (e.g. a replay-buffer sample of shape ``[B, A, N, K]``).

    Args:
        ttc: the TTC term (default ``TTCTerm()``: ``tau`` 3 s, ``scale`` 1 s).
        pet: the PET term (default ``PETTerm()``: ``tau`` 2 s, ``scale`` 0.5 s, ``horizon`` 5 s).
        events: the hazard events (:class:`HazardEvent`); ``None`` = :func:`default_hazard_events` of the
            ``lane_width`` and the event arguments of ``**term_arguments`` (which are refused with ``events``).
        lambdas: ``(lambda1, lambda2, lambda3)`` weights of the TTC, PET and event terms.
        betas: per-event weights ``beta_k``, one per event, in the order of ``events``.
        w0: the risk floor, in ``[0, 1)``.
        cut_in_lookahead: seconds of a vehicle's current yaw rate applied to its heading for the predicted
            lateral speed ``v_toward`` (so a car that starts turning out of a parking lane counts early).
        lane_width: lane width (m) used to decide "in the ego lane" from ``Kin.LAT_OFFSET``; ``"env"`` (or None):
            the parent env's scenario's (3.2 m without one).
        road_heading: heading (rad) of the road frame in which the env measures ``Kin.LAT_OFFSET``; "ahead" and
            lateral speeds are taken in this frame, so an ego that is itself steering does not see straight-driving
            neighbours as cutting in. ``"env"``: the parent env's scenario's (0, roads along +x, without one);
            ``None`` uses each ego's own heading instead.
        ttc_mask_threshold: TTC (s) under which constraint (e) applies; ``None`` disables masking.
        mask_front_only: constraint (e) only looks at vehicles whose centre is ahead of the ego.
        action_table: ``[n_actions, 2]`` (accel, steering) table; defaults to
            ``drs_torchrl.envs.actions.ACTION_TABLE`` when masking is enabled.
        kinematics_key, node_mask_key, action_mask_key, risk_key, ttc_key, pet_key, events_key: TensorDict keys
            (defaults from :class:`drs_torchrl.contract.Keys`).
        **term_arguments: the flat term arguments above (:data:`~drs_torchrl.transforms.TERM_ARGUMENTS`).

    Raises:
        ValueError: a bad value (named, with the fix), or a flat argument given with its term's config object.
        TypeError: an unknown argument.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.contract import KIN_FEATURES, Kin, NodeKind
        >>> from drs_torchrl.transforms import DCZRiskAnnotator, TTCTerm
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
        >>> DCZRiskAnnotator(ttc=TTCTerm(tau=1.0))(td)["agents", "risk"].squeeze(-1)  # TTC 1.5 s: outside the DCZ
        tensor([0.1000, 0.1000])
        >>> DCZRiskAnnotator(tau_v2v=1.0).ttc == TTCTerm(tau=1.0)  # the flat argument fills the same config
        True
    """

    def __init__(
        self,
        *,
        ttc: TTCTerm | None = None,
        pet: PETTerm | None = None,
        events: Sequence[HazardEvent] | None = None,
        lambdas: Sequence[float] = (1.0, 1.0, 0.5),
        betas: Sequence[float] = (1.0, 1.0, 0.7),
        w0: float = 0.1,
        cut_in_lookahead: float = 0.5,
        lane_width: float | str | None = FROM_ENV,
        road_heading: float | str | None = FROM_ENV,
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
        **term_arguments: Any,
    ) -> None:
        super().__init__(in_keys=[kinematics_key, node_mask_key], out_keys=[risk_key, ttc_key, pet_key, events_key])
        self.ttc, self.pet, self._event_kwargs = resolve_terms(ttc, pet, term_arguments)
        if events is not None and self._event_kwargs:
            raise ValueError(f"DCZRiskAnnotator: {sorted(self._event_kwargs)} shape the default events, but events= "
                             "is given; put those bounds into your HazardEvent specs (or drop events=).")
        if lane_width is None:
            lane_width = FROM_ENV
        if lane_width != FROM_ENV and (isinstance(lane_width, str) or not lane_width > 0):
            raise ValueError(f"lane_width must be > 0 (m) or 'env' (the parent env's scenario's), got {lane_width!r}.")
        if isinstance(road_heading, str) and road_heading != FROM_ENV:
            raise ValueError(f"road_heading must be a heading (rad), None (each ego's own) or 'env' (the parent "
                             f"env's scenario's), got {road_heading!r}.")
        if not 0.0 <= w0 < 1.0:
            raise ValueError(f"w0 (the risk floor) must lie in [0, 1), got {w0!r}.")
        if len(lambdas) != 3 or any(lam < 0 for lam in lambdas):
            raise ValueError(f"lambdas must be 3 non-negative weights (TTC, PET, events), got {tuple(lambdas)!r}.")
        if ttc_mask_threshold is not None and not ttc_mask_threshold > 0:
            raise ValueError(f"ttc_mask_threshold must be > 0 or None (disabled), got {ttc_mask_threshold!r}.")
        self._user_events = None if events is None else tuple(events)
        self._road_from_env = False
        self._lane_width_arg, self._road_heading_arg = lane_width, road_heading
        self.lambdas = tuple(float(x) for x in lambdas)
        self.w0 = float(w0)
        self.cut_in_lookahead = float(cut_in_lookahead)
        self.ttc_mask_threshold = None if ttc_mask_threshold is None else float(ttc_mask_threshold)
        self.mask_front_only = bool(mask_front_only)
        self.kinematics_key, self.node_mask_key, self.action_mask_key = kinematics_key, node_mask_key, action_mask_key
        self.risk_key, self.ttc_key, self.pet_key, self.events_key = risk_key, ttc_key, pet_key, events_key
        self._set_road(DEFAULT_LANE_WIDTH if lane_width == FROM_ENV else lane_width,
                       DEFAULT_ROAD_HEADING if road_heading == FROM_ENV else road_heading)
        if len(betas) != len(self.events) or any(b < 0 for b in betas):
            raise ValueError(f"betas must be {len(self.events)} non-negative weights for {self.event_names}, got "
                             f"{tuple(betas)!r}.")
        self.register_buffer("betas", torch.tensor([float(b) for b in betas]))
        # constants of the vectorised computation
        l1, l2, l3 = self.lambdas
        self.register_buffer("_weights", torch.tensor([l1, l2] + [l3 * float(b) for b in betas]), persistent=False)
        self.register_buffer("_scales", torch.tensor([self.ttc.scale, self.pet.scale]), persistent=False)
        self.register_buffer("_taus", torch.tensor([self.ttc.tau, self.pet.tau]), persistent=False)
        if self.ttc_mask_threshold is not None:
            self.register_buffer("forbidden", _table_or_default(action_table))
        else:
            self.forbidden = None

    # ------------------------------------------------------------------ road frame
    def _set_road(self, lane_width: float, road_heading: float | None) -> None:
        """Sets the road frame, and the default events' lane bounds from it; drops the cached constants."""
        self.lane_width = float(lane_width)
        self.road_heading = None if road_heading is None else float(road_heading)
        rh = 0.0 if self.road_heading is None else self.road_heading
        self._road_dir_f = (math.cos(rh), math.sin(rh))
        if self._user_events is not None:
            self.events = self._user_events
        else:
            self.events = default_hazard_events(lane_width=self.lane_width, **self._event_kwargs)
        self.event_names = tuple(e.name for e in self.events)
        if not self.events or len(set(self.event_names)) != len(self.events):
            raise ValueError(f"events must be a non-empty sequence of HazardEvent with distinct names, got "
                             f"{self.event_names!r}.")
        boxes = [e.box() for e in self.events]  # per event: bounds on EVENT_FEATURES
        lo, hi = torch.tensor([lo for lo, _ in boxes]), torch.tensor([hi for _, hi in boxes])
        if "_event_lo" in self._buffers:
            self._event_lo.copy_(lo)
            self._event_hi.copy_(hi)
        else:
            self.register_buffer("_event_lo", lo, persistent=False)
            self.register_buffer("_event_hi", hi, persistent=False)
        self._event_kind = [int(e.kind == "pedestrian") for e in self.events]  # index into (is_veh, is_ped)
        self.__dict__.pop("_const_cache", None)

    def resolve_road(self, env: Any = None) -> tuple[float, float | None]:
        """Reads the unset road frame (``lane_width`` / ``road_heading`` left at ``"env"``) from an env's scenario.

        Called when the annotator gets its parent (and again at reset); ``env`` defaults to the container the
        annotator is attached to. An env of no registered scenario (or none) leaves the current values.

        Returns:
            ``(lane_width, road_heading)`` in use.

        Examples:
            >>> from drs_torchrl.envs import make_env
            >>> from drs_torchrl.transforms import DCZRiskAnnotator
            >>> env = make_env("lveb", n_av=1, horizon=5, transforms=[DCZRiskAnnotator()])
            >>> env.transform[0].resolve_road()
            (3.2, 0.0)
            >>> env.close()
        """
        unset_w, unset_h = self._lane_width_arg == FROM_ENV, self._road_heading_arg == FROM_ENV
        if unset_w or unset_h:
            road = road_of_env(attached_env(self) if env is None else env)
            if road is not None:
                self._road_from_env = True
                width = road[0] if unset_w else self.lane_width
                heading = road[1] if unset_h else self.road_heading
                if (width, heading) != (self.lane_width, self.road_heading):
                    self._set_road(width, heading)
        return self.lane_width, self.road_heading

    def set_container(self, container: Transform | Any) -> None:
        super().set_container(container)
        self.resolve_road()

    # ------------------------------------------------------------------ the terms' fields under their flat names
    tau_v2v = property(lambda self: self.ttc.tau, doc="``ttc.tau``: TTC threshold (s) of the DCZ.")
    ttc_scale = property(lambda self: self.ttc.scale, doc="``ttc.scale``: TTC (s) where ``TTC_norm`` reaches 1.")
    tau_v2p = property(lambda self: self.pet.tau, doc="``pet.tau``: PET threshold (s) of the DCZ.")
    pet_scale = property(lambda self: self.pet.scale, doc="``pet.scale``: PET (s) where ``PET_norm`` reaches 1.")
    pet_horizon = property(lambda self: self.pet.horizon, doc="``pet.horizon`` (s).")
    vehicle_pet = property(lambda self: self.pet.vehicle_pet, doc="``pet.vehicle_pet``.")
    min_crossing_angle = property(lambda self: self.pet.min_crossing_angle, doc="``pet.min_crossing_angle`` (rad).")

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
        if via_numpy(kin):
            with np.errstate(all="ignore"):  # inf - inf in windows that the masks discard anyway
                out = self._annotate(kin.numpy(), None if mask is None else mask.numpy())
                fail_safe(out, ~np.isfinite(kin.numpy()).all(axis=(-2, -1)))
                if action_mask is not None:
                    out["action_mask"] = self._mask_e(action_mask.numpy(), out["mask_ttc"])
            return {key: torch.from_numpy(np.ascontiguousarray(out[key])) for key in (keys or out)}
        with torch.inference_mode():
            out = self._annotate(kin, mask)
            fail_safe(out, ~torch.isfinite(kin).flatten(-2).all(-1))
            if action_mask is not None:
                out["action_mask"] = self._mask_e(action_mask, out["mask_ttc"])
        return {key: out[key].clone() for key in (keys or out)}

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
        real, is_ped, is_veh = node_roles(xp, kind, node_mask)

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
        lon, h0 = longitudinal(xp, x, y, heading, self.road_heading, self._road_dir_f)
        rel_h = heading - h0
        # lateral speed towards the ego lane centre, now or after `cut_in_lookahead` s of the current yaw rate
        sin_h = xp.sin(xp.stack((rel_h, rel_h + yaw_rate * self.cut_in_lookahead), -1))
        v_toward = xp.amax(sin_h * (speed * -xp.sign(lat))[..., None], -1)
        feats = xp.stack((lon, xp.abs(lat), accel, on_road, v_toward), -1)[..., None, :]  # [..., N, 1, 5]
        inside = xp.all((feats >= c["_event_lo"]) & (feats <= c["_event_hi"]), -1)  # [..., N, E]
        events = xp.any(inside & xp.stack((is_veh, is_ped), -1)[..., self._event_kind], -2)

        risk = self._risk(tp, events, c)
        mask_ttc = front_ttc(xp, ttc_veh, lon, self.mask_front_only)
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
        kin, mask = check_kinematics("DCZRiskAnnotator", tensordict, self.kinematics_key, self.node_mask_key)
        action_mask = tensordict.get(self.action_mask_key, None) if self.forbidden is not None else None
        if action_mask is not None:
            check_action_mask("DCZRiskAnnotator", action_mask, self.action_mask_key, self.forbidden.shape[0])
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
        if not self._road_from_env:  # attached before its env was complete: read the road now
            self.resolve_road()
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
