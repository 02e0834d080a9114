"""On-policy risk-prioritised minibatches over the current rollout: :class:`RiskRolloutMinibatcher`."""

from __future__ import annotations

from typing import Any, Iterator

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from drs_torchrl._checks import missing_key
from drs_torchrl.contract import Keys
from drs_torchrl.data._priority import check_agent_reduction, check_exponents, refuse_reduction_kwarg
from drs_torchrl.data.buffers import RiskReplayBuffer, make_risk_replay_buffer
from drs_torchrl.data.permutation import RiskPermutationSampler
from drs_torchrl.data.prioritized import RiskPrioritizedSampler

__all__ = ["RiskRolloutMinibatcher"]


class RiskRolloutMinibatcher:
    """On-policy risk-prioritised minibatches: the current rollout is the buffer.

    ``set_rollout(rollout)`` flattens the rollout's batch dims (e.g. ``[n_envs, T]``) and stores it in a
    :func:`make_risk_replay_buffer` buffer sized to it (rebuilt only when the size changes); iterating yields one
    epoch of minibatches, each carrying ``"index"`` and ``"priority_weight"``:

    - ``without_replacement=False`` (the paper, :class:`RiskPrioritizedSampler`): ``num_minibatches`` (default
      ``ceil(n / minibatch_size)``) i.i.d. risk-weighted draws of ``minibatch_size`` items, with IS weights;
    - ``without_replacement=True`` (:class:`RiskPermutationSampler`): a risk-weighted random permutation cut into
      minibatches; every item appears exactly once per epoch (weights 1).

    Compute advantages (GAE) on the whole rollout before ``set_rollout``: a minibatch is a set of time steps, not
    a trajectory.

    Args:
        minibatch_size (int): items (time steps of all agents) per minibatch.

    Keyword Args:
        num_minibatches (int, optional): minibatches per epoch in with-replacement mode.
        without_replacement (bool, optional): weighted-permutation mode. Defaults to ``False``.
        drop_last (bool, optional): drop an epoch's last incomplete minibatch (permutation mode).
        kappa, beta, floor, agent_reduction, risk_key, mask_key: see :class:`RiskPrioritizedSampler` (``beta``
            is unused without replacement: the weights are 1).
        generator (torch.Generator, optional): random generator of the draws.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.data import RiskRolloutMinibatcher
        >>> rollout = TensorDict(
        ...     {"agents": {"risk": torch.rand(2, 10, 2, 1), "mask": torch.ones(2, 10, 2, dtype=torch.bool)}},
        ...     [2, 10],
        ... )
        >>> mb = RiskRolloutMinibatcher(8, without_replacement=True, generator=torch.Generator().manual_seed(0))
        >>> mb.set_rollout(rollout)
        >>> [b.batch_size[0] for b in mb], len(mb)
        ([8, 8, 4], 3)
    """

    def __init__(
        self,
        minibatch_size: int,
        *,
        num_minibatches: int | None = None,
        without_replacement: bool = False,
        drop_last: bool = False,
        kappa: float = 1.0,
        beta: float = 1.0,
        floor: float = 1e-3,
        agent_reduction: str = "max",
        risk_key: NestedKey = Keys.risk,
        mask_key: NestedKey | None = Keys.mask,
        generator: torch.Generator | None = None,
        **kwargs: Any,
    ) -> None:
        refuse_reduction_kwarg(type(self).__name__, kwargs)
        if isinstance(minibatch_size, bool) or not isinstance(minibatch_size, int) or minibatch_size <= 0:
            raise ValueError(f"minibatch_size must be an integer > 0, got {minibatch_size!r}.")
        check_exponents(kappa, beta)  # at construction, not at the first set_rollout
        check_agent_reduction(agent_reduction)
        if num_minibatches is not None and num_minibatches <= 0:
            raise ValueError(f"num_minibatches must be > 0 or None, got {num_minibatches}.")
        if num_minibatches is not None and without_replacement:
            raise ValueError(
                "num_minibatches is fixed by the rollout size in without-replacement mode; leave it None."
            )
        self.minibatch_size = int(minibatch_size)
        self.num_minibatches = num_minibatches
        self._sampler_kwargs = dict(
            kappa=kappa,
            beta=beta,
            floor=floor,
            agent_reduction=agent_reduction,
            risk_key=risk_key,
            mask_key=mask_key,
            without_replacement=without_replacement,
        )
        self.drop_last = drop_last
        self.generator = generator
        self.buffer: RiskReplayBuffer | None = None
        self._n = 0

    @property
    def sampler(self) -> RiskPrioritizedSampler | RiskPermutationSampler:
        """The buffer's sampler (e.g. for a beta scheduler); needs a rollout first."""
        if self.buffer is None:
            raise RuntimeError("Call set_rollout(rollout) first.")
        return self.buffer.sampler

    def set_rollout(self, rollout: TensorDictBase) -> None:
        """Replaces the buffer content with ``rollout`` (any batch shape; flattened)."""
        risk_key = self._sampler_kwargs["risk_key"]
        if rollout.get(risk_key, None) is None:  # else the first draw fails ("written without a risk priority")
            raise missing_key("RiskRolloutMinibatcher.set_rollout", "risk", risk_key, "Put DCZRiskAnnotator in the "
                              "env's transforms (make_env(..., transforms=[DCZRiskAnnotator()])), or pass risk_key= "
                              "naming the entry that holds the risk.", where="the rollout", keys=rollout.keys())
        flat = rollout.reshape(-1)
        n = flat.batch_size[0]
        if n == 0:
            raise ValueError("set_rollout got an empty rollout.")
        if self.buffer is None or n != self._n:
            self.buffer = make_risk_replay_buffer(
                n, batch_size=self.minibatch_size, generator=self.generator, **self._sampler_kwargs
            )
            if self._sampler_kwargs["without_replacement"]:
                self.buffer.sampler.drop_last = self.drop_last
            self._n = n
        else:
            self.buffer.empty()
        self.buffer.extend(flat)

    def __len__(self) -> int:
        if self._sampler_kwargs["without_replacement"]:
            return self._n // self.minibatch_size if self.drop_last else -(self._n // -self.minibatch_size)
        if self.num_minibatches is not None:
            return self.num_minibatches
        return -(self._n // -self.minibatch_size)

    def __iter__(self) -> Iterator[TensorDictBase]:
        if self.buffer is None:
            raise RuntimeError("Call set_rollout(rollout) before iterating.")
        if self._sampler_kwargs["without_replacement"]:
            yield from self.buffer
            return
        for _ in range(len(self)):
            yield self.buffer.sample()
