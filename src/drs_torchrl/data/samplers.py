"""Risk-aware prioritised replay (the paper's "Risk-Aware Prioritized Experience Replay").

The paper maps the risk of a state to its sampling probability, ``p_i = risk_i / sum_j risk_j`` with every risk at
least the minimum risk ``w_0`` (the ``floor``), so rare safety-critical moments are learned from more often, and
corrects the bias with importance-sampling (IS) weights (Algorithm 1). Two TorchRL samplers carry that rule, both
with priorities set at insertion from the per-agent risk written by the risk annotator (reduced over the agents
alive in each transition):

* :class:`RiskPrioritizedSampler` - the paper's i.i.d. draws with IS weights, on TorchRL's public
  :class:`~torchrl.data.PrioritizedSampler` API (off-policy replay, and on-policy minibatches with replacement);
* :class:`RiskPermutationSampler` - a risk-weighted random permutation per epoch (on-policy minibatches without
  replacement, IS weights 1).

:func:`make_risk_replay_buffer` builds a buffer with either; :class:`RiskRolloutMinibatcher` is the on-policy face:
the current rollout is the buffer, and each epoch draws risk-weighted minibatches from it.

See ``docs/replay_and_baselines.md`` for the deliberate differences from the paper.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Iterator, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, Sampler
from torchrl.data.replay_buffers.storages import Storage

from drs_torchrl.contract import Keys

__all__ = ["RiskPermutationSampler", "RiskPrioritizedSampler", "RiskRolloutMinibatcher", "make_risk_replay_buffer"]

_REDUCTIONS = ("max", "mean", "sum")
_EXTRA_STATE_FILE = "risk_sampler_state.pt"
_PERMUTATION_STATE_FILE = "risk_permutation_sampler.pt"


def _check_exponents(kappa: float, beta: float) -> None:
    """Refuses a NaN/inf/negative kappa or beta (a NaN kappa passed ``kappa < 0`` and drew index 0 every time)."""
    for name, value, hint in (("kappa", kappa, "0 is uniform, 1 the paper"), ("beta", beta, "0: no IS correction, 1: full")):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0 ({hint}), got {name}={value!r}.")


class _RiskPriorities:
    """What both risk samplers share: turning the per-agent risk the buffer hands over into one floored risk per
    item (reduced over the agents alive in the stored ``mask_key``), and refusing to sample items that never got one.

    The stored agent mask is read through the storage's public ``get``.
    """

    def _init_risk(self, floor: float, reduction: str, risk_key: NestedKey, mask_key: NestedKey | None) -> None:
        if not (isinstance(floor, (int, float)) and math.isfinite(floor) and floor > 0):
            raise ValueError(
                f"floor must be a finite number > 0 so that no item is unreachable, got floor={floor!r}."
            )
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {_REDUCTIONS}, got reduction={reduction!r}.")
        self.floor = float(floor)
        self.reduction = reduction
        self.risk_key = risk_key
        self.mask_key = mask_key
        self._awaiting_risk = False

    def _read_mask(self, index: torch.Tensor, storage: Storage | None, n_items: int) -> torch.Tensor | None:
        if self.mask_key is None:
            return None
        if storage is None:
            raise RuntimeError(
                f"{type(self).__name__} got a per-agent priority but no storage to read the agents' mask "
                f"{self.mask_key!r} from. Call it through the replay buffer, or pass mask_key=None."
            )
        ndim = getattr(storage, "ndim", 1)
        items = storage.get(torch.unravel_index(index, tuple(storage.shape)) if ndim > 1 else index)
        if isinstance(items, (list, tuple)):
            items = torch.stack(list(items))
        mask = items.get(self.mask_key, None)
        if mask is None:
            raise KeyError(
                f"{type(self).__name__}: the stored items have no agent mask at {self.mask_key!r}. Store it "
                "with the transitions, set mask_key to the key your env uses, or pass mask_key=None."
            )
        return mask.reshape(n_items, -1).to(torch.bool)

    def _reduce_agents(self, per_agent: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is not None and mask.shape != per_agent.shape:
            raise ValueError(
                f"{type(self).__name__}: per-agent priorities {tuple(per_agent.shape)} and the stored mask "
                f"{self.mask_key!r} {tuple(mask.shape)} do not match."
            )
        if mask is not None:
            # Finished agents count as 0 (for "max", a row with no alive agent then gets the floor). NaN stays NaN.
            per_agent = torch.where(mask, per_agent, 0.0)
        if self.reduction == "max":
            return per_agent.amax(1)
        total = per_agent.sum(1)
        if self.reduction == "sum":
            return total
        count = mask.sum(1).clamp_min(1) if mask is not None else per_agent.shape[1]
        return total / count

    @staticmethod
    def _flatten_valid(index: torch.Tensor, priority: torch.Tensor, storage: Storage | None):
        """Ravels ``[n, ndim]`` indices of a multi-dim storage and drops the ``-1`` placeholders of some writers."""
        if index.ndim > 1:
            if storage is None or getattr(storage, "ndim", 1) != index.shape[-1]:
                raise RuntimeError(
                    f"got {index.shape[-1]}-dim indices but no storage of that many dims to ravel them with; "
                    "call the sampler through the replay buffer."
                )
            shape = list(storage.shape)
            strides = [1] * len(shape)
            for d in range(len(shape) - 2, -1, -1):
                strides[d] = strides[d + 1] * shape[d + 1]
            valid = (index >= 0).all(-1)
            index = (index * torch.as_tensor(strides, device=index.device)).sum(-1)
        else:
            valid = index >= 0
        if priority.numel() > 1 and priority.shape[0] == valid.shape[0]:
            priority = priority[valid]
        return index[valid], priority

    def _item_risk(self, index, priority, storage: Storage | None, dtype: torch.dtype, device=None):
        """``(flat index [n], max(reduced risk, floor) [n])`` of a buffer's ``update_priority`` call (``None``: none)."""
        # Hot path (every extend): kept to few tensor ops; inputs are detached, so no autograd graph is built.
        index = torch.as_tensor(index, dtype=torch.long, device=device)
        if index.ndim == 0:
            index = index.view(1)
        priority = torch.as_tensor(priority, device=device).detach()
        if index.ndim > 1 or int(index.min()) < 0:
            index, priority = self._flatten_valid(index, priority, storage)
            if index.numel() == 0:
                return None
        n_items = index.shape[0]
        if priority.numel() == 1:
            reduced = priority.reshape(()).to(dtype).expand(n_items)
        else:
            # [n, A(, 1)] per agent; TorchRL flattens it to [n * A] for multi-dim storages (agents innermost).
            if priority.numel() % n_items or (priority.ndim > 1 and priority.shape[0] != n_items):
                raise ValueError(
                    f"{type(self).__name__}: got priorities of shape {tuple(priority.shape)} for {n_items} "
                    "indices; expected one value per item [n] or per agent [n, A(, 1)]."
                )
            per_agent = priority.reshape(n_items, -1).to(dtype)
            if per_agent.shape[1] == 1:
                reduced = per_agent[:, 0]
            else:
                reduced = self._reduce_agents(per_agent, self._read_mask(index, storage, n_items))
        lo, hi = torch.aminmax(reduced)
        if not (lo.item() >= 0 and hi.item() < math.inf):  # also catches NaN
            bad = ~(reduced >= 0) | torch.isinf(reduced)
            raise ValueError(
                f"{type(self).__name__}: {int(bad.sum())} of {reduced.numel()} reduced risks are negative, NaN "
                f"or infinite (first: {reduced[bad][0].item()}). Risks must be finite and >= 0; check the risk "
                f"annotator's output at {self.risk_key!r}."
            )
        return index, reduced.clamp_min(self.floor)

    def _check_ready(self, storage: Storage) -> int:
        if self._awaiting_risk:
            raise RuntimeError(
                f"{type(self).__name__}: items were written to the buffer without a risk priority. Build the "
                f"TensorDictReplayBuffer with priority_key={self.risk_key!r} (see make_risk_replay_buffer) and "
                "extend it with batches carrying that key, or call update_priority after extending."
            )
        n = len(storage)
        if n == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        return n

    def _risk_state(self) -> dict[str, Any]:
        return {"floor": self.floor, "reduction": self.reduction, "awaiting_risk": self._awaiting_risk}

    def _load_risk_state(self, state: Mapping[str, Any]) -> None:
        self.floor = float(state["floor"])
        self.reduction = state["reduction"]
        self._awaiting_risk = bool(state["awaiting_risk"])


class RiskPrioritizedSampler(_RiskPriorities, PrioritizedSampler):
    r"""Prioritised sampler (with replacement) whose priorities are the (per-transition) risk of the paper.

    Every stored item ``i`` (one time step of all agents) gets the priority

    .. math::
        p_i = \max\big(\mathrm{reduce}_{a \,\in\, \mathrm{alive}(i)} \mathrm{risk}_{i,a},\ w_0\big),
        \qquad P(i) = \frac{p_i^\kappa}{\sum_j p_j^\kappa},

    where ``reduce`` is ``"max"`` (default: the transition is as critical as its most endangered AV), ``"mean"`` or
    ``"sum"`` (the authors' code sums) over the agents alive at time ``t`` (``mask_key``, default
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
    few fields (floor, reduction) in ``risk_sampler_state.pt``.

    Priorities arrive at insertion: build the buffer with ``priority_key=sampler.risk_key`` (or use
    :func:`make_risk_replay_buffer`) and ``extend`` it with environment batches carrying the per-agent risk
    ``[..., A, 1]`` and mask ``[..., A]``. Sampling raises if items were written but never got a risk (e.g. the
    buffer's ``priority_key`` is not the risk key), instead of silently using a default.

    Draws use torch's random generator (the buffer's ``generator`` if given, else torch's global one), so
    ``torch.manual_seed`` makes them reproducible.

    Args:
        max_capacity (int): capacity of the storage the sampler serves.
        kappa (float, optional): priority exponent (TorchRL's ``alpha``). Defaults to 1.0 (the paper).
        beta (float, optional): IS-weight exponent. Defaults to 1.0 (full bias correction).

    Keyword Args:
        floor (float, optional): the minimum risk :math:`w_0`, ``> 0``. Defaults to 1e-3.
        reduction (str, optional): reduction over alive agents, one of ``"max"``, ``"mean"``, ``"sum"``.
            Defaults to ``"max"``.
        risk_key (NestedKey, optional): the per-agent risk entry. Defaults to ``Keys.risk``. The sampler itself
            does not read it; it is the ``priority_key`` the buffer must use.
        mask_key (NestedKey, optional): the per-agent alive mask read from the storage when a per-agent priority
            arrives. ``None`` treats every agent as alive. Defaults to ``Keys.mask``.
        dtype (torch.dtype, optional): dtype of the segment trees. Defaults to ``torch.float``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from drs_torchrl.data import RiskPrioritizedSampler
        >>> sampler = RiskPrioritizedSampler(100, kappa=1.0, beta=1.0)
        >>> rb = TensorDictReplayBuffer(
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
    """

    def __init__(
        self,
        max_capacity: int,
        kappa: float = 1.0,
        beta: float = 1.0,
        *,
        floor: float = 1e-3,
        reduction: str = "max",
        risk_key: NestedKey = Keys.risk,
        mask_key: NestedKey | None = Keys.mask,
        dtype: torch.dtype = torch.float,
    ) -> None:
        if not isinstance(max_capacity, int) or max_capacity <= 0:
            raise ValueError(f"max_capacity must be a positive int, got {max_capacity!r}.")
        self._init_risk(floor, reduction, risk_key, mask_key)
        _check_exponents(kappa, beta)
        # eps=0: the floor (not an additive epsilon) keeps items reachable, so p_i ∝ risk_i^kappa exactly.
        super().__init__(max_capacity, alpha=kappa, beta=beta, eps=0.0, dtype=dtype, reduction=reduction)

    @property
    def kappa(self) -> float:
        """The priority exponent kappa (TorchRL's ``alpha``); settable and schedulable."""
        return self.alpha

    @kappa.setter
    def kappa(self, value: float) -> None:
        _check_exponents(value, self.beta)
        self.alpha = value

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kappa={self.alpha}, beta={self.beta}, floor={self.floor}, "
                f"reduction={self.reduction!r})")

    def _empty(self) -> None:
        super()._empty()
        self._awaiting_risk = False

    def priorities(self, index: torch.Tensor | Sequence[int]) -> torch.Tensor:
        """Returns the stored sampling weights ``p_i ** kappa`` (proportional to ``P(i)``) at flat ``index``."""
        index = torch.as_tensor(index, dtype=torch.long)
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
        self._maybe_init_from_storage(storage)
        item = self._item_risk(index, priority, storage, self.dtype, self.device)
        if item is not None:
            super().update_priority(*item, storage=storage)
            self._awaiting_risk = False

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        self._check_ready(storage)
        if self._rng is None and self.device.type == "cpu":
            # TorchRL's CPU path draws from np.random without a generator; use torch's global one instead.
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


class RiskPermutationSampler(_RiskPriorities, Sampler):
    r"""On-policy risk-prioritised minibatches *without* replacement: a risk-weighted random permutation per epoch.

    Items get the same floored risk :math:`p_i = \max(\mathrm{reduce}\ \mathrm{risk}_i, w_0)` as
    :class:`RiskPrioritizedSampler`. Each epoch orders the items by :math:`E_i / p_i^\kappa`,
    :math:`E_i \sim \mathrm{Exp}(1)` (Efraimidis-Spirakis: the first item is item ``i`` with probability
    :math:`P(i) = p_i^\kappa / \sum_j p_j^\kappa`, the paper's rule, and so on for the items left), and cuts that
    order into consecutive batches. Every item is drawn exactly once per epoch, risky items tend to come first;
    ``ran_out`` turns ``True`` after the last batch of an epoch (so ``for batch in buffer`` walks one epoch). The
    IS weights (``"priority_weight"``) are all 1: every item is used once per epoch, so there is no sampling bias
    to correct.

    Args:
        max_capacity (int): capacity of the storage the sampler serves.
        kappa (float, optional): priority exponent. Defaults to 1.0 (the paper).

    Keyword Args:
        floor, reduction, risk_key, mask_key: as :class:`RiskPrioritizedSampler`.
        drop_last (bool, optional): drop the last incomplete batch of an epoch. Defaults to ``False``.
        beta (float, optional): kept (and checked) for symmetry with :class:`RiskPrioritizedSampler`; unused,
            the weights are 1.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from drs_torchrl.data import RiskPermutationSampler
        >>> sampler = RiskPermutationSampler(10)
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=sampler,
        ...                             priority_key=sampler.risk_key, batch_size=4)
        >>> _ = rb.extend(TensorDict({"agents": {"risk": torch.rand(10, 2, 1),
        ...                                      "mask": torch.ones(10, 2, dtype=torch.bool)}}, [10]))
        >>> batches = [b for b in rb]  # one epoch
        >>> [len(b) for b in batches], sorted(torch.cat([b["index"] for b in batches]).tolist()) == list(range(10))
        ([4, 4, 2], True)
        >>> bool(batches[0]["priority_weight"].eq(1).all())
        True
    """

    def __init__(
        self,
        max_capacity: int,
        kappa: float = 1.0,
        *,
        beta: float = 1.0,
        floor: float = 1e-3,
        reduction: str = "max",
        risk_key: NestedKey = Keys.risk,
        mask_key: NestedKey | None = Keys.mask,
        drop_last: bool = False,
    ) -> None:
        if not isinstance(max_capacity, int) or max_capacity <= 0:
            raise ValueError(f"max_capacity must be a positive int, got {max_capacity!r}.")
        self._init_risk(floor, reduction, risk_key, mask_key)
        _check_exponents(kappa, beta)
        super().__init__()
        self._kappa, self.beta = float(kappa), float(beta)
        self.drop_last = bool(drop_last)
        self._risk = torch.zeros(max_capacity)  # p_i (floored), kappa applied when an epoch is drawn
        self._perm: torch.Tensor | None = None
        self._perm_len = 0
        self._ran_out = False

    @property
    def kappa(self) -> float:
        """The priority exponent kappa; settable."""
        return self._kappa

    @kappa.setter
    def kappa(self, value: float) -> None:
        _check_exponents(value, 0.0)
        self._kappa, self._perm = float(value), None

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kappa={self._kappa}, floor={self.floor}, reduction={self.reduction!r}, "
                f"drop_last={self.drop_last})")

    @property
    def ran_out(self) -> bool:
        return self._ran_out

    @ran_out.setter
    def ran_out(self, value: bool) -> None:
        self._ran_out = bool(value)

    def _empty(self) -> None:
        self._risk.zero_()
        self._perm, self._perm_len, self._ran_out, self._awaiting_risk = None, 0, False, False

    def _weights(self, index: torch.Tensor) -> torch.Tensor:
        risk = self._risk[index]
        return risk if self._kappa == 1 else risk.pow(self._kappa)

    def priorities(self, index: torch.Tensor | Sequence[int]) -> torch.Tensor:
        """Returns the sampling weights ``p_i ** kappa`` at flat ``index``."""
        index = torch.as_tensor(index, dtype=torch.long)
        return self._weights(index.reshape(-1)).reshape(index.shape)

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        self._awaiting_risk, self._perm = True, None

    def update_priority(self, index: int | torch.Tensor, priority: float | torch.Tensor, *,
                        storage: Storage | None = None) -> None:
        """Sets ``p_i = max(reduced risk, floor)`` at ``index`` (same arguments as
        :meth:`RiskPrioritizedSampler.update_priority`)."""
        item = self._item_risk(index, priority, storage, self._risk.dtype)
        if item is not None:
            self._risk[item[0]] = item[1]
            self._awaiting_risk, self._perm = False, None

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        n = self._check_ready(storage)
        if self.drop_last and n < batch_size:
            raise ValueError(
                f"batch_size={batch_size} exceeds the {n} stored items with drop_last=True: no full batch exists. "
                "Use a smaller batch or drop_last=False."
            )
        if self._perm is None or self._perm_len != n or self._perm.numel() == 0:
            weight = self._weights(torch.arange(n)).to(torch.float64)
            gen = self._rng if self._rng is not None else torch.default_generator
            expo = torch.empty(n, dtype=torch.float64).exponential_(generator=gen)
            self._perm, self._perm_len = torch.argsort(expo / weight), n
        index, self._perm = self._perm[:batch_size], self._perm[batch_size:]
        left = self._perm.numel()
        full = left // batch_size if self.drop_last else -(left // -batch_size)
        self._ran_out = full == 0
        if self._ran_out:
            self._perm = None
        weight = torch.ones(index.shape)
        if storage.ndim > 1:
            index = torch.stack(torch.unravel_index(index, tuple(storage.shape)), -1)
        return index, {"priority_weight": weight}

    def state_dict(self) -> dict[str, Any]:
        return {"risk": self._risk.clone(), "kappa": self._kappa, "beta": self.beta, "drop_last": self.drop_last,
                "perm": None if self._perm is None else self._perm.clone(), "perm_len": self._perm_len,
                "ran_out": self._ran_out, "_risk": self._risk_state()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._risk = torch.as_tensor(state_dict["risk"]).clone()
        self._kappa, self.beta = float(state_dict["kappa"]), float(state_dict["beta"])
        self.drop_last = bool(state_dict["drop_last"])
        perm = state_dict["perm"]
        self._perm = None if perm is None else torch.as_tensor(perm).clone()
        self._perm_len, self._ran_out = int(state_dict["perm_len"]), bool(state_dict["ran_out"])
        self._load_risk_state(state_dict["_risk"])

    def dumps(self, path) -> None:
        """Writes :meth:`state_dict` to ``path/risk_permutation_sampler.pt``."""
        Path(path).mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), Path(path) / _PERMUTATION_STATE_FILE)

    def loads(self, path) -> None:
        """Restores what :meth:`dumps` wrote."""
        self.load_state_dict(torch.load(Path(path) / _PERMUTATION_STATE_FILE, weights_only=True))


def make_risk_replay_buffer(
    capacity: int,
    *,
    batch_size: int | None = None,
    kappa: float = 1.0,
    beta: float = 1.0,
    floor: float = 1e-3,
    reduction: str = "max",
    risk_key: NestedKey = Keys.risk,
    mask_key: NestedKey | None = Keys.mask,
    without_replacement: bool = False,
    storage: Storage | None = None,
    generator: torch.Generator | None = None,
    **buffer_kwargs: Any,
) -> TensorDictReplayBuffer:
    """Builds a :class:`~torchrl.data.TensorDictReplayBuffer` prioritised by risk at insertion.

    The buffer's ``priority_key`` is the risk key, so ``rb.extend(env_batch)`` sets each item's priority from
    ``env_batch[risk_key]`` (reduced over alive agents) and ``rb.sample()`` writes ``"priority_weight"``.
    With ``kappa=0`` it samples uniformly (same buffer, for the baselines' uniform replay). The sampler is a
    :class:`RiskPrioritizedSampler`, or a :class:`RiskPermutationSampler` with ``without_replacement=True``.

    Args:
        capacity (int): buffer (and sampler) capacity.

    Keyword Args:
        batch_size (int, optional): default sample size.
        kappa, beta, floor, reduction, risk_key, mask_key: see :class:`RiskPrioritizedSampler`.
        without_replacement (bool, optional): a :class:`RiskPermutationSampler` (one weighted permutation per
            epoch) instead. Defaults to ``False``.
        storage (Storage, optional): defaults to ``LazyTensorStorage(capacity)``.
        generator (torch.Generator, optional): the buffer's random generator.
        **buffer_kwargs: forwarded to :class:`~torchrl.data.TensorDictReplayBuffer`.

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
    common = dict(kappa=kappa, beta=beta, floor=floor, reduction=reduction, risk_key=risk_key, mask_key=mask_key)
    sampler = (RiskPermutationSampler if without_replacement else RiskPrioritizedSampler)(capacity, **common)
    if storage is None:
        storage = LazyTensorStorage(capacity)
    return TensorDictReplayBuffer(
        storage=storage,
        sampler=sampler,
        priority_key=risk_key,
        batch_size=batch_size,
        generator=generator,
        **buffer_kwargs,
    )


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
        kappa, beta, floor, reduction, risk_key, mask_key: see :class:`RiskPrioritizedSampler`.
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
        reduction: str = "max",
        risk_key: NestedKey = Keys.risk,
        mask_key: NestedKey | None = Keys.mask,
        generator: torch.Generator | None = None,
    ) -> None:
        if isinstance(minibatch_size, bool) or not isinstance(minibatch_size, int) or minibatch_size <= 0:
            raise ValueError(f"minibatch_size must be an integer > 0, got {minibatch_size!r}.")
        _check_exponents(kappa, beta)  # at construction, not at the first set_rollout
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
            reduction=reduction,
            risk_key=risk_key,
            mask_key=mask_key,
            without_replacement=without_replacement,
        )
        self.drop_last = drop_last
        self.generator = generator
        self.buffer: TensorDictReplayBuffer | None = None
        self._n = 0

    @property
    def sampler(self) -> RiskPrioritizedSampler | RiskPermutationSampler:
        """The buffer's sampler (e.g. for a beta scheduler); needs a rollout first."""
        if self.buffer is None:
            raise RuntimeError("Call set_rollout(rollout) first.")
        return self.buffer.sampler

    def set_rollout(self, rollout: TensorDictBase) -> None:
        """Replaces the buffer content with ``rollout`` (any batch shape; flattened)."""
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
