"""Replay for drs_torchrl: risk-aware prioritised sampling (off-policy buffers and on-policy minibatches).

Modules by concern: ``prioritized`` (:class:`RiskPrioritizedSampler`), ``permutation``
(:class:`RiskPermutationSampler`), ``buffers`` (:class:`RiskReplayBuffer`, :func:`make_risk_replay_buffer`),
``minibatch`` (:class:`RiskRolloutMinibatcher`); ``samplers`` re-exports all of them.
"""

from drs_torchrl.data.samplers import (
    AGENT_REDUCTIONS,
    RiskPermutationSampler,
    RiskPrioritizedSampler,
    RiskReplayBuffer,
    RiskRolloutMinibatcher,
    make_risk_replay_buffer,
)

__all__ = [
    "AGENT_REDUCTIONS",
    "RiskPermutationSampler",
    "RiskPrioritizedSampler",
    "RiskReplayBuffer",
    "RiskRolloutMinibatcher",
    "make_risk_replay_buffer",
]
