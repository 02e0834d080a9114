"""Objectives: the DRS-RL dual task/safety PPO loss, the parameter-norm projection, baseline losses TorchRL lacks."""

from drs_torchrl.objectives.dual_ppo import RATIO_MODES, DualPPOLoss

__all__ = ["DualPPOLoss", "RATIO_MODES"]
from drs_torchrl.objectives.projection import DEFAULT_MAX_NORM, DEFAULT_NORM_RATIO, ParameterNormProjection

__all__ += ["DEFAULT_MAX_NORM", "DEFAULT_NORM_RATIO", "ParameterNormProjection"]
