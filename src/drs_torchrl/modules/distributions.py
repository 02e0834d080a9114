"""The DRS-RL hybrid policy distribution: a residual mixture of two masked categorical heads.

``pi = pi_task + alpha * (pi_safe - pi_task) = (1 - alpha) * pi_task + alpha * pi_safe`` over the legal actions.

Numerics: each head is soft-maxed over its legal actions with a *finite* fill (``finfo.min``) for illegal ones, the
two probability vectors are mixed, and ``log(clamp_min(pi, eps))`` (illegal entries re-filled with ``finfo.min``)
is handed to :class:`torch.distributions.Categorical` as logits. Illegal actions therefore get probability exactly 0,
are never sampled, and every log-prob and gradient stays finite, including rows whose mask is all False (the
zero-filled observation of a finished agent, which then gets a uniform distribution). Passing the mixture as
``MaskedCategorical(probs=...)`` instead yields NaN gradients.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.distributions import Categorical
from torchrl.modules import MaskedCategorical

from drs_torchrl._checks import missing_key, wrong_shape
from drs_torchrl.contract import Keys

__all__ = ["HybridMaskedCategorical", "KeyedMaskedCategorical", "masked_log_softmax"]

_MASK_FIX = ("Give the env's action mask one flag per action (contract.N_ACTIONS = 23 for the MASCS action table), "
             "or build the networks with n_actions= the mask's width.")


def _check_mask_width(owner: str, mask: Tensor, logits: Tensor, mask_key) -> None:
    if mask.ndim == 0 or mask.shape[-1] != logits.shape[-1]:
        raise wrong_shape(owner, "action mask", mask_key, mask.shape,
                          f"[..., {logits.shape[-1]}] (one flag per logit of the policy head)", _MASK_FIX)


def masked_log_softmax(logits: Tensor, mask: Tensor | None) -> Tensor:
    """Log-softmax over the legal actions; illegal entries hold ``finfo.min`` (finite, probability 0).

    Args:
        logits: ``[*, n]`` unnormalised scores.
        mask: ``[*, n]`` bool, True for legal actions (``None``: all legal).

    Examples:
        >>> import torch
        >>> lp = masked_log_softmax(torch.zeros(3), torch.tensor([True, False, True]))
        >>> lp.exp()
        tensor([0.5000, 0.0000, 0.5000])
    """
    if mask is None:
        return logits.log_softmax(-1)
    fill = torch.finfo(logits.dtype).min
    lp = logits.masked_fill(~mask, fill).log_softmax(-1)
    return lp.masked_fill(~mask, fill)


class HybridMaskedCategorical(Categorical):
    """Masked residual mixture ``(1 - alpha) * softmax(logits_task) + alpha * softmax(logits_safe)``.

    Usable as ``distribution_class`` of :class:`~torchrl.modules.ProbabilisticActor` with
    ``in_keys={"logits_task": ..., "logits_safe": ..., "mask": ..., "alpha": ...}``. ``log_prob``, ``entropy``,
    ``sample`` and ``mode``/``deterministic_sample`` (the arg-max, used for evaluation) are those of the mixture;
    the per-head quantities the dual PPO loss needs are exposed as :attr:`task_log_probs`,
    :attr:`safe_log_probs`, :meth:`task_log_prob`, :meth:`safe_log_prob`, :meth:`task_entropy` and
    :meth:`safe_entropy`.

    Args:
        logits_task: ``[*, n]`` task-head logits.
        logits_safe: ``[*, n]`` safety-head logits.
        alpha: safety weight in ``[0, 1]``, shape ``[*, 1]``, ``[*]`` or scalar (broadcast over actions).
        mask: ``[*, n]`` bool, True for legal actions; ``None`` means all legal.
        eps: floor of the mixture probability before the log (keeps log-probs and gradients finite).
        mask_key, alpha_key: the TensorDict keys the actor reads ``mask`` and ``alpha`` from, named in the errors
            (:func:`~drs_torchrl.modules.make_drs_actor` passes its own through ``distribution_kwargs``).

    Examples:
        >>> import torch
        >>> lt, ls = torch.tensor([[2.0, 0.0, 0.0]]), torch.tensor([[0.0, 0.0, 2.0]])
        >>> mask = torch.tensor([[True, False, True]])
        >>> d = HybridMaskedCategorical(lt, ls, alpha=torch.tensor([[0.5]]), mask=mask)
        >>> d.probs
        tensor([[0.5000, 0.0000, 0.5000]])
        >>> d.log_prob(torch.tensor([2])).exp()
        tensor([0.5000])
        >>> d.sample((1000,)).eq(1).any().item()
        False
    """

    def __init__(
        self,
        logits_task: Tensor,
        logits_safe: Tensor,
        alpha: Tensor | float,
        mask: Tensor | None = None,
        eps: float = 1e-12,
        validate_args: bool | None = None,
        mask_key=Keys.action_mask,
        alpha_key=Keys.alpha,
    ) -> None:
        if alpha is None:
            raise missing_key("HybridMaskedCategorical", "safety weight alpha", alpha_key,
                              "Put AlphaScheduler after DCZRiskAnnotator in the env's transforms (make_env(..., "
                              "transforms=[DCZRiskAnnotator(), AlphaScheduler()])), or build the actor with "
                              "alpha_key= naming the entry that holds alpha.")
        if logits_task.shape != logits_safe.shape:
            raise ValueError(
                f"logits_task {tuple(logits_task.shape)} and logits_safe {tuple(logits_safe.shape)} must match"
            )
        if mask is not None:
            if mask.dtype != torch.bool:
                raise TypeError(f"mask must be a bool tensor (True = legal action), got dtype {mask.dtype}")
            _check_mask_width("HybridMaskedCategorical", mask, logits_task, mask_key)
            mask = mask.expand_as(logits_task)
        alpha = torch.as_tensor(alpha, dtype=logits_task.dtype, device=logits_task.device)
        if alpha.ndim > 0 and alpha.shape == logits_task.shape[:-1]:
            alpha = alpha.unsqueeze(-1)
        if alpha.ndim > 0 and alpha.shape[-1] != 1:
            raise ValueError(
                f"alpha must have a trailing singleton dim ([*, 1]) or match the batch shape {tuple(logits_task.shape[:-1])};"
                f" got {tuple(alpha.shape)}"
            )
        self.alpha = alpha
        self.action_mask = mask
        self.task_log_probs = masked_log_softmax(logits_task, mask)
        self.safe_log_probs = masked_log_softmax(logits_safe, mask)
        self.task_probs = self.task_log_probs.exp()
        self.safe_probs = self.safe_log_probs.exp()
        mix = self.task_probs + alpha * (self.safe_probs - self.task_probs)
        logits = mix.clamp_min(eps).log()
        if mask is not None:
            logits = logits.masked_fill(~mask, torch.finfo(logits.dtype).min)
        super().__init__(logits=logits, validate_args=validate_args)

    @staticmethod
    def _gather(log_probs: Tensor, value: Tensor) -> Tensor:
        return log_probs.gather(-1, value.long().unsqueeze(-1)).squeeze(-1)

    def task_log_prob(self, value: Tensor) -> Tensor:
        """Log-probability of ``value`` under the masked task head alone."""
        return self._gather(self.task_log_probs, value)

    def safe_log_prob(self, value: Tensor) -> Tensor:
        """Log-probability of ``value`` under the masked safety head alone."""
        return self._gather(self.safe_log_probs, value)

    @staticmethod
    def _entropy(log_probs: Tensor) -> Tensor:
        return -(log_probs.exp() * log_probs).sum(-1)

    def task_entropy(self) -> Tensor:
        """Entropy of the masked task head."""
        return self._entropy(self.task_log_probs)

    def safe_entropy(self) -> Tensor:
        """Entropy of the masked safety head."""
        return self._entropy(self.safe_log_probs)

    def entropy(self) -> Tensor:
        """Entropy of the hybrid mixture (illegal actions contribute 0)."""
        return self._entropy(self.logits)

    @property
    def deterministic_sample(self) -> Tensor:
        """The most likely legal action of the mixture (used by ``InteractionType.DETERMINISTIC``)."""
        return self.mode


class KeyedMaskedCategorical(MaskedCategorical):
    """TorchRL's :class:`~torchrl.modules.MaskedCategorical`, whose errors for a missing or mis-sized action mask
    name the key the actor reads it from (``mask_key``, passed through the actor's ``distribution_kwargs`` by
    :func:`~drs_torchrl.modules.make_task_actor`). Otherwise identical.

    Examples:
        >>> import torch
        >>> d = KeyedMaskedCategorical(logits=torch.zeros(3), mask=torch.tensor([True, False, True]))
        >>> d.probs
        tensor([0.5000, 0.0000, 0.5000])
    """

    def __init__(self, logits: Tensor | None = None, probs: Tensor | None = None, *, mask: Tensor | None = None,
                 indices: Tensor | None = None, mask_key=Keys.action_mask, **kwargs) -> None:
        if mask is None and indices is None:
            raise missing_key("MaskedCategorical", "action mask", mask_key,
                              "The masked actor needs the env's action mask: collect from an env that writes it "
                              "(the MASCS env does), or build the actor with action_mask_key= naming it.")
        ref = logits if logits is not None else probs
        if mask is not None and ref is not None:
            _check_mask_width("MaskedCategorical", mask, ref, mask_key)
        super().__init__(logits, probs, mask=mask, indices=indices, **kwargs)
