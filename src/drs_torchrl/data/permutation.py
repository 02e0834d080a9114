"""Risk-weighted on-policy minibatches without replacement: :class:`RiskPermutationSampler`, a TorchRL
:class:`~torchrl.data.replay_buffers.samplers.Sampler`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

from drs_torchrl.contract import Keys
from drs_torchrl.data._priority import _RiskPriorities, check_exponents, refuse_reduction_kwarg

__all__ = ["RiskPermutationSampler"]

_PERMUTATION_STATE_FILE = "risk_permutation_sampler.pt"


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
        floor, agent_reduction, risk_key, mask_key: as :class:`RiskPrioritizedSampler`.
        drop_last (bool, optional): drop the last incomplete batch of an epoch. Defaults to ``False``.

    There is no ``beta``: the IS weights are 1. Passing one (it used to be accepted and ignored) raises a
    ``TypeError`` that says so.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from drs_torchrl.data import RiskPermutationSampler, RiskReplayBuffer
        >>> sampler = RiskPermutationSampler(10)
        >>> rb = RiskReplayBuffer(storage=LazyTensorStorage(10), sampler=sampler,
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
        floor: float = 1e-3,
        agent_reduction: str = "max",
        risk_key: NestedKey = Keys.risk,
        mask_key: NestedKey | None = Keys.mask,
        drop_last: bool = False,
        **kwargs: Any,
    ) -> None:
        if "beta" in kwargs:
            raise TypeError(
                f"RiskPermutationSampler has no beta (got beta={kwargs['beta']!r}): every item is drawn once per "
                "epoch, so its IS weights are 1 and there is no bias to correct. Drop beta, or use "
                "RiskPrioritizedSampler for i.i.d. draws with IS weights."
            )
        refuse_reduction_kwarg(type(self).__name__, kwargs)
        if not isinstance(max_capacity, int) or max_capacity <= 0:
            raise ValueError(f"max_capacity must be a positive int, got {max_capacity!r}.")
        self._init_risk(floor, agent_reduction, risk_key, mask_key)
        check_exponents(kappa, 0.0)
        super().__init__()
        self._kappa = float(kappa)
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
        check_exponents(value, 0.0)
        self._kappa, self._perm = float(value), None

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kappa={self._kappa}, floor={self.floor}, "
                f"agent_reduction={self.agent_reduction!r}, drop_last={self.drop_last})")

    @property
    def ran_out(self) -> bool:
        return self._ran_out

    @ran_out.setter
    def ran_out(self, value: bool) -> None:
        self._ran_out = bool(value)

    def _empty(self) -> None:
        # TorchRL-internal hook: Sampler declares ``_empty`` abstract and ReplayBuffer.empty() calls it (there is no
        # public one). Pinned by test_empty_buffer_resets_the_risk_state.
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
            # TorchRL-internal: ``_rng`` is the Sampler attribute ReplayBuffer.set_rng (the buffer's ``generator``)
            # sets; no public getter exists. Pinned by test_sampler_rng_is_the_buffers_generator.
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
        return {"risk": self._risk.clone(), "kappa": self._kappa, "drop_last": self.drop_last,
                "perm": None if self._perm is None else self._perm.clone(), "perm_len": self._perm_len,
                "ran_out": self._ran_out, "_risk": self._risk_state()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._risk = torch.as_tensor(state_dict["risk"]).clone()
        self._kappa = float(state_dict["kappa"])  # a "beta" of older states is ignored (it never did anything)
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
