"""The risk replay buffer: :class:`RiskReplayBuffer` and :func:`make_risk_replay_buffer`."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.storages import Storage

from drs_torchrl._checks import wrong_shape
from drs_torchrl.contract import Keys
from drs_torchrl.data._priority import _RiskPriorities, check_exponents, refuse_reduction_kwarg
from drs_torchrl.data.permutation import RiskPermutationSampler
from drs_torchrl.data.prioritized import RiskPrioritizedSampler

__all__ = ["RiskReplayBuffer", "make_risk_replay_buffer"]


class RiskReplayBuffer(TensorDictReplayBuffer):
    """A :class:`~torchrl.data.TensorDictReplayBuffer` whose priority updates keep the per-agent risk per agent.

    TorchRL's ``update_tensordict_priority`` (and ``add``, which calls it) reduces a multi-element priority over all
    its elements with the sampler's ``reduction`` before the sampler sees it: for the risk samplers that would
    count finished agents' (meaningless) risks. This buffer hands the per-agent priority ``[n, A, 1]`` to the
    sampler's ``update_priority`` as ``extend`` does, so the sampler reduces over the agents alive in the stored
    mask: ``extend`` and ``update_tensordict_priority`` give the same priorities. With any other sampler it is
    TorchRL's buffer.

    Everything else (``extend``, ``sample``, checkpoints, ``empty``) is TorchRL's.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.data import make_risk_replay_buffer
        >>> rb = make_risk_replay_buffer(10, batch_size=2)
        >>> data = TensorDict({"agents": {"risk": torch.tensor([[0.1, 0.9]]).unsqueeze(-1),
        ...                               "mask": torch.tensor([[True, False]])}}, [1])  # AV 1 has finished
        >>> _ = rb.extend(data)
        >>> rb.sampler.priorities([0])
        tensor([0.1000])
        >>> batch = rb.sample()  # holds "index", the risk and the mask
        >>> rb.update_tensordict_priority(batch)
        >>> rb.sampler.priorities([0])  # not 0.9: the finished agent still does not count
        tensor([0.1000])
    """

    def _check_risk_shape(self, data: TensorDictBase) -> None:
        """A per-agent risk is ``[*batch, A, 1]`` or ``[*batch, A]`` (``.shape`` only: runs on every extend)."""
        risk = data.get(self.priority_key, None) if isinstance(self.sampler, _RiskPriorities) else None
        if risk is None or not hasattr(risk, "ndim"):
            return
        extra = risk.ndim - data.ndim
        if extra > 2 or (extra == 2 and risk.shape[-1] != 1):
            lead = tuple(data.batch_size)
            raise wrong_shape(type(self).__name__, "risk", self.priority_key, risk.shape,
                              f"{lead + ('A', 1)} or {lead + ('A',)} (one risk per agent, as DCZRiskAnnotator writes "
                              "it)", "Write one risk per agent there (e.g. risk[..., :1] or risk.amax(-1, keepdim="
                              "True)), or build the buffer with risk_key= naming such an entry.")
        mask = data.get(self.sampler.mask_key, None) if self.sampler.mask_key is not None else None
        if extra >= 1 and mask is not None and mask.ndim > data.ndim and mask.shape[data.ndim] != risk.shape[data.ndim]:
            raise wrong_shape(type(self).__name__, "risk", self.priority_key, risk.shape,
                              f"{mask.shape[data.ndim]} agents, those of the agent mask {self.sampler.mask_key!r} of "
                              f"shape {tuple(mask.shape)}", "Write the risk and the mask of the same agents (both "
                              "from one env's output), or build the buffer with mask_key=None.")

    def extend(self, data, *args, **kwargs):
        if isinstance(data, TensorDictBase):
            self._check_risk_shape(data)
        return super().extend(data, *args, **kwargs)

    def update_tensordict_priority(self, data: TensorDictBase) -> None:
        """Sets the priorities of the items ``data["index"]`` from ``data[priority_key]`` (per agent or per item)."""
        if not isinstance(self.sampler, _RiskPriorities):
            return super().update_tensordict_priority(data)
        self._check_risk_shape(data)
        priority = data.get(self.priority_key, None)
        if priority is None:
            raise KeyError(f"update_tensordict_priority: the data has no priority at {self.priority_key!r} (the "
                           "buffer's priority_key); write the per-agent risk there first.")
        index = data.get("index", None)
        if index is None:
            raise KeyError("update_tensordict_priority: the data has no 'index' entry; pass a sample of this "
                           "buffer (or the data after extend, which writes it).")
        nd = self.storage.ndim
        if data.ndim == 0:  # one item (add): the priority is [A(, 1)]
            index, priority = index.reshape(1, *index.shape), priority.unsqueeze(0)
        elif data.ndim > 1 and nd == 1:  # e.g. a [n_envs, T] batch of a flat storage
            index, priority = index.reshape(-1), priority.flatten(0, data.ndim - 1)
        elif nd > 1 and index.ndim > 2:  # [..., nd] indices of a batch with several dims
            index, priority = index.reshape(-1, nd), priority.flatten(0, data.ndim - 1)
        self.update_priority(index, priority)


def make_risk_replay_buffer(
    capacity: int,
    *,
    batch_size: int | None = None,
    kappa: float = 1.0,
    beta: float = 1.0,
    floor: float = 1e-3,
    agent_reduction: str = "max",
    risk_key: NestedKey = Keys.risk,
    mask_key: NestedKey | None = Keys.mask,
    without_replacement: bool = False,
    storage: Storage | None = None,
    generator: torch.Generator | None = None,
    **buffer_kwargs: Any,
) -> RiskReplayBuffer:
    """Builds a :class:`RiskReplayBuffer` (a :class:`~torchrl.data.TensorDictReplayBuffer`) prioritised by risk.

    The buffer's ``priority_key`` is the risk key, so ``rb.extend(env_batch)`` sets each item's priority from
    ``env_batch[risk_key]`` (reduced over alive agents) and ``rb.sample()`` writes ``"priority_weight"``.
    With ``kappa=0`` it samples uniformly (same buffer, for the baselines' uniform replay). The sampler is a
    :class:`RiskPrioritizedSampler`, or a :class:`RiskPermutationSampler` with ``without_replacement=True``
    (which has no IS weights: ``beta`` is then unused).

    Args:
        capacity (int): buffer (and sampler) capacity.

    Keyword Args:
        batch_size (int, optional): default sample size.
        kappa, beta, floor, agent_reduction, risk_key, mask_key: see :class:`RiskPrioritizedSampler`.
        without_replacement (bool, optional): a :class:`RiskPermutationSampler` (one weighted permutation per
            epoch) instead. Defaults to ``False``.
        storage (Storage, optional): defaults to ``LazyTensorStorage(capacity)``.
        generator (torch.Generator, optional): the buffer's random generator.
        **buffer_kwargs: forwarded to :class:`~torchrl.data.TensorDictReplayBuffer` (``reduction=`` is refused
            with the fix: the reduction over agents is ``agent_reduction``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.data import make_risk_replay_buffer
        >>> rb = make_risk_replay_buffer(1000, batch_size=4, generator=torch.Generator().manual_seed(0))
        >>> td = TensorDict({"agents": {"risk": torch.rand(10, 2, 1), "mask": torch.ones(10, 2, dtype=torch.bool)}}, [10])
        >>> _ = rb.extend(td)
        >>> sorted(rb.sample().keys())
        ['agents', 'index', 'priority_weight']
    """
    refuse_reduction_kwarg("make_risk_replay_buffer", {k: v for k, v in buffer_kwargs.items() if k == "reduction"})
    check_exponents(kappa, beta)
    common = dict(kappa=kappa, floor=floor, agent_reduction=agent_reduction, risk_key=risk_key, mask_key=mask_key)
    if without_replacement:
        sampler = RiskPermutationSampler(capacity, **common)
    else:
        sampler = RiskPrioritizedSampler(capacity, beta=beta, **common)
    if storage is None:
        storage = LazyTensorStorage(capacity)
    return RiskReplayBuffer(
        storage=storage,
        sampler=sampler,
        priority_key=risk_key,
        batch_size=batch_size,
        generator=generator,
        **buffer_kwargs,
    )
