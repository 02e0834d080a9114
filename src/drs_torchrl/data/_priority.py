"""What the risk samplers share: checked exponents and the per-agent risk -> one floored risk per item.

Private: :class:`~drs_torchrl.data.RiskPrioritizedSampler` and :class:`~drs_torchrl.data.RiskPermutationSampler`
build on :class:`_RiskPriorities`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
from tensordict.utils import NestedKey
from torchrl.data.replay_buffers.storages import Storage

#: The reductions over the agents alive in a transition (``agent_reduction=``).
AGENT_REDUCTIONS = ("max", "mean", "sum")


def check_agent_reduction(agent_reduction: Any) -> str:
    """Returns ``agent_reduction`` if it is one of :data:`AGENT_REDUCTIONS`, else raises a ``ValueError``."""
    if agent_reduction not in AGENT_REDUCTIONS:
        raise ValueError(f"agent_reduction must be one of {AGENT_REDUCTIONS} (the reduction over the agents alive "
                         f"in a transition), got agent_reduction={agent_reduction!r}.")
    return agent_reduction


def refuse_reduction_kwarg(owner: str, kwargs: Mapping[str, Any]) -> None:
    """Refuses the old ``reduction=`` (and any other unknown keyword) with the fix.

    ``reduction`` is TorchRL's name for the buffer-level reduction of a multi-element priority, which knows no agent
    mask; the risk samplers reduce over the alive agents themselves, under the name ``agent_reduction``.
    """
    kwargs = dict(kwargs)
    if "reduction" in kwargs:
        value = kwargs.pop("reduction")
        raise TypeError(
            f"{owner}(reduction={value!r}): the reduction over alive agents is now called agent_reduction "
            f"(pass agent_reduction={value!r}); 'reduction' is TorchRL's buffer-level reduction, which ignores the "
            "agent mask and is not used by the risk samplers."
        )
    if kwargs:
        raise TypeError(f"{owner}() got unexpected keyword argument(s) {sorted(kwargs)}.")


def check_exponents(kappa: float, beta: float) -> None:
    """Refuses a NaN/inf/negative kappa or beta (a NaN kappa passed ``kappa < 0`` and drew index 0 every time)."""
    for name, value, hint in (("kappa", kappa, "0 is uniform, 1 the paper"), ("beta", beta, "0: no IS correction, 1: full")):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0 ({hint}), got {name}={value!r}.")


class _RiskPriorities:
    """What both risk samplers share: turning the per-agent risk the buffer hands over into one floored risk per
    item (reduced over the agents alive in the stored ``mask_key``), and refusing to sample items that never got one.

    The stored agent mask is read through the storage's public ``get``.
    """

    def _init_risk(self, floor: float, agent_reduction: str, risk_key: NestedKey, mask_key: NestedKey | None) -> None:
        if not (isinstance(floor, (int, float)) and math.isfinite(floor) and floor > 0):
            raise ValueError(
                f"floor must be a finite number > 0 so that no item is unreachable, got floor={floor!r}."
            )
        check_agent_reduction(agent_reduction)
        self.floor = float(floor)
        self.agent_reduction = agent_reduction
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
        if self.agent_reduction == "max":
            return per_agent.amax(1)
        total = per_agent.sum(1)
        if self.agent_reduction == "sum":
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
        return {"floor": self.floor, "agent_reduction": self.agent_reduction, "awaiting_risk": self._awaiting_risk}

    def _load_risk_state(self, state: Mapping[str, Any]) -> None:
        self.floor = float(state["floor"])
        # "reduction": the name in checkpoints written before the agent reduction got its own name
        self.agent_reduction = check_agent_reduction(state.get("agent_reduction", state.get("reduction")))
        self._awaiting_risk = bool(state["awaiting_risk"])
