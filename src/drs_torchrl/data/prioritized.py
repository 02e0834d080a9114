"""The paper's risk-prioritised replay with replacement: :class:`RiskPrioritizedSampler`, on TorchRL's
:class:`~torchrl.data.PrioritizedSampler`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import PrioritizedSampler
from torchrl.data.replay_buffers.storages import Storage

from drs_torchrl.contract import Keys
from drs_torchrl.data._priority import _RiskPriorities, check_exponents, refuse_reduction_kwarg

__all__ = ["RiskPrioritizedSampler"]

_EXTRA_STATE_FILE = "risk_sampler_state.pt"


class RiskPrioritizedSampler(_RiskPriorities, PrioritizedSampler):
    r"""Prioritised sampler (with replacement) whose priorities are the (per-transition) risk of the paper.

    Every stored item ``i`` (one time step of all agents) gets the priority

    .. math::
        p_i = \max\big(\mathrm{reduce}_{a \,\in\, \mathrm{alive}(i)} \mathrm{risk}_{i,a},\ w_0\big),
        \qquad P(i) = \frac{p_i^\kappa}{\sum_j p_j^\kappa},

    where ``reduce`` (``agent_reduction``) is ``"max"`` (default: the transition is as critical as its most
    endangered AV), ``"mean"`` or ``"sum"`` (the authors' code sums) over the agents alive at time ``t`` (``mask_key``, default
    ``("agents", "mask")``; finished agents carry zero-filled observations and so meaningless risks). An item with
    no alive agent gets the floor :math:`w_0` (the paper's minimum risk, ``floor > 0``: every item stays
    reachable). ``kappa = 1`` is the paper's rule :math:`p_i / \sum_j p_j`; ``kappa = 0`` is uniform sampling.

    Draws are i.i.d. with probability ``P(i)`` and carry the IS weights
    :math:`w_i = (N P(i))^{-\beta} / \max_j (N P(j))^{-\beta}` under ``"priority_weight"`` (the key TorchRL losses
    and :class:`~torchrl.data.TensorDictReplayBuffer` use). ``beta`` is a property, so TorchRL's
    :class:`~torchrl.data.replay_buffers.scheduler.LinearScheduler` anneals it. For risk-weighted minibatches
    *without* replacement use :class:`RiskPermutationSampler`.

    This is TorchRL's :class:`~torchrl.data.PrioritizedSampler` (``alpha = kappa``, ``eps = 0``) used through its
    public methods: :meth:`update_priority` only turns the per-agent risk into ``p_i`` and hands it to TorchRL's;
    ``sample``, ``state_dict``/``load_state_dict`` and ``dumps``/``loads`` are TorchRL's, plus the sampler's own
    few fields (floor, agent_reduction) in ``risk_sampler_state.pt``. The few TorchRL internals it touches are
    named in comments where they are used, each pinned by a test in ``tests/test_sampler.py``.

    Priorities arrive at insertion: use a :class:`~drs_torchrl.data.RiskReplayBuffer` with
    ``priority_key=sampler.risk_key`` (or :func:`make_risk_replay_buffer`) and ``extend`` it with environment
    batches carrying the per-agent risk ``[..., A, 1]`` and mask ``[..., A]``; its ``update_tensordict_priority``
    hands the per-agent risk to the sampler too, so both paths reduce over the alive agents. A plain
    :class:`~torchrl.data.TensorDictReplayBuffer` extends correctly, but its ``update_tensordict_priority`` and
    ``add`` reduce over every agent with the sampler's TorchRL ``reduction`` before the sampler sees the data; the
    sampler refuses that (reading :attr:`reduction` raises, naming the fix) instead of ignoring the mask.
    Sampling raises if items were written but never got a risk (e.g. the buffer's ``priority_key`` is not the risk
    key), instead of silently using a default.

    Draws use torch's random generator (the buffer's ``generator`` if given, else torch's global one), so
    ``torch.manual_seed`` makes them reproducible.

    Args:
        max_capacity (int): capacity of the storage the sampler serves.
        kappa (float, optional): priority exponent (TorchRL's ``alpha``). Defaults to 1.0 (the paper).
        beta (float, optional): IS-weight exponent. Defaults to 1.0 (full bias correction).

    Keyword Args:
        floor (float, optional): the minimum risk :math:`w_0`, ``> 0``. Defaults to 1e-3.
        agent_reduction (str, optional): reduction over alive agents, one of ``"max"``, ``"mean"``, ``"sum"``.
            Defaults to ``"max"``. (Named apart from TorchRL's buffer-level ``reduction``, which knows no mask;
            passing ``reduction=`` raises a ``TypeError`` naming this argument.)
        risk_key (NestedKey, optional): the per-agent risk entry. Defaults to ``Keys.risk``. The sampler itself
            does not read it; it is the ``priority_key`` the buffer must use.
        mask_key (NestedKey, optional): the per-agent alive mask read from the storage when a per-agent priority
            arrives. ``None`` treats every agent as alive. Defaults to ``Keys.mask``.
        dtype (torch.dtype, optional): dtype of the segment trees. Defaults to ``torch.float``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from drs_torchrl.data import RiskPrioritizedSampler, RiskReplayBuffer
        >>> sampler = RiskPrioritizedSampler(100, kappa=1.0, beta=1.0)
        >>> rb = RiskReplayBuffer(
        ...     storage=LazyTensorStorage(100), sampler=sampler, priority_key=sampler.risk_key, batch_size=8
        ... )
        >>> risk = torch.tensor([[0.1, 0.9], [0.2, 0.3], [0.5, 1.0]]).unsqueeze(-1)  # [T=3, A=2, 1]
        >>> mask = torch.tensor([[True, False], [True, True], [True, True]])  # AV 1 finished at t=0
        >>> _ = rb.extend(TensorDict({"agents": {"risk": risk, "mask": mask}}, [3]))
        >>> sampler.priorities(torch.arange(3))  # max over alive agents
        tensor([0.1000, 0.3000, 1.0000])
        >>> batch = rb.sample()
        >>> batch["priority_weight"].shape, bool(batch["priority_weight"].max() <= 1)
        (torch.Size([8]), True)
        >>> rb.update_tensordict_priority(batch)  # the same data through TorchRL's other path: same priorities
        >>> sampler.priorities(torch.arange(3))
        tensor([0.1000, 0.3000, 1.0000])
    """

    def __init__(
        self,
        max_capacity: int,
        kappa: float = 1.0,
        beta: float = 1.0,
        *,
        floor: float = 1e-3,
        agent_reduction: str = "max",
        risk_key: NestedKey = Keys.risk,
        mask_key: NestedKey | None = Keys.mask,
        dtype: torch.dtype = torch.float,
        **kwargs: Any,
    ) -> None:
        refuse_reduction_kwarg(type(self).__name__, kwargs)
        if not isinstance(max_capacity, int) or max_capacity <= 0:
            raise ValueError(f"max_capacity must be a positive int, got {max_capacity!r}.")
        self._init_risk(floor, agent_reduction, risk_key, mask_key)
        check_exponents(kappa, beta)
        # eps=0: the floor (not an additive epsilon) keeps items reachable, so p_i ∝ risk_i^kappa exactly.
        # TorchRL's buffer-level reduction is never used (see the reduction property); "max" is only its default.
        super().__init__(max_capacity, alpha=kappa, beta=beta, eps=0.0, dtype=dtype, reduction="max")

    @property
    def kappa(self) -> float:
        """The priority exponent kappa (TorchRL's ``alpha``); settable and schedulable."""
        return self.alpha

    @kappa.setter
    def kappa(self, value: float) -> None:
        check_exponents(value, self.beta)
        self.alpha = value

    @property
    def reduction(self) -> str:
        """TorchRL's buffer-level reduction of a multi-element priority: refused (it would ignore the agent mask).

        A plain :class:`~torchrl.data.TensorDictReplayBuffer` reads it in ``update_tensordict_priority`` and
        ``add`` to reduce the per-agent risk over *every* agent before :meth:`update_priority` sees it. The risk
        samplers reduce over the alive agents themselves (:attr:`agent_reduction`), so reading it raises.

        Raises:
            RuntimeError: always, naming :class:`~drs_torchrl.data.RiskReplayBuffer` as the fix.
        """
        raise RuntimeError(
            f"{type(self).__name__} reduces the per-agent risk over the alive agents itself "
            f"(agent_reduction={self.agent_reduction!r}, mask_key={self.mask_key!r}); a TensorDictReplayBuffer's "
            "update_tensordict_priority/add would reduce over every agent with TorchRL's 'reduction' and ignore the "
            "mask. Use drs_torchrl.data.RiskReplayBuffer (or make_risk_replay_buffer), whose "
            "update_tensordict_priority hands the per-agent risk to the sampler."
        )

    @reduction.setter
    def reduction(self, value: str) -> None:
        # PrioritizedSampler.__init__ assigns it; the value is never used (see the getter).
        pass

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kappa={self.alpha}, beta={self.beta}, floor={self.floor}, "
                f"agent_reduction={self.agent_reduction!r})")

    def _empty(self) -> None:
        # TorchRL-internal hook: Sampler declares ``_empty`` abstract and ReplayBuffer.empty() calls it (there is no
        # public one). Pinned by test_empty_buffer_resets_the_risk_state.
        super()._empty()
        self._awaiting_risk = False

    def priorities(self, index: torch.Tensor | Sequence[int]) -> torch.Tensor:
        """Returns the stored sampling weights ``p_i ** kappa`` (proportional to ``P(i)``) at flat ``index``."""
        index = torch.as_tensor(index, dtype=torch.long)
        # TorchRL-internal: PrioritizedSampler has no public read of its priorities; its sum tree (the same object
        # as state_dict()["_sum_tree"], a deep copy) holds p_i ** alpha. Pinned by
        # test_priorities_read_torchrls_sum_tree (against state_dict and the sampling frequencies).
        return torch.as_tensor(self._sum_tree[index.reshape(-1)]).reshape(index.shape)

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        # The writer calls this for freshly written items before the buffer hands over their risk.
        super().mark_update(index, storage=storage)
        self._awaiting_risk = True

    def update_priority(self, index: int | torch.Tensor, priority: float | torch.Tensor, *,
                        storage: Storage | None = None) -> None:
        """Sets ``p_i = max(reduced risk, floor)`` at ``index`` from per-item or per-agent risks.

        Args:
            index (int or torch.Tensor): storage indices ``[n]`` (or ``[n, storage.ndim]``).
            priority (float or torch.Tensor): a scalar, one value per item ``[n]``/``[n, 1]``, or one value per
                agent ``[n, A]``/``[n, A, 1]``; per-agent values are reduced over the agents alive in the stored
                ``mask_key``.

        Keyword Args:
            storage (Storage, optional): the storage the indices point into (the buffer passes it).
        """
        # Reduced where the priority is; TorchRL's update_priority moves it onto its tree's device.
        item = self._item_risk(index, priority, storage, self.dtype)
        if item is not None:
            super().update_priority(*item, storage=storage)
            self._awaiting_risk = False

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        self._check_ready(storage)
        # TorchRL-internal: ``_rng`` is the Sampler attribute that ReplayBuffer.set_rng (the buffer's ``generator``)
        # sets; there is no public getter or setter on the sampler. Without a generator TorchRL's CPU path draws from
        # np.random, which torch.manual_seed does not seed, so torch's global generator stands in for that one
        # call. Pinned by test_sampler_rng_is_the_buffers_generator and
        # test_global_seed_reproducibility_without_generator.
        if self._rng is None and self.device.type == "cpu":
            self._rng = torch.default_generator
            try:
                return super().sample(storage, batch_size)
            finally:
                self._rng = None
        return super().sample(storage, batch_size)

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "_risk": self._risk_state()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        self._load_risk_state(state_dict["_risk"])

    def dumps(self, path) -> None:
        """TorchRL's ``dumps`` (trees and metadata) plus ``risk_sampler_state.pt`` under ``path``."""
        Path(path).mkdir(parents=True, exist_ok=True)
        super().dumps(path)
        torch.save(self._risk_state(), Path(path) / _EXTRA_STATE_FILE)

    def loads(self, path) -> None:
        """Restores what :meth:`dumps` wrote (the capacity must match)."""
        super().loads(path)
        self._load_risk_state(torch.load(Path(path) / _EXTRA_STATE_FILE, weights_only=True))
