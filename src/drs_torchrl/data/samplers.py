"""Risk-aware prioritised replay (the paper's "Risk-Aware Prioritized Experience Replay").

The paper maps the risk of a state to its sampling probability, ``p_i = risk_i / sum_j risk_j`` with every risk at
least the minimum risk ``w_0`` (the ``floor``), so rare safety-critical moments are learned from more often, and
corrects the bias with importance-sampling (IS) weights (Algorithm 1). Two TorchRL samplers carry that rule, both
with priorities set at insertion from the per-agent risk written by the risk annotator (reduced over the agents
alive in each transition):

* :class:`RiskPrioritizedSampler` (``drs_torchrl.data.prioritized``) - the paper's i.i.d. draws with IS weights,
  on TorchRL's :class:`~torchrl.data.PrioritizedSampler` (off-policy replay, and on-policy minibatches with
  replacement);
* :class:`RiskPermutationSampler` (``drs_torchrl.data.permutation``) - a risk-weighted random permutation per
  epoch (on-policy minibatches without replacement, IS weights 1).

:class:`RiskReplayBuffer` and :func:`make_risk_replay_buffer` (``drs_torchrl.data.buffers``) hold either, with
priority updates that honour the agent mask on every path; :class:`RiskRolloutMinibatcher`
(``drs_torchrl.data.minibatch``) is the on-policy face: the current rollout is the buffer, and each epoch draws
risk-weighted minibatches from it. The shared per-agent reduction is in ``drs_torchrl.data._priority``.

This module re-exports them (it held all of them before they were split by concern).

See ``docs/replay_and_baselines.md`` for the deliberate differences from the paper.
"""

from drs_torchrl.data._priority import AGENT_REDUCTIONS
from drs_torchrl.data.buffers import RiskReplayBuffer, make_risk_replay_buffer
from drs_torchrl.data.minibatch import RiskRolloutMinibatcher
from drs_torchrl.data.permutation import RiskPermutationSampler
from drs_torchrl.data.prioritized import RiskPrioritizedSampler

__all__ = [
    "AGENT_REDUCTIONS",
    "RiskPermutationSampler",
    "RiskPrioritizedSampler",
    "RiskReplayBuffer",
    "RiskRolloutMinibatcher",
    "make_risk_replay_buffer",
]
