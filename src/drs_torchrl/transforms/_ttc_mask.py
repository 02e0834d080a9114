"""Constraint (e) of the paper's action mask: no accelerating or holding while the TTC to a vehicle ahead is low.

:func:`forbidden_under_low_ttc` says which actions the constraint removes, :func:`mask_low_ttc` applies it to a mask,
:class:`LowTTCActionMask` is the constraint as its own TorchRL transform (the DCZ annotator applies the same rule to
the TTCs it has computed when given ``ttc_mask_threshold``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs.transforms import Transform

from drs_torchrl.contract import Keys, Kin
from drs_torchrl.geometry import ttc_from_kinematics
from drs_torchrl.geometry.surrogate import _ns
from drs_torchrl._checks import missing_key
from drs_torchrl.transforms._dcz_terms import (
    DEFAULT_ROAD_HEADING,
    FROM_ENV,
    attached_env,
    check_action_mask,
    check_kinematics,
    front_ttc,
    longitudinal,
    node_roles,
    road_of_env,
    via_numpy,
)

__all__ = ["LowTTCActionMask", "forbidden_under_low_ttc", "mask_low_ttc"]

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


def _table_or_default(action_table):
    if action_table is None:
        from drs_torchrl.envs.actions import ACTION_TABLE as action_table  # envs is a lower room
    return forbidden_under_low_ttc(action_table)


class LowTTCActionMask(Transform):
    """Constraint (e) of the paper as its own transform: no accelerating or holding under a low TTC.

    While the TTC to a vehicle ahead of the ego (``front_only``; any vehicle otherwise) is below ``threshold``, the
    actions of :func:`forbidden_under_low_ttc` leave the action mask; braking and steering stay legal, and a row
    that would become all-False is left as it was. The TTC is computed from the raw kinematics as in
    :class:`DCZRiskAnnotator` (which applies the same rule itself when given ``ttc_mask_threshold``, from the TTCs it
    has already computed); so ``[DCZRiskAnnotator(), LowTTCActionMask(1.2)]`` masks exactly as
    ``[DCZRiskAnnotator(ttc_mask_threshold=1.2)]``.

    The road frame follows the env as the annotator's does: ``road_heading`` left unset (``"env"``) is the
    registered scenario's of the env the transform is attached to (read when it gets its parent, and again at reset
    if it was attached before its env was complete), and 0 (roads along +x) offline or on an env of no registered
    scenario. So the two transforms judge "ahead" in the same frame on any road, not only on roads along x.

    Args:
        threshold: TTC (s) under which the constraint applies.
        front_only: only vehicles whose centre is ahead of the ego (in the road frame) count.
        road_heading: heading (rad) of the road frame in which "ahead" is judged; ``"env"`` (or leaving it
            unset): the parent env's scenario's (0 without one), as :class:`DCZRiskAnnotator`'s default; ``None``:
            each ego's own heading. An explicit value wins, even one that differs from the env's.
        action_table: ``[n_actions, 2]`` (accel, steering); default ``drs_torchrl.envs.actions.ACTION_TABLE``.
        kinematics_key, node_mask_key, action_mask_key: TensorDict keys (defaults from ``contract.Keys``).

    Raises:
        ValueError: a threshold that is not > 0, or a ``road_heading`` that is neither a number, ``None`` nor
            ``"env"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.contract import KIN_FEATURES, N_ACTIONS, Kin, NodeKind
        >>> from drs_torchrl.transforms import LowTTCActionMask
        >>> kin = torch.zeros(1, 2, KIN_FEATURES)  # 1 agent, 2 nodes: a stopped car 10 m ahead at 15 m/s: TTC 0.37 s
        >>> kin[..., Kin.LENGTH], kin[..., Kin.WIDTH], kin[..., Kin.KIND] = 4.5, 1.8, NodeKind.AV
        >>> kin[0, 0, Kin.SPEED], kin[0, 1, Kin.X] = 15.0, 10.0
        >>> amask = torch.ones(1, N_ACTIONS, dtype=torch.bool)
        >>> td = TensorDict({"agents": {"observation": {"kinematics": kin}, "action_mask": amask}})
        >>> LowTTCActionMask(1.2)(td)["agents", "action_mask"][0, 0].item()  # hold is forbidden
        False
        >>> from drs_torchrl.envs import make_env
        >>> env = make_env("lveb", n_av=1, horizon=5, transforms=[LowTTCActionMask(1.2)])
        >>> LowTTCActionMask().road_heading, env.transform[0].road_heading  # offline: 0; attached: the scenario's
        (0.0, 0.0)
        >>> env.close()
    """

    def __init__(self, threshold: float = 1.2, *, front_only: bool = True, road_heading: float | str | None = FROM_ENV,
                 action_table: Tensor | None = None, kinematics_key: NestedKey = Keys.kinematics,
                 node_mask_key: NestedKey = Keys.node_mask, action_mask_key: NestedKey = Keys.action_mask) -> None:
        super().__init__(in_keys=[kinematics_key, node_mask_key, action_mask_key], out_keys=[action_mask_key])
        if not threshold > 0:
            raise ValueError(f"threshold must be > 0 (s), got {threshold!r}.")
        if isinstance(road_heading, str) and road_heading != FROM_ENV:
            raise ValueError(f"road_heading must be a heading (rad), None (each ego's own) or 'env' (the parent "
                             f"env's scenario's), got {road_heading!r}.")
        self.threshold, self.front_only = float(threshold), bool(front_only)
        self._road_heading_arg, self._road_from_env = road_heading, False
        self._set_heading(DEFAULT_ROAD_HEADING if road_heading == FROM_ENV else road_heading)
        self.kinematics_key, self.node_mask_key, self.action_mask_key = kinematics_key, node_mask_key, action_mask_key
        self.register_buffer("forbidden", _table_or_default(action_table))

    def _set_heading(self, road_heading: float | None) -> None:
        self.road_heading = None if road_heading is None else float(road_heading)
        rh = 0.0 if self.road_heading is None else self.road_heading
        self._road_dir = (math.cos(rh), math.sin(rh))

    def resolve_road(self, env: Any = None) -> float | None:
        """Reads an unset ``road_heading`` (``"env"``) from an env's scenario, as
        :meth:`DCZRiskAnnotator.resolve_road` does; ``env`` defaults to the container the transform is attached to.
        An env of no registered scenario (or none) leaves the current value.

        Returns:
            The road heading in use (rad; ``None``: each ego's own).
        """
        if self._road_heading_arg == FROM_ENV:
            road = road_of_env(attached_env(self) if env is None else env)
            if road is not None:
                self._road_from_env = True
                self._set_heading(road[1])
        return self.road_heading

    def set_container(self, container: Transform | Any) -> None:
        super().set_container(container)
        self.resolve_road()

    def ttc(self, kin, node_mask=None):
        """``[..., 1]`` TTC (s) the constraint judges, from ``[..., N, K]`` kinematics (NumPy or torch)."""
        xp = _ns(kin)
        col = xp.unbind(kin)
        _, _, is_veh = node_roles(xp, col[Kin.KIND], node_mask)
        ttc_veh = xp.where(is_veh, ttc_from_kinematics(kin, False), math.inf)
        lon, _ = longitudinal(xp, col[Kin.X], col[Kin.Y], col[Kin.HEADING], self.road_heading, self._road_dir)
        return front_ttc(xp, ttc_veh, lon, self.front_only)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        kin, mask = check_kinematics("LowTTCActionMask", tensordict, self.kinematics_key, self.node_mask_key)
        amask = tensordict.get(self.action_mask_key, None)
        if amask is None:
            raise missing_key("LowTTCActionMask", "action mask", self.action_mask_key,
                              "Apply it to an env that writes the action mask (the MASCS env does), or pass "
                              "action_mask_key= naming the mask.")
        check_action_mask("LowTTCActionMask", amask, self.action_mask_key, self.forbidden.shape[0])
        if via_numpy(kin):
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
        if not self._road_from_env:  # attached before its env was complete: read the road now
            self.resolve_road()
        return self._call(tensordict_reset)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(threshold={self.threshold}, front_only={self.front_only}, "
                f"road_heading={self.road_heading})")
