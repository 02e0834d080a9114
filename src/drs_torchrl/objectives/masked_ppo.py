"""TorchRL's clipped PPO loss with per-agent masks honoured everywhere, not only in the loss reduction.

With ``loss_mask_key`` set, TorchRL 0.14's :class:`~torchrl.objectives.ClipPPOLoss` masks the ``loss_*`` terms but
still standardises the advantage over *every* entry of the minibatch (finished agents' rows included, pooled
across the agent dim, with a warning each call), and computes ``entropy``, ``kl_approx`` and ``clip_fraction`` as
plain means over all rows and ``explained_variance`` per agent slot over all rows (a ``[A, 1]`` tensor that the
recipes' loss averager skips). In the MASCS batches 25-40 % of the agent-steps belong to finished AVs, whose
zero observations still get a critic value and so a (meaningless) advantage.

:class:`MaskedClipPPOLoss` keeps everything else of ``ClipPPOLoss`` and fixes those: the advantage is standardised
over the live agent-steps of the minibatch (the same statistics :class:`~drs_torchrl.objectives.DualPPOLoss`
uses), pooled over agents (the agents share one centralised network, so their advantages are one population;
TorchRL's ``MAPPOLoss`` instead normalises per agent slot and ignores the mask), and the diagnostics are means over
live agent-steps. :func:`make_cppo_loss` builds it on the contract keys, as ``recipes/ppo.py`` uses it.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from drs_torchrl._checks import missing_key, wrong_shape
from drs_torchrl.contract import Keys

__all__ = ["MaskedClipPPOLoss", "make_cppo_loss", "masked_standardize", "kl_k3"]


def check_rollout_keys(owner: str, tensordict: TensorDictBase, keys: dict[str, NestedKey]) -> TensorDictBase:
    """The rollout's ``"next"`` sub-tensordict, after checking that it holds every ``{name: key}`` of ``keys`` (the
    reward and done entries a GAE reads; else TorchRL's GAE fails deep inside with ``'NoneType' has no 'device'``)."""
    nxt = tensordict.get("next", None)
    if nxt is None:
        raise missing_key(owner, "sub-tensordict", "next", "Pass the whole rollout a collector gave (it holds "
                          "('next', ...) with the rewards and done flags), not a minibatch of it.",
                          where="the rollout", keys=tensordict.keys())
    for name, key in keys.items():
        if nxt.get(key, None) is None:
            raise missing_key(owner, name, ("next", *((key,) if isinstance(key, str) else key)),
                              f"Write it there (the env's {'reward' if 'reward' in name or 'cost' in name else 'done'}"
                              f" spec) or set the key with loss.set_keys({name}=...).", where="the rollout")
    return nxt


def masked_standardize(x: Tensor, valid: Tensor, eps: float = 1e-4) -> Tensor:
    """``(x - mean) / std`` with mean and (population) std over the ``valid`` entries only.

    ``valid`` broadcasts to ``x`` after dropping its trailing singleton dims; invalid entries come out as 0.

    Examples:
        >>> import torch
        >>> x = torch.tensor([[1.0, 100.0], [3.0, -50.0]])
        >>> valid = torch.tensor([[True, False], [True, False]])
        >>> masked_standardize(x, valid)
        tensor([[-1.,  0.],
                [ 1.,  0.]])
    """
    valid = _expand(valid, x)
    v = valid.to(x.dtype)
    n = v.sum().clamp_min(1.0)
    loc = (x * v).sum() / n
    scale = (((x - loc) ** 2 * v).sum() / n).sqrt().clamp_min(eps)
    return torch.where(valid, (x - loc) / scale, torch.zeros_like(x))


def kl_k3(log_ratio: Tensor) -> Tensor:
    """Per-sample estimate of ``KL(pi_old || pi)`` from ``log_ratio = log pi(a) - log pi_old(a)``, ``a ~ pi_old``:
    ``(r - 1) - log r`` (Schulman's "k3"; what Stable-Baselines3's ``target_kl`` watches). Unbiased and never
    negative, unlike the plain ``-log r`` (TorchRL's ``kl_approx``), whose mean goes negative when an update raises
    the probability of the sampled actions, as PPO does where the advantage is positive.

    Examples:
        >>> import torch
        >>> [round(v, 4) for v in kl_k3(torch.tensor([0.0, 0.5, -0.5])).tolist()]
        [0.0, 0.1487, 0.1065]
    """
    return torch.expm1(log_ratio) - log_ratio


def _expand(mask: Tensor, like: Tensor) -> Tensor:
    mask = mask.bool()
    while mask.ndim > like.ndim and mask.shape[-1] == 1:
        mask = mask.squeeze(-1)
    return mask.reshape(mask.shape + (1,) * (like.ndim - mask.ndim)).expand_as(like)


def _live_mean(x: Tensor, valid: Tensor) -> Tensor:
    valid = _expand(valid, x)
    return torch.where(valid, x, torch.zeros_like(x)).sum() / valid.sum().clamp_min(1)


class MaskedClipPPOLoss(ClipPPOLoss):
    """:class:`~torchrl.objectives.ClipPPOLoss` whose advantage standardisation and diagnostics use live rows only.

    Same arguments as ``ClipPPOLoss``, plus ``mask_key`` (the agent-alive mask at time ``t``, ``[*B, A]``), which
    also becomes the ``loss_mask_key`` of the loss reduction. With ``normalize_advantage=True`` the advantage of
    each minibatch is standardised over the entries where the mask (and TorchRL's own validity masks, e.g.
    ``"shifted_valid"``) is True, pooled over agents. The outputs are those of ``ClipPPOLoss``, with
    ``entropy``, ``kl_approx``, ``clip_fraction`` and ``explained_variance`` (a scalar) taken over live
    agent-steps, and ``kl_k3`` (the non-negative :func:`kl_k3` estimate of the KL, what a KL early stop watches:
    :attr:`kl_keys`). ``ESS``, ``max_ratio`` and ``mean_ratio`` are left as TorchRL computes them.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.contract import NODE_FEATURES
        >>> from drs_torchrl.modules import make_task_actor, make_value_module
        >>> from drs_torchrl.objectives import MaskedClipPPOLoss
        >>> loss = MaskedClipPPOLoss(make_task_actor(), make_value_module(), normalize_advantage=True)
        >>> loss.set_keys(action=("agents", "action"), sample_log_prob=("agents", "action_log_prob"),
        ...               value=("agents", "state_value"), advantage=("agents", "advantage"),
        ...               value_target=("agents", "value_target"))
        >>> T, A, N = 6, 2, 4
        >>> alive = torch.tensor([True, False]).expand(T, A)  # agent 1 finished
        >>> td = TensorDict({"agents": {"observation": {"nodes": torch.randn(T, A, N, NODE_FEATURES),
        ...     "adjacency": torch.ones(T, A, N, N), "node_mask": torch.ones(T, A, N, dtype=torch.bool)},
        ...     "action_mask": torch.ones(T, A, 23, dtype=torch.bool), "mask": alive,
        ...     "advantage": torch.randn(T, A, 1), "value_target": torch.randn(T, A, 1)}}, [T])
        >>> with torch.no_grad():
        ...     td = loss.actor_network(td)
        >>> out = loss(td)
        >>> out["explained_variance"].shape, bool(out["clip_fraction"] == 0)
        (torch.Size([]), True)
    """

    def __init__(self, *args, mask_key: NestedKey = Keys.mask, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.loss_mask_key = mask_key
        self._live: dict[str, Tensor] | None = None

    #: the KL output a KL early stop watches (``optim.target_kl``)
    kl_keys = ("kl_k3",)

    def _valid(self, tensordict: TensorDictBase, like: Tensor) -> Tensor:
        """Conjunction of every validity mask ``_reduce_loss`` honours, expanded to ``like``."""
        valid = torch.ones_like(like, dtype=torch.bool)
        for key in self._loss_mask_keys():
            mask = tensordict.get(key, None)
            if mask is not None:
                valid = valid & self._expand_loss_mask(mask.bool(), like)
        return valid

    def _check_inputs(self, advantage: Tensor, tensordict: TensorDictBase) -> None:
        """Shapes of the advantage, the stored log-prob and the agent mask (``.shape`` only: every minibatch)."""
        k, owner = self.tensor_keys, type(self).__name__
        if advantage.ndim == 0 or advantage.shape[-1] != 1:
            raise wrong_shape(owner, "advantage", k.advantage, advantage.shape, "[..., 1] (one value per sample and "
                              "agent, as TorchRL's GAE writes it)", "Write the advantage with a trailing dim of 1, "
                              "or point loss.set_keys(advantage=...) at the GAE's output.")
        prev = tensordict.get(k.sample_log_prob, None)
        if prev is None:
            raise missing_key(owner, "log-prob of the collected action", k.sample_log_prob, "Collect with the actor's "
                              "return_log_prob=True (make_task_actor does), or point loss.set_keys(sample_log_prob=...)"
                              " at the entry the actor writes.")
        if isinstance(prev, Tensor) and prev.shape != advantage.shape[:-1]:
            raise wrong_shape(owner, "log-prob of the collected action", k.sample_log_prob, prev.shape,
                              f"{tuple(advantage.shape[:-1])} (the advantage's shape without its trailing 1)",
                              "Store the log-prob as the actor writes it (one value per sample and agent, no trailing "
                              "dim), or point loss.set_keys(sample_log_prob=...) at it.")
        mask = tensordict.get(self.loss_mask_key, None) if self.loss_mask_key is not None else None
        if mask is not None and mask.shape not in (advantage.shape, advantage.shape[:-1]) and (
                mask.shape != advantage.shape[:mask.ndim]):
            raise wrong_shape(owner, "agent mask", self.loss_mask_key, mask.shape,
                              f"{tuple(advantage.shape[:-1])} (one flag per sample and agent)",
                              "Write the env's per-agent alive mask there, or set loss.loss_mask_key to it.")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.get(self.tensor_keys.advantage, None) is None:  # ClipPPOLoss would run GAE on this batch
            k = self.tensor_keys
            if tensordict.get("next", None) is None:
                raise missing_key(type(self).__name__, "advantage", k.advantage, "Compute it on the whole rollout "
                                  "before drawing minibatches (loss.value_estimator(rollout)), or point "
                                  "loss.set_keys(advantage=...) at it; the loss cannot run GAE on this batch, which "
                                  "has no ('next', ...) entries.", keys=tensordict.keys())
            check_rollout_keys(type(self).__name__, tensordict, {"reward": k.reward, "done": k.done})
        return self._forward(tensordict)

    # ---- hooks of ClipPPOLoss.forward: live-row advantage standardisation, and stashing for the diagnostics
    def _maybe_normalize_advantage(self, advantage: Tensor, tensordict: TensorDictBase, *, update_norm: bool) -> Tensor:
        self._check_inputs(advantage, tensordict)
        if self.advantage_norm is not None or not self.normalize_advantage or advantage.numel() <= 1:
            return super()._maybe_normalize_advantage(advantage, tensordict, update_norm=update_norm)
        if self.normalize_advantage_exclude_dims:
            raise NotImplementedError("MaskedClipPPOLoss pools the live entries; normalize_advantage_exclude_dims "
                                      "is not supported")
        return masked_standardize(advantage, self._valid(tensordict, advantage))

    def _log_weight(self, tensordict: TensorDictBase, adv_shape: torch.Size):
        log_weight, dist, kl_approx, log_is_weight = super()._log_weight(tensordict, adv_shape)
        if self._live is not None:
            self._live.update(log_weight=log_weight.detach(), kl_approx=kl_approx.detach())
        return log_weight, dist, kl_approx, log_is_weight

    def _get_entropy(self, dist, adv_shape: torch.Size):
        entropy = super()._get_entropy(dist, adv_shape)
        if self._live is not None and isinstance(entropy, Tensor):
            self._live["entropy"] = entropy.detach()
        return entropy

    def _critic_loss_inputs(self, target_return: Tensor, state_value: Tensor, old_state_value: Tensor | None):
        if self._live is not None:
            self._live.update(target=target_return.detach(), pred=state_value.detach())
        return super()._critic_loss_inputs(target_return, state_value, old_state_value)

    def _forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._live = {}
        try:
            out = super().forward(tensordict)
            live = self._live
        finally:
            self._live = None
        with torch.no_grad():
            if "log_weight" in live:
                lw = live["log_weight"]
                valid = self._valid(tensordict, lw)
                clipped = lw.clamp(*self._clip_bounds)
                out.set("clip_fraction", _live_mean((clipped != lw).to(lw.dtype), valid))
                out.set("kl_approx", _live_mean(live["kl_approx"].reshape(lw.shape), valid))
                out.set("kl_k3", _live_mean(kl_k3(lw), valid))
            if "entropy" in live and "entropy" in out.keys():
                ent = live["entropy"]
                out.set("entropy", _live_mean(ent, self._valid(tensordict, ent)))
            if "target" in live and "explained_variance" in out.keys():
                target, pred = live["target"], live["pred"]
                valid = self._valid(tensordict, target)
                resid, total = target - pred, target
                var = lambda x: _live_mean((x - _live_mean(x, valid)) ** 2, valid)  # noqa: E731
                eps = torch.finfo(target.dtype).eps
                out.set("explained_variance", 1.0 - var(resid) / (var(total) + eps))
        return out


def make_cppo_loss(
    actor: torch.nn.Module,
    critic: torch.nn.Module,
    *,
    clip_epsilon: float,
    entropy_coeff: float,
    critic_coeff: float,
    loss_critic_type: str,
    normalize_advantage: bool,
    gamma: float,
    lmbda: float,
    loss_class: type[ClipPPOLoss] = MaskedClipPPOLoss,
) -> ClipPPOLoss:
    """The CPPO baseline's loss: clipped PPO on the contract's per-agent keys, finished agents masked, GAE.

    Args:
        actor: the task actor (:func:`~drs_torchrl.modules.make_task_actor`).
        critic: the value module writing ``Keys.state_value``.
        clip_epsilon, entropy_coeff, critic_coeff, loss_critic_type, normalize_advantage: PPO settings.
        gamma, lmbda: GAE parameters.
        loss_class: :class:`MaskedClipPPOLoss` (default); TorchRL's plain ``ClipPPOLoss`` reproduces the old
            behaviour (advantage standardised over finished agents' rows too), for comparisons.

    Examples:
        >>> from drs_torchrl.modules import make_task_actor, make_value_module
        >>> loss = make_cppo_loss(make_task_actor(), make_value_module(), clip_epsilon=0.2, entropy_coeff=0.01,
        ...                       critic_coeff=0.5, loss_critic_type="smooth_l1", normalize_advantage=True,
        ...                       gamma=0.9, lmbda=0.95)
        >>> type(loss).__name__, loss.loss_mask_key
        ('MaskedClipPPOLoss', ('agents', 'mask'))
    """
    loss = loss_class(
        actor, critic, clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
        loss_critic_type=loss_critic_type, normalize_advantage=normalize_advantage,
    )
    loss.set_keys(reward=Keys.reward, action=Keys.action, sample_log_prob=Keys.action_log_prob,
                  value=Keys.state_value, done=Keys.done, terminated=Keys.terminated)
    loss.loss_mask_key = Keys.mask
    loss.make_value_estimator(ValueEstimators.GAE, gamma=gamma, lmbda=lmbda)
    return loss
