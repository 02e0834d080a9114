"""Reference drivers: rows beside every learned result, through the same env and the same metrics.

* :class:`LookAheadDriver`: a scripted, observation-only look-ahead rule (TensorDict in, ``("agents","action")``
  out, respects ``("agents","action_mask")``). It reads only the ego-centric kinematics of the observation
  (``("agents","observation","kinematics")`` and ``node_mask``), keeps its lane (no steering) and picks, every step,
  the strongest acceleration level whose outcome still lets it stop in time for every hazard ahead:

  - a vehicle (AV or BV) is a *leader* when it is ahead and its box overlaps the ego's corridor now or within
    ``predict_s`` seconds (its lateral velocity extrapolated linearly: a cut-in counts before it arrives); the ego must
    be able to stop behind the point where the leader would stop if it braked at ``other_decel`` (or at its observed
    deceleration when that is stronger): ``gap' + v_l^2 / (2 b_l) - margin >= v' t_r + v'^2 / (2 b)``, with ``'``
    the state after the step, ``b`` = 5 m/s^2 and ``t_r`` one step of reaction plus one half step of
    discretisation;
  - a pedestrian (walking, or standing on the carriageway) is a *stop point* when its linearly extrapolated path
    enters the ego's corridor (half width plus ``ped_margin``) before the ego would have cleared it at its current
    speed plus ``ped_buffer_s``;
  - next to a parked vehicle (stationary, off the driving lanes, beside the corridor: something may be hidden behind
    it) it keeps its speed low enough to be at most ``occluded_speed`` when it passes that vehicle's front end,
    braking comfortably (3 m/s^2);
  - otherwise it drives towards the scenario's desired speed ``v_des``.

* SUMO's own driver model: ``MASCSSimulation(..., av_driver="sumo")`` / ``make_env(..., av_driver="sumo")`` (the
  actions are then ignored; pass any legal action, e.g. :class:`HoldPolicy`).

Examples:
    >>> from drs_torchrl.envs import make_env
    >>> from drs_torchrl.envs.reference import LookAheadDriver
    >>> env = make_env("lveb", n_av=2, horizon=5)
    >>> td = env.rollout(5, LookAheadDriver.for_scenario("lveb"))
    >>> td["agents", "action"].shape
    torch.Size([5, 2])
    >>> env.close()
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from drs_torchrl.contract import Keys, Kin, NodeKind
from drs_torchrl.envs.actions import A_MAX, ACTION_TABLE, HOLD

__all__ = ["LookAheadDriver", "HoldPolicy", "REFERENCE_DRIVERS"]

#: the names the evaluation recipe accepts for the reference rows
REFERENCE_DRIVERS = ("scripted", "sumo", "keep")

# pure longitudinal actions, strongest acceleration first: +5 .. +1, 0, -1 .. -5
_LON = np.array([5, 4, 3, 2, 1, 0, 6, 7, 8, 9, 10])
_LON_ACC = ACTION_TABLE[_LON, 0]


class HoldPolicy(TensorDictModuleBase):
    """Action 0 (hold: keep speed and heading) for every agent; the keep-speed row, and the dummy action of
    ``av_driver="sumo"``."""

    def __init__(self, action_key=Keys.action, action_mask_key=Keys.action_mask) -> None:
        super().__init__()
        self.action_key, self.action_mask_key = action_key, action_mask_key
        self.in_keys, self.out_keys = [action_mask_key], [action_key]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        mask = td.get(self.action_mask_key)
        td.set(self.action_key, torch.full(mask.shape[:-1], HOLD, dtype=torch.int64, device=mask.device))
        return td


class LookAheadDriver(TensorDictModuleBase):
    """Scripted look-ahead rule (see the module doc); a TensorDict module for any batch shape.

    Args:
        v_des: desired speed (m/s); :meth:`for_scenario` takes the scenario's.
        v_max: speed cap (m/s).
        decel: the ego's braking capability used for planning (m/s^2, the action set's maximum).
        other_decel: how hard a leader is assumed able to brake (m/s^2; the scenarios' leads brake at up to 10).
        margin: stopping margin behind a leader's stop point (m).
        ped_margin: extra half width of the corridor for pedestrians (m).
        ped_stop: distance (m) to keep from a pedestrian's crossing point.
        ped_buffer_s: time buffer (s) around the ego's passage for a pedestrian conflict.
        predict_s: horizon (s) of the lateral extrapolation of vehicles (cut-ins).
        occluded_speed: speed cap (m/s) when passing the front end of a parked vehicle beside the corridor
            (``None``: no cap).
        dt: step length (s).
        kinematics_key, node_mask_key, action_mask_key, action_key: TensorDict keys.
    """

    def __init__(
        self,
        v_des: float = 15.0,
        v_max: float = 20.0,
        *,
        decel: float = A_MAX,
        other_decel: float = 10.0,
        margin: float = 1.5,
        ped_margin: float = 0.8,
        ped_stop: float = 2.0,
        ped_buffer_s: float = 1.0,
        predict_s: float = 1.0,
        occluded_speed: float | None = 7.0,
        dt: float = 0.1,
        kinematics_key=Keys.kinematics,
        node_mask_key=Keys.node_mask,
        action_mask_key=Keys.action_mask,
        action_key=Keys.action,
    ) -> None:
        super().__init__()
        self.v_des, self.v_max, self.decel, self.other_decel = float(v_des), float(v_max), float(decel), float(other_decel)
        self.margin, self.ped_margin, self.ped_stop, self.ped_buffer_s = float(margin), float(ped_margin), float(ped_stop), float(ped_buffer_s)
        self.predict_s, self.dt = float(predict_s), float(dt)
        self.occluded_speed = None if occluded_speed is None else float(occluded_speed)
        self.kinematics_key, self.node_mask_key = kinematics_key, node_mask_key
        self.action_mask_key, self.action_key = action_mask_key, action_key
        self.in_keys = [kinematics_key, node_mask_key, action_mask_key]
        self.out_keys = [action_key]

    @classmethod
    def for_scenario(cls, scenario: str, **kwargs) -> "LookAheadDriver":
        """The rule with the scenario's desired and maximum speed."""
        from drs_torchrl.envs.scenarios import SCENARIO_CLASSES

        sc = SCENARIO_CLASSES[scenario]
        kwargs.setdefault("v_des", sc.v_des)
        kwargs.setdefault("v_max", sc.v_max)
        return cls(**kwargs)

    def reset(self) -> None:
        """Stateless (kept for a uniform driver interface)."""

    # ------------------------------------------------------------------ the rule on numpy arrays
    def accelerations(self, kin: np.ndarray, node_mask: np.ndarray) -> np.ndarray:
        """The chosen acceleration (m/s^2, one of the action levels) per view ``[B]`` of ``kin [B, N, K]``."""
        kin = np.asarray(kin, dtype=np.float64)
        m = np.asarray(node_mask, dtype=bool).copy()
        B = kin.shape[0]
        if B == 0:
            return np.zeros(0)
        alive = m[:, 0].copy()
        m[:, 0] = False
        ego = kin[:, 0]
        ex, ey, eh, ev = ego[:, Kin.X, None], ego[:, Kin.Y, None], ego[:, Kin.HEADING, None], ego[:, Kin.SPEED, None]
        el, ew = ego[:, Kin.LENGTH, None], ego[:, Kin.WIDTH, None]
        c, s = np.cos(eh), np.sin(eh)
        dx, dy = kin[..., Kin.X] - ex, kin[..., Kin.Y] - ey
        lon, lat = dx * c + dy * s, -dx * s + dy * c
        dh = kin[..., Kin.HEADING] - eh
        vo = kin[..., Kin.SPEED]
        vlon, vlat = vo * np.cos(dh), vo * np.sin(dh)
        kind = kin[..., Kin.KIND]
        L, W = kin[..., Kin.LENGTH], kin[..., Kin.WIDTH]
        dt, b = self.dt, self.decel
        # ---- leaders (vehicles in the corridor now or within predict_s)
        veh = m & ((kind == NodeKind.AV) | (kind == NodeKind.BV))
        hw = 0.5 * (ew + W) + 0.3
        lat_t = lat + vlat * self.predict_s
        crosses = (np.sign(lat) != np.sign(lat_t)) | (np.abs(lat_t) < hw) | (np.abs(lat) < hw)
        gap = lon - 0.5 * (el + L)
        lead = veh & (lon > 0) & (gap > -0.5 * L) & crosses
        b_o = np.maximum(self.other_decel, -kin[..., Kin.ACCEL])
        v_l = np.maximum(vlon, 0.0)
        # ---- pedestrians: a stop point when their path enters the corridor before the ego has cleared it
        ped = m & (kind == NodeKind.PED) & (lon > -0.5 * el) & (lon < 60.0)
        ped &= (vo > 0.2) | (kin[..., Kin.ON_ROAD] > 0.5)  # a pedestrian standing on the sidewalk is no conflict
        hp = 0.5 * ew + 0.5 * W + self.ped_margin
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = np.where(np.abs(vlat) > 0.05, (-hp - lat) / vlat, np.where(np.abs(lat) < hp, -np.inf, np.inf))
            t2 = np.where(np.abs(vlat) > 0.05, (hp - lat) / vlat, np.where(np.abs(lat) < hp, np.inf, -np.inf))
            t_in, t_out = np.minimum(t1, t2), np.maximum(t1, t2)
            t_clear = np.where(ev > 0.1, (lon + 0.5 * el + 0.5) / np.maximum(ev, 0.1), np.inf)
        ped_conf = ped & (t_out > 0) & (t_in < t_clear + self.ped_buffer_s)
        ped_gap = lon - 0.5 * el - 0.5 * W - self.ped_stop
        # ---- candidates: stop-distance test after one step of each acceleration level
        a = _LON_ACC[None, :, None]  # [1, 11, 1]
        v0 = ev[:, :, None]  # [B, 1, 1]
        v1 = np.clip(v0 + a * dt, 0.0, self.v_max)
        s1 = 0.5 * (v0 + v1) * dt
        need = v1 * 1.5 * dt + v1 ** 2 / (2 * b)  # [B, 11, 1]
        vl1 = np.maximum(v_l - b_o * dt * (kin[..., Kin.ACCEL] < -0.5), 0.0)[:, None]
        room_v = (gap[:, None] + v_l[:, None] * dt - s1 + vl1 ** 2 / (2 * b_o[:, None]) - self.margin)
        room_p = ped_gap[:, None] - s1
        ok_v = np.where(lead[:, None], room_v >= need, True).all(-1)
        ok_p = np.where(ped_conf[:, None], room_p >= need, True).all(-1)
        ok = ok_v & ok_p  # [B, 11]
        if self.occluded_speed is not None:  # parked vehicles beside the corridor: pass their front end slowly
            side_gap = np.abs(lat) - 0.5 * (ew + W)
            parked = veh & (vo < 0.1) & (kin[..., Kin.ON_ROAD] < 0.5) & (side_gap > 0) & (side_gap < 2.0)
            d_front = lon + 0.5 * L - 0.5 * el  # ego front to the parked vehicle's front end
            occ = parked & (d_front > -1.0) & (d_front < 50.0)
            cap2 = self.occluded_speed ** 2 + 2 * 3.0 * np.maximum(d_front[:, None] - s1, 0.0)
            ok &= np.where(occ[:, None], v1 ** 2 <= cap2 + 1e-6, True).all(-1)
        # towards v_des: no level that overshoots it (a gentle -1 above it)
        v = ev[:, 0]
        towards = (v[:, None] + _LON_ACC[None] * dt <= self.v_des + 1e-6) | (_LON_ACC[None] <= -1.0)
        ok &= towards
        first = np.where(ok.any(1), ok.argmax(1), len(_LON) - 1)
        acc = _LON_ACC[first]
        return np.where(alive, acc, 0.0)

    def act_numpy(self, kin, node_mask, action_mask) -> np.ndarray:
        """Actions ``[B]`` for numpy views (``kin [B, N, K]``, ``node_mask [B, N]``, ``action_mask [B, 23]``)."""
        acc = self.accelerations(kin, node_mask)
        mask = np.asarray(action_mask, dtype=bool)
        # the chosen level, else the next weaker acceleration / stronger braking that is legal, else hold
        order = np.argsort(-_LON_ACC)  # strongest acceleration first (== identity for _LON)
        want = np.searchsorted(-_LON_ACC[order], -acc)  # index of the chosen level
        legal = mask[:, _LON[order]]  # [B, 11]
        idx = np.arange(len(_LON))[None]
        below = legal & (idx >= want[:, None])
        pick = np.where(below.any(1), below.argmax(1), -1)
        out = np.where(pick >= 0, _LON[order][np.maximum(pick, 0)], HOLD)
        # hold itself masked (e.g. by a TTC constraint): the strongest legal braking, else any legal action
        bad = ~mask[np.arange(len(out)), out]
        if bad.any():
            for i in np.flatnonzero(bad):
                brakes = [k for k in (10, 9, 8, 7, 6) if mask[i, k]]
                out[i] = brakes[0] if brakes else int(np.flatnonzero(mask[i])[0])
        return out.astype(np.int64)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        kin = td.get(self.kinematics_key)
        nm = td.get(self.node_mask_key)
        am = td.get(self.action_mask_key)
        lead_shape = am.shape[:-1]
        k = kin.detach().cpu().numpy().reshape(-1, *kin.shape[-2:])
        n = nm.detach().cpu().numpy().reshape(-1, nm.shape[-1])
        a = am.detach().cpu().numpy().reshape(-1, am.shape[-1])
        out = self.act_numpy(k, n, a).reshape(lead_shape)
        td.set(self.action_key, torch.as_tensor(out, dtype=torch.int64, device=am.device))
        return td

    def __repr__(self) -> str:
        return f"{type(self).__name__}(v_des={self.v_des}, v_max={self.v_max}, other_decel={self.other_decel})"
