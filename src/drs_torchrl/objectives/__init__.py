"""Objectives: the DRS-RL dual task/safety PPO loss, the parameter-norm projection, baseline losses TorchRL lacks."""

from drs_torchrl.objectives.dual_ppo import RATIO_MODES, DualPPOLoss
from drs_torchrl.objectives.masked_ppo import MaskedClipPPOLoss, kl_k3, make_cppo_loss, masked_standardize
from drs_torchrl.objectives.ppo_lagrangian import COST_KEY, COST_VALUE_KEY, PPOLagrangianLoss, make_cost_critic
from drs_torchrl.objectives.projection import (
    DEFAULT_HEADROOM, DEFAULT_MAX_NORM, DEFAULT_NORM_RATIO, DEFAULT_PIN_PATIENCE, DEFAULT_SAFETY_HEADROOM,
    ParameterNormProjection, ProjectionPinMonitor,
)

__all__ = [
    "COST_KEY",
    "COST_VALUE_KEY",
    "DEFAULT_HEADROOM",
    "DEFAULT_MAX_NORM",
    "DEFAULT_NORM_RATIO",
    "DEFAULT_PIN_PATIENCE",
    "DEFAULT_SAFETY_HEADROOM",
    "DualPPOLoss",
    "MaskedClipPPOLoss",
    "PPOLagrangianLoss",
    "ParameterNormProjection",
    "ProjectionPinMonitor",
    "RATIO_MODES",
    "kl_k3",
    "make_cost_critic",
    "make_cppo_loss",
    "masked_standardize",
]
