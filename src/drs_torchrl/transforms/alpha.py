"""The safety weighting factor alpha(s) of the hybrid policy, as a TorchRL transform."""

from __future__ import annotations

import warnings

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from drs_torchrl._checks import missing_key, wrong_dtype, wrong_shape
from drs_torchrl.contract import Keys

__all__ = ["AlphaScheduler"]

NestedKey = str | tuple[str, ...]

_MODES = ("piecewise", "smooth")


class AlphaScheduler(Transform):
    """Maps ``risk(s)`` to the safety weighting factor ``alpha(s)`` of ``pi_task + alpha * (pi_safe - pi_task)``.

    ``mode="piecewise"`` is the paper's rule: ``alpha = alpha0`` if ``risk >= tau_risk`` else ``1 - alpha0``.
    ``mode="smooth"`` moves between the same two levels along a sigmoid of temperature ``temperature``:
    ``alpha = (1 - alpha0) + (2 * alpha0 - 1) * sigmoid((risk - tau_risk) / temperature)``.

    Args:
        alpha0: the high level, in the open interval (0.5, 1) (paper).
        tau_risk: the risk threshold, in (0, 1].
        mode: ``"piecewise"`` (default) or ``"smooth"``.
        temperature: sigmoid temperature (> 0) of the smooth mode; 0.01 reproduces a steep switch.
        risk_key: input key (default ``Keys.risk``); alpha_key: output key (default ``Keys.alpha``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.transforms import AlphaScheduler
        >>> td = TensorDict({"agents": {"risk": torch.tensor([[0.1], [0.9]])}})
        >>> AlphaScheduler(alpha0=0.8, tau_risk=0.5)(td)["agents", "alpha"].squeeze(-1)
        tensor([0.2000, 0.8000])
        >>> AlphaScheduler(alpha0=0.8, tau_risk=0.5, mode="smooth", temperature=0.1)(td)["agents", "alpha"].squeeze(-1)
        tensor([0.2108, 0.7892])
    """

    def __init__(
        self,
        alpha0: float = 0.8,
        tau_risk: float = 0.5,
        *,
        mode: str = "piecewise",
        temperature: float = 0.01,
        risk_key: NestedKey = Keys.risk,
        alpha_key: NestedKey = Keys.alpha,
    ) -> None:
        if not 0.5 < alpha0 < 1.0:
            raise ValueError(f"alpha0 must lie in the open interval (0.5, 1) (paper), got alpha0={alpha0!r}.")
        if not 0.0 < tau_risk <= 1.0:
            raise ValueError(f"tau_risk must lie in (0, 1] (risk is in [w0, 1]), got tau_risk={tau_risk!r}.")
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got mode={mode!r}.")
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got temperature={temperature!r}.")
        super().__init__(in_keys=[risk_key], out_keys=[alpha_key])
        self.alpha0, self.tau_risk, self.mode, self.temperature = float(alpha0), float(tau_risk), mode, float(
            temperature)
        self.risk_key, self.alpha_key = risk_key, alpha_key

    def alpha(self, risk: torch.Tensor) -> torch.Tensor:
        """``alpha(risk)``, elementwise, in ``[1 - alpha0, alpha0]``.

        A NaN risk fails safe: it gets the highest safety weight ``alpha0`` (and a ``RuntimeWarning``), never the
        lowest.
        """
        lo, hi = 1.0 - self.alpha0, self.alpha0
        if self.mode == "piecewise":
            if risk.device.type == "cpu" and not risk.requires_grad:  # per-step tensors: NumPy has less overhead
                r = risk.numpy()
                nan = np.isnan(r)
                if nan.any():
                    self._warn_nan(int(nan.sum()))
                return torch.from_numpy(np.where((r >= self.tau_risk) | nan, r.dtype.type(hi), r.dtype.type(lo)))
            nan = torch.isnan(risk)
            if bool(nan.any()):
                self._warn_nan(int(nan.sum()))
            return torch.where((risk >= self.tau_risk) | nan, hi, lo).to(risk.dtype)
        nan = torch.isnan(risk)
        if bool(nan.any()):
            self._warn_nan(int(nan.sum()))
        return torch.where(nan, hi, lo + (hi - lo) * torch.sigmoid((risk - self.tau_risk) / self.temperature))

    def _warn_nan(self, n: int) -> None:
        warnings.warn(f"AlphaScheduler: {n} NaN risk value(s); they get the highest safety weight alpha0={self.alpha0} "
                      "(fail safe). NaN risk means NaN/inf kinematics upstream.", RuntimeWarning, stacklevel=3)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        risk = tensordict.get(self.risk_key, None)
        if risk is None:
            raise missing_key(
                "AlphaScheduler", "risk", self.risk_key, "Put DCZRiskAnnotator (or another transform writing the "
                "risk) before it, or pass risk_key= naming the entry that holds the risk.",
                keys=tensordict.keys(True, True))
        if not risk.is_floating_point():  # an integer or bool risk would give alpha 0 (or True) silently
            raise wrong_dtype("AlphaScheduler", "risk", self.risk_key, risk.dtype, "a floating-point dtype",
                              "The risk is a number in [w0, 1] (DCZRiskAnnotator writes float32); an integer or bool "
                              "risk loses it. Write it as a float (risk.float()).")
        if risk.ndim == 0 or risk.shape[-1] != 1:
            raise wrong_shape("AlphaScheduler", "risk", self.risk_key, risk.shape, "[..., 1] (one risk per agent, "
                              "as DCZRiskAnnotator writes it)", "Write one risk per agent with a trailing dim of 1 "
                              "(e.g. risk[..., :1] or risk.amax(-1, keepdim=True)), or point risk_key= at such an "
                              "entry.")
        tensordict.set(self.alpha_key, self.alpha(risk))
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Schedules alpha offline on any batch holding the risk key."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.risk_key not in observation_spec.keys(True, True):
            raise KeyError(f"AlphaScheduler needs {self.risk_key!r} in the observation spec: append it after "
                           "DCZRiskAnnotator (or another transform writing the risk).")
        risk_spec = observation_spec[self.risk_key]
        observation_spec[self.alpha_key] = Bounded(low=1.0 - self.alpha0, high=self.alpha0, shape=risk_spec.shape,
                                                   dtype=risk_spec.dtype, device=risk_spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(alpha0={self.alpha0}, tau_risk={self.tau_risk}, mode={self.mode!r}, "
                f"temperature={self.temperature})")
