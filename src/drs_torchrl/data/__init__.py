"""Replay for drs_torchrl: risk-aware prioritised sampling (off-policy buffers and on-policy minibatches)."""

from drs_torchrl.data.samplers import (
    RiskPermutationSampler,
    RiskPrioritizedSampler,
    RiskRolloutMinibatcher,
    make_risk_replay_buffer,
)

__all__ = ["RiskPermutationSampler", "RiskPrioritizedSampler", "RiskRolloutMinibatcher", "make_risk_replay_buffer"]
