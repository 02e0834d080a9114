"""The multi-agent dynamic conflict zone (DCZ) as a TorchRL transform: TTC, PET, hazard events and risk(s).

Everything is computed from the environment's raw kinematics ``("agents", "observation", "kinematics")``
``[*B, A, N, K]`` (columns :class:`drs_torchrl.contract.Kin`, node 0 = the ego AV of each agent's view) in one
vectorised pass over batch, agents and nodes. The formulas and defaults are documented in ``docs/risk.md``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from drs_torchrl.contract import EVENT_NAMES, Keys, Kin, NodeKind
from drs_torchrl.geometry import ttc_from_kinematics, ttc_pet_from_kinematics
from drs_torchrl.geometry.surrogate import _ns

__all__ = ["DCZRiskAnnotator", "forbidden_under_low_ttc"]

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


class DCZRiskAnnotator(Transform):
    """Annotates every agent and step with the DCZ risk of the paper, plus its TTC, PET and event diagnostics.

    Per agent (ego node 0 of its ego-centric view) it computes:

    * ``ttc``: the minimum over vehicle nodes (AVs and BVs) of the exact swept oriented-box TTC
      (:func:`drs_torchrl.geometry.ttc_from_kinematics`), ``inf`` when no vehicle is on a collision course;
    * ``pet``: the minimum over pedestrian nodes of the predicted PET of the two constant-velocity paths
      (:func:`drs_torchrl.geometry.pet_from_kinematics`) whose encroachment starts within ``pet_horizon``; with
      ``vehicle_pet=True`` vehicles on crossing paths join the minimum;
    * ``events``: ``[..., 3]`` bool indicators in the order of :data:`drs_torchrl.contract.EVENT_NAMES`:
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
    all-False is left as it was.

    It works on reset and step inside an env (also in ``ParallelEnv`` workers) and offline through ``forward`` on
    any batch holding the kinematics (e.g. a replay-buffer sample of shape ``[B, A, N, K]``).

    Args:
        tau_v2v: TTC threshold (s) of DCZ membership for vehicle interactions.
        tau_v2p: PET threshold (s) of DCZ membership for pedestrian interactions.
        ttc_scale: TTC (s) at and below which ``TTC_norm`` is 1.
        pet_scale: PET (s) at and below which ``PET_norm`` is 1.
        lambdas: ``(lambda1, lambda2, lambda3)`` weights of the TTC, PET and event terms.
        betas: per-event weights ``beta_k`` in the order of ``EVENT_NAMES``.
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
        if len(betas) != len(EVENT_NAMES) or any(b < 0 for b in betas):
            raise ValueError(f"betas must be {len(EVENT_NAMES)} non-negative weights for {EVENT_NAMES}, got "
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
        inf, tiny = math.inf, 1e-6
        # per event: bounds on [lon, |lat|, accel, on_road, v_toward]; lon > 0 is "ahead" (tiny: strictly ahead)
        self.register_buffer("_event_lo", torch.tensor([
            [tiny, -inf, -inf, -inf, -inf],  # lead_braking
            [tiny, -inf, -inf, 0.5, -inf],  # ped_on_road
            [tiny, self.cut_in_min_offset, -inf, -inf, self.cut_in_lat_speed],  # cut_in
        ]), persistent=False)
        self.register_buffer("_event_hi", torch.tensor([
            [self.lead_range, 0.5 * self.lane_width, self.lead_decel_threshold, inf, inf],
            [self.ped_range, self.ped_lateral_range, inf, inf, inf],
            [self.cut_in_range, self.cut_in_lateral_range, inf, inf, inf],
        ]), persistent=False)
        if self.ttc_mask_threshold is not None:
            if action_table is None:
                from drs_torchrl.envs.actions import ACTION_TABLE as action_table  # envs is a lower room
            self.register_buffer("forbidden", forbidden_under_low_ttc(action_table))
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
        if kin.device.type == "cpu" and not kin.requires_grad and kin.dtype in (torch.float32, torch.float64):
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
        real = kind != NodeKind.PAD
        real[..., 0] = False  # the ego itself
        if node_mask is not None:
            real = real & node_mask
        is_ped = real & (kind == NodeKind.PED)
        is_veh = real ^ is_ped  # AVs and BVs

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

        # hazard events, each a box constraint on per-node features in the ego's road frame:
        # [lon (m ahead along the road), |lat| (m from the ego lane centre), accel, on_road, v_toward (m/s)]
        dx, dy = x - x[..., :1], y - y[..., :1]
        if self.road_heading is None:
            h0 = heading[..., :1]
            lon = dx * xp.cos(h0) + dy * xp.sin(h0)
        else:
            h0 = self.road_heading
            lon = dx * self._road_dir_f[0] + dy * self._road_dir_f[1]
        rel_h = heading - h0
        # lateral speed towards the ego lane centre, now or after `cut_in_lookahead` s of the current yaw rate
        sin_h = xp.sin(xp.stack((rel_h, rel_h + yaw_rate * self.cut_in_lookahead), -1))
        v_toward = xp.amax(sin_h * (speed * -xp.sign(lat))[..., None], -1)
        feats = xp.stack((lon, xp.abs(lat), accel, on_road, v_toward), -1)[..., None, :]  # [..., N, 1, 5]
        inside = xp.all((feats >= c["_event_lo"]) & (feats <= c["_event_hi"]), -1)  # [..., N, 3]
        events = xp.any(inside & xp.stack((is_veh, is_ped, is_veh), -1), -2)

        risk = self._risk(tp, events, c)
        if self.mask_front_only:
            mask_ttc = xp.amin(xp.where(lon > 0, ttc_veh, math.inf), -1)[..., None]
        else:
            mask_ttc = tp[..., :1]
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
        if action_mask.shape[-1] != self.forbidden.shape[0]:
            raise ValueError(f"action mask has {action_mask.shape[-1]} actions but the action table has "
                             f"{self.forbidden.shape[0]}; pass the env's action_table.")
        new = action_mask & ~((ttc < self.ttc_mask_threshold) & self._consts(ttc)["forbidden"])
        xp = _ns(new)
        return xp.where(xp.any(new, -1)[..., None], new, action_mask)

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
        observation_spec[self.events_key] = Binary(n=len(EVENT_NAMES), shape=(*lead, len(EVENT_NAMES)),
                                                   dtype=torch.bool, device=dev)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(tau_v2v={self.tau_v2v}, tau_v2p={self.tau_v2p}, lambdas={self.lambdas}, "
                f"betas={tuple(self.betas.tolist())}, w0={self.w0}, ttc_mask_threshold={self.ttc_mask_threshold})")
