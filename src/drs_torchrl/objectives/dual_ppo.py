"""DualPPOLoss: the DRS-RL learner's clipped PPO objective over a task head and a safety head.

Per sample ``t`` and agent ``i`` (``w`` the replay's IS weight, ``m`` the agent-alive mask at time ``t``, ``alpha``
the stored safety weight, ``A^task``/``A^safe`` two GAEs over the task and safety rewards):

``L_task = - sum(w m (1 - alpha) min(r_task A^task, clip(r_task) A^task)) / sum(w m)``

``L_safe = - sum(w m alpha min(r_safe A^safe, clip(r_safe) A^safe)) / sum(w m)``

Ratio modes (``ratio_mode``):

* ``"paper"`` (Algorithm 1): each head's own ratio ``r_head = pi_head(a) / pi_head_old(a)``, with ``a`` the action
  the hybrid policy took. The old per-head log-probs are recomputed from the head logits the actor stored at
  collection time (``("agents", "logits_task")``, ``("agents", "logits_safe")``) with the stored action mask.
* ``"paper_is"``: the paper's per-head ratios, each head's surrogate weighted by the truncated
  importance weight of its own old policy against the one that collected the data,
  ``c_head = min(1, p_head_old(a) / pi_old(a))`` (as V-trace truncates; Espeholt et al., 2018); the entropy terms,
  functions of the state, are not weighted. Under ``"paper"``
  an action that the *other* head chose counts in full for a head that would almost never take it: the surrogate is
  then not an estimate of that head's own PPO objective, and nothing stops the head from pushing such an action's
  probability down without bound (its ratio leaves the clip range only sample by sample). ``c_head`` restores the
  head's own sampling distribution (at ``alpha = 0`` the task head's ``c`` is 1 and the mode is ``"paper"``) and is
  at most 1, so no sample weighs more than under the paper's mode.
* ``"hybrid"``: the ratio of the hybrid policy that actually collected the data, ``pi(a) / pi_old(a)`` with
  ``pi = (1 - alpha) p_task + alpha p_safe`` and ``pi_old`` the stored ``("agents", "action_log_prob")``. The
  gradient of each head is routed to its own parameters by evaluating the ratio twice with a stop-gradient on the
  *other* head: ``r_task = ((1 - alpha) p_task(a) + alpha sg[p_safe(a)]) / pi_old(a)`` and
  ``r_safe = ((1 - alpha) sg[p_task(a)] + alpha p_safe(a)) / pi_old(a)``; both equal the hybrid ratio in value, so
  each surrogate (and its clipping) is the true hybrid PPO surrogate, but ``L_task`` only trains ``theta`` and
  ``L_safe`` only ``phi``.

Head weights (``head_weights``): ``"alpha"`` (Algorithm 1) multiplies the task surrogate by ``(1 - alpha)`` and the
safety surrogate by ``alpha`` as written above. ``"none"`` leaves both at weight 1: with ``ratio_mode="hybrid"`` that
is plain PPO on the policy that collected the data (the chain rule through ``pi`` already gives each head its
``(1 - alpha)`` / ``alpha`` share), whereas ``"alpha"`` on top of it weights the task head by ``(1 - alpha)^2``,
0.04 at ``alpha = 0.8``: the task head hardly learns where the hazard is (docs/learner.md).

In both modes the safety network reads the task head's *detached* probabilities, so no safety term reaches the
task parameters. Both critics are regressed on their GAE targets (weighted by ``w``, masked by ``m``); each head gets
an entropy bonus weighted like its surrogate (``(1 - alpha)`` / ``alpha``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, distance_loss
from torchrl.objectives.value import GAE

from drs_torchrl._checks import wrong_shape
from drs_torchrl.contract import AGENT_GROUP, Keys
from drs_torchrl.modules.distributions import HybridMaskedCategorical, masked_log_softmax
from drs_torchrl.objectives.masked_ppo import kl_k3

__all__ = ["DualPPOLoss", "RATIO_MODES", "HEAD_WEIGHTS"]

RATIO_MODES = ("paper", "paper_is", "hybrid")
HEAD_WEIGHTS = ("alpha", "none")


class _HeldParams:
    """Whether a module holds the very tensors of its functional parameters (``TensorDictParams``), so that
    ``params.to_module(module)`` would swap each tensor for itself: :meth:`context` is then a no-op instead.

    ``LossModule.convert_to_functional`` keeps the module's own parameters in ``<name>_params`` (the same tensor
    objects), and the loss calls ``params.to_module(module)`` around every forward: on the DRS-PPO networks 0.35 ms
    per call on this CPU, four calls per minibatch, for no change. The verdict is kept with a list of
    ``(dict, key, object)`` slots of both sides (the module's ``_parameters`` / ``_buffers`` / ``_modules`` dicts,
    the parameters' nested ``_tensordict`` dicts) and re-derived whenever one slot no longer holds its object: a
    moved loss (``.to``), replaced parameters (``load_state_dict(assign=True)``, a ``set`` on the params) or another
    ``to_module`` still in force all fall back to ``to_module``.
    """

    def __init__(self) -> None:
        self.slots: list[tuple[dict, str, object]] | None = None
        self.held = False

    @staticmethod
    def _derive(params: TensorDictBase, module: torch.nn.Module) -> tuple[list, bool]:
        slots: list[tuple[dict, str, object]] = []

        def walk(td, mod) -> bool:
            held = True
            store = td._tensordict
            for key, value in store.items():
                slots.append((store, key, value))
                if isinstance(value, TensorDictBase):
                    child = mod._modules.get(key)
                    if child is None or not isinstance(value, TensorDict):
                        return False
                    slots.append((mod._modules, key, child))
                    held = walk(value, child) and held
                else:
                    own = mod._parameters if key in mod._parameters else mod._buffers
                    slots.append((own, key, own.get(key)))
                    held = own.get(key) is value and held
            return held

        inner = getattr(params, "_param_td", None)
        if not isinstance(inner, TensorDict):
            return [], False
        held = walk(inner, module)
        slots.append((params.__dict__, "_param_td", inner))
        return slots, held

    def context(self, params: TensorDictBase, module: torch.nn.Module):
        """``params.to_module(module)``, or a null context where the module already holds these tensors."""
        if self.slots is None or not all(store.get(key) is obj for store, key, obj in self.slots):
            self.slots, self.held = self._derive(params, module)
        return contextlib.nullcontext() if self.held else params.to_module(module)


class _Valid:
    """The alive mask of one forward with its float form and clamped count, computed once (each masked mean,
    standardisation and explained variance computed both again: the same values)."""

    __slots__ = ("mask", "v", "n")

    def __init__(self, mask: Tensor, dtype: torch.dtype) -> None:
        self.mask = mask
        self.v = mask.to(dtype)
        self.n = self.v.sum().clamp_min(1.0)

    def of(self, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        if self.v.dtype == dtype:
            return self.v, self.n
        v = self.mask.to(dtype)
        return v, v.sum().clamp_min(1.0)


def _masked_mean(x: Tensor, valid: Tensor | _Valid) -> Tensor:
    v, n = (valid if isinstance(valid, _Valid) else _Valid(valid, x.dtype)).of(x.dtype)
    return (x * v).sum() / n


class DualPPOLoss(LossModule):
    """Dual task/safety clipped PPO loss of DRS-RL (see the module docstring for the equations).

    Args:
        actor_network: the hybrid actor (:func:`~drs_torchrl.modules.make_drs_actor`); its distribution must be a
            :class:`~drs_torchrl.modules.HybridMaskedCategorical`.
        critic_network: writes the task value (``value`` key); if ``safety_critic_network`` is ``None`` it must also
            write the safety value (``safety_value`` key), e.g. the shared-trunk module of
            :func:`~drs_torchrl.modules.make_critics`.
        safety_critic_network: optional separate module writing the safety value.

    Keyword Args:
        ratio_mode: ``"paper"``, ``"paper_is"`` or ``"hybrid"`` (module docstring).
        head_weights: ``"alpha"`` (the paper's ``(1 - alpha)`` / ``alpha`` surrogate weights) or ``"none"`` (module
            docstring).
        clip_epsilon: PPO clip range (both heads).
        entropy_coeff: entropy bonus coefficient of the task head (0 disables it).
        safety_entropy_coeff: of the safety head (defaults to ``entropy_coeff``).
        critic_coeff: weight of each value loss.
        loss_critic_type: ``"l1"``, ``"l2"`` or ``"smooth_l1"`` (TorchRL's ``distance_loss``).
        normalize_advantage: standardise each advantage stream over the valid (alive) entries of the batch.
        gamma, lmbda: GAE parameters of both streams (changeable through :meth:`make_value_estimator`).
        eps: floor on the hybrid probability inside the ``"hybrid"`` ratio.

    Input keys (``set_keys``): ``action``, ``sample_log_prob`` (hybrid log-prob at collection), ``logits_task``,
    ``logits_safe``, ``action_mask``, ``alpha``, ``mask`` (agent alive at time t), ``priority_weight`` (IS weight,
    1 when absent), ``reward``/``safety_reward``/``done``/``terminated`` (under ``"next"``, for the GAEs),
    ``value``/``safety_value``, ``advantage``/``safety_advantage``, ``value_target``/``safety_value_target``.
    Advantages are computed by :meth:`estimate_advantages` when missing from the input (call it once per batch
    before the PPO epochs, like TorchRL's ``loss.value_estimator(batch)``).

    Outputs: ``loss_objective_task``, ``loss_objective_safe``, ``loss_entropy_task``, ``loss_entropy_safe``
    (when the coefficients are non-zero), ``loss_critic_task``, ``loss_critic_safe``; detached diagnostics
    ``clip_fraction_task``, ``clip_fraction_safe``, ``kl_approx_task``, ``kl_approx_safe``, ``kl_approx`` (hybrid),
    ``kl_k3_task``, ``kl_k3_safe``, ``kl_k3`` (the same KLs by the non-negative k3 estimator, :func:`kl_k3`),
    ``entropy_task``, ``entropy_safe``, ``entropy`` (hybrid), ``alpha_mean``, ``explained_variance_task``,
    ``explained_variance_safe``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from drs_torchrl.modules import make_critics, make_drs_actor
        >>> actor, (critic, _) = make_drs_actor(), make_critics()
        >>> loss = DualPPOLoss(actor, critic)
        >>> T, A, N = 8, 2, 5
        >>> obs = lambda: {"nodes": torch.randn(T, A, N, 24), "adjacency": torch.ones(T, A, N, N),
        ...                "node_mask": torch.ones(T, A, N, dtype=torch.bool)}
        >>> zeros = lambda *s, **k: torch.zeros(T, A, *s, **k)
        >>> td = TensorDict({"agents": {"observation": obs(), "action_mask": zeros(23, dtype=torch.bool) | True,
        ...                             "alpha": zeros(1) + 0.3, "mask": zeros(dtype=torch.bool) | True},
        ...                  "next": {"agents": {"observation": obs(), "reward": torch.randn(T, A, 1),
        ...                           "safety_reward": torch.randn(T, A, 1), "done": zeros(1, dtype=torch.bool),
        ...                           "terminated": zeros(1, dtype=torch.bool)}}}, [T])
        >>> with torch.no_grad():
        ...     td = actor(td)
        >>> out = loss(td)
        >>> sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))  # doctest: +NORMALIZE_WHITESPACE
        ['loss_critic_safe', 'loss_critic_task', 'loss_entropy_safe', 'loss_entropy_task',
         'loss_objective_safe', 'loss_objective_task']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable TensorDict keys of :class:`DualPPOLoss` (defaults from :class:`~drs_torchrl.contract.Keys`)."""

        action: NestedKey = Keys.action
        sample_log_prob: NestedKey = Keys.action_log_prob
        logits_task: NestedKey = Keys.logits_task
        logits_safe: NestedKey = Keys.logits_safe
        action_mask: NestedKey = Keys.action_mask
        alpha: NestedKey = Keys.alpha
        mask: NestedKey = Keys.mask
        priority_weight: NestedKey = Keys.priority_weight
        reward: NestedKey = Keys.reward
        safety_reward: NestedKey = Keys.safety_reward
        done: NestedKey = Keys.done
        terminated: NestedKey = Keys.terminated
        value: NestedKey = Keys.state_value
        safety_value: NestedKey = Keys.safety_state_value
        advantage: NestedKey = (AGENT_GROUP, "advantage")
        safety_advantage: NestedKey = (AGENT_GROUP, "safety_advantage")
        value_target: NestedKey = (AGENT_GROUP, "value_target")
        safety_value_target: NestedKey = (AGENT_GROUP, "safety_value_target")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE

    actor_network: ProbabilisticTensorDictSequential
    critic_network: TensorDictModule
    safety_critic_network: TensorDictModule | None
    actor_network_params: TensorDictParams
    critic_network_params: TensorDictParams
    safety_critic_network_params: TensorDictParams | None
    target_actor_network_params: TensorDictParams
    target_critic_network_params: TensorDictParams
    target_safety_critic_network_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        safety_critic_network: TensorDictModule | None = None,
        *,
        ratio_mode: str = "paper",
        head_weights: str = "alpha",
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.01,
        safety_entropy_coeff: float | None = None,
        critic_coeff: float = 1.0,
        loss_critic_type: str = "smooth_l1",
        normalize_advantage: bool = False,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        eps: float = 1e-12,
    ) -> None:
        if ratio_mode not in RATIO_MODES:
            raise ValueError(f"ratio_mode must be one of {RATIO_MODES}, got {ratio_mode!r}")
        if head_weights not in HEAD_WEIGHTS:
            raise ValueError(f"head_weights must be one of {HEAD_WEIGHTS}, got {head_weights!r}")
        if not 0.0 < clip_epsilon < 1.0:
            raise ValueError(f"clip_epsilon must lie in (0, 1), got {clip_epsilon}")
        if loss_critic_type not in ("l1", "l2", "smooth_l1"):
            raise ValueError(f"loss_critic_type must be 'l1', 'l2' or 'smooth_l1', got {loss_critic_type!r}")
        for name, val in (("entropy_coeff", entropy_coeff), ("critic_coeff", critic_coeff)):
            if val < 0:
                raise ValueError(f"{name} must be >= 0, got {val}")
        super().__init__()
        self.convert_to_functional(actor_network, "actor_network")
        self.convert_to_functional(critic_network, "critic_network")
        if safety_critic_network is not None:
            self.convert_to_functional(safety_critic_network, "safety_critic_network")
        else:
            self.safety_critic_network = None
            self.safety_critic_network_params = None
            self.target_safety_critic_network_params = None
        self.ratio_mode = ratio_mode
        self.head_weights = head_weights
        self.register_buffer("clip_epsilon", torch.tensor(float(clip_epsilon)))
        self.entropy_coeff = float(entropy_coeff)
        self.safety_entropy_coeff = float(entropy_coeff if safety_entropy_coeff is None else safety_entropy_coeff)
        self.critic_coeff = float(critic_coeff)
        self.loss_critic_type = loss_critic_type
        self.normalize_advantage = bool(normalize_advantage)
        self.eps = float(eps)
        self._gae_hp = {"gamma": float(gamma), "lmbda": float(lmbda)}
        self._safety_value_estimator = None
        self._held = {name: _HeldParams() for name in ("actor_network", "critic_network", "safety_critic_network")}

    def _functional(self, name: str, detach: bool = False):
        """The context in which ``self.<name>`` runs with ``self.<name>_params`` (``detach``: detached ones)."""
        params, module = getattr(self, f"{name}_params"), getattr(self, name)
        if detach and torch.is_grad_enabled():  # the detached copies differ from the module's own tensors
            return params.detach().to_module(module)
        return self._held[name].context(params, module)  # under no_grad, detached or not computes the same

    # ------------------------------------------------------------------ value estimation
    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> DualPPOLoss:
        """Build the two GAE estimators (task and safety streams); ``hyperparams`` go to both (gamma, lmbda, ...).

        The critics are evaluated by :meth:`estimate_advantages` itself (once on ``t`` and once on ``t + 1`` for both
        values, one pass when the critic has a shared trunk), so the estimators read the values from the data.
        """
        if value_type is None:
            value_type = self.default_value_estimator
        if value_type != ValueEstimators.GAE:
            raise NotImplementedError(f"DualPPOLoss supports ValueEstimators.GAE only, got {value_type}")
        hyperparams.pop("device", None)
        hp = {**self._gae_hp, **hyperparams}
        self._gae_hp = {k: v for k, v in hp.items() if k in ("gamma", "lmbda")}
        self._value_estimator = GAE(value_network=None, **hp)
        self._safety_value_estimator = GAE(value_network=None, **hp)
        self._forward_value_estimator_keys()
        return self

    @property
    def safety_value_estimator(self) -> GAE:
        """The GAE over the safety reward and V_safe."""
        if self._safety_value_estimator is None:
            self.make_value_estimator()
        return self._safety_value_estimator

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        k = self.tensor_keys
        if getattr(self, "_value_estimator", None) is not None:
            self._value_estimator.set_keys(
                advantage=k.advantage, value_target=k.value_target, value=k.value,
                reward=k.reward, done=k.done, terminated=k.terminated,
            )
        if getattr(self, "_safety_value_estimator", None) is not None:
            self._safety_value_estimator.set_keys(
                advantage=k.safety_advantage, value_target=k.safety_value_target, value=k.safety_value,
                reward=k.safety_reward, done=k.done, terminated=k.terminated,
            )

    def _run_critics(self, tensordict: TensorDictBase, detach: bool) -> TensorDictBase:
        with self._functional("critic_network", detach):
            tensordict = self.critic_network(tensordict)
        if self.safety_critic_network is not None:
            with self._functional("safety_critic_network", detach):
                tensordict = self.safety_critic_network(tensordict)
        for key in (self.tensor_keys.value, self.tensor_keys.safety_value):
            if key not in tensordict.keys(True):
                raise KeyError(
                    f"the critics wrote no {key!r}: pass a critic writing both values (make_critics(shared_trunk=True))"
                    " or a separate safety_critic_network, or point set_keys(value=..., safety_value=...) at their keys"
                )
        return tensordict

    @torch.no_grad()
    def estimate_advantages(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write both advantages and value targets into ``tensordict`` (in place) and return it.

        Runs the critics on the current and ``"next"`` observations (overwriting any stale values), then the task
        and safety GAEs. ``tensordict`` must have the time dim last in its batch dims (``[*B, T]``).
        """
        nxt = tensordict.get("next", None)
        if nxt is None:
            raise KeyError("estimate_advantages needs the 'next' sub-tensordict (rollout data from a collector)")
        k = self.tensor_keys
        for what in ("reward", "safety_reward", "done", "terminated"):
            key = getattr(k, what)
            if nxt.get(key, None) is None:  # else TorchRL's GAE fails deep inside ('NoneType' has no 'device')
                raise KeyError(f"DualPPOLoss.estimate_advantages: the rollout has no {what} under ('next', *{key!r}); "
                               f"write it there (the env's reward spec) or set the key with loss.set_keys({what}=...)")
        self._run_critics(tensordict, detach=True)
        self._run_critics(nxt, detach=True)
        self.value_estimator(tensordict)
        self.safety_value_estimator(tensordict)
        return tensordict

    # ------------------------------------------------------------------ helpers
    def _get(self, td: TensorDictBase, key: NestedKey, what: str) -> Tensor:
        val = td.get(key, None)
        if val is None:
            raise KeyError(f"DualPPOLoss: missing {what} under key {key!r}; set it with loss.set_keys({what}=...)")
        return val

    def _weights(self, td: TensorDictBase, shape: torch.Size, dtype, device) -> Tensor:
        w = td.get(self.tensor_keys.priority_weight, None)
        if w is None:
            return torch.ones(shape, dtype=dtype, device=device)
        w = w.to(device=device, dtype=dtype)
        while w.ndim > len(shape) and w.shape[-1] == 1:
            w = w.squeeze(-1)
        if w.shape != shape[: w.ndim]:
            raise ValueError(
                f"priority weights of shape {tuple(w.shape)} do not broadcast to the per-agent loss shape "
                f"{tuple(shape)}: they must be one weight per batch item (shape {tuple(shape[:-1])}) or per entry"
            )
        return w.reshape(w.shape + (1,) * (len(shape) - w.ndim)).expand(shape)

    def _valid(self, td: TensorDictBase, shape: torch.Size, device) -> Tensor:
        m = td.get(self.tensor_keys.mask, None)
        if m is None:
            return torch.ones(shape, dtype=torch.bool, device=device)
        while m.ndim > len(shape) and m.shape[-1] == 1:
            m = m.squeeze(-1)
        if m.shape != shape:
            raise ValueError(f"agent mask {self.tensor_keys.mask!r} has shape {tuple(m.shape)}, expected {tuple(shape)}")
        return m.bool()

    def _check_shapes(self, shape: torch.Size, amask: Tensor, logits_t: Tensor, logits_s: Tensor,
                      old_lp: Tensor) -> None:
        """The stored mask, head logits and log-prob against the action shape ``[*B, A]`` (``.shape`` only)."""
        k, fix = self.tensor_keys, "Collect with make_drs_actor on the env's action mask, or set_keys({}=...)."
        n = (logits_s if logits_s.shape == amask.shape else logits_t).shape[-1]  # the width two of the three share
        for name, key, value, expected in (
            ("logits_task", k.logits_task, logits_t, (*shape, n)),
            ("logits_safe", k.logits_safe, logits_s, (*shape, n)),
            ("action_mask", k.action_mask, amask, (*shape, n)),
            ("sample_log_prob", k.sample_log_prob, old_lp, tuple(shape)),
        ):
            if tuple(value.shape) != expected:
                what = f"{tuple(expected)}" + (" (the action's shape: one log-prob per sample and agent, no trailing "
                                               "dim)" if name == "sample_log_prob" else
                                               f" (the action's shape {tuple(shape)} and {n} actions)")
                raise wrong_shape("DualPPOLoss", name, key, value.shape, what, fix.format(name))

    @staticmethod
    def _standardize(adv: Tensor, valid: Tensor | _Valid) -> Tensor:
        v, n = (valid if isinstance(valid, _Valid) else _Valid(valid, adv.dtype)).of(adv.dtype)
        loc = (adv * v).sum() / n
        scale = (((adv - loc) ** 2 * v).sum() / n).sqrt().clamp_min(1e-4)
        return (adv - loc) / scale

    def _clip_range(self) -> tuple[Tensor, Tensor]:
        return (-self.clip_epsilon).log1p(), self.clip_epsilon.log1p()

    def _clipped_gain(self, log_weight: Tensor, adv: Tensor, valid: Tensor | _Valid,
                      clip_range: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
        mask = valid.mask if isinstance(valid, _Valid) else valid
        log_weight = torch.where(mask, log_weight, torch.zeros_like(log_weight))  # keeps masked entries finite
        lo, hi = self._clip_range() if clip_range is None else clip_range
        clipped = log_weight.clamp(lo, hi)
        gain = torch.minimum(log_weight.exp() * adv, clipped.exp() * adv)
        clip_fraction = _masked_mean((clipped != log_weight).to(adv.dtype), valid)
        return gain, clip_fraction.detach()

    @staticmethod
    def _explained_variance(target: Tensor, pred: Tensor, valid: Tensor | _Valid) -> Tensor:
        v, n = (valid if isinstance(valid, _Valid) else _Valid(valid, target.dtype)).of(target.dtype)
        mt = (target * v).sum() / n
        err = target - pred
        resid = ((err - (err * v).sum() / n) ** 2 * v).sum() / n
        total = ((target - mt) ** 2 * v).sum() / n
        return (1.0 - resid / (total + torch.finfo(target.dtype).eps)).detach()

    # ------------------------------------------------------------------ forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        tensordict = tensordict.clone(False)
        if tensordict.get(k.advantage, None) is None or tensordict.get(k.safety_advantage, None) is None:
            self.estimate_advantages(tensordict)
        adv_t = self._get(tensordict, k.advantage, "advantage").squeeze(-1)
        adv_s = self._get(tensordict, k.safety_advantage, "safety_advantage").squeeze(-1)
        action = self._get(tensordict, k.action, "action")
        shape = action.shape
        if adv_t.shape != shape or adv_s.shape != shape:
            raise ValueError(
                f"advantages {tuple(adv_t.shape)}/{tuple(adv_s.shape)} (trailing 1 dropped) must match the action "
                f"shape {tuple(shape)}"
            )
        valid = self._valid(tensordict, shape, adv_t.device)
        weights = self._weights(tensordict, shape, adv_t.dtype, adv_t.device)
        wv = weights * valid.to(weights.dtype)
        denom = wv.sum().clamp_min(torch.finfo(wv.dtype).tiny)

        def wmean(x: Tensor) -> Tensor:
            return torch.where(valid, x * weights, torch.zeros_like(x)).sum() / denom

        alive = _Valid(valid, adv_t.dtype)  # the float mask and its count, once
        if self.normalize_advantage:
            adv_t, adv_s = self._standardize(adv_t, alive), self._standardize(adv_s, alive)
        alpha = self._get(tensordict, k.alpha, "alpha")
        alpha = alpha.squeeze(-1) if alpha.shape != shape else alpha
        amask = self._get(tensordict, k.action_mask, "action_mask").bool()
        logits_t = self._get(tensordict, k.logits_task, "logits_task")
        logits_s = self._get(tensordict, k.logits_safe, "logits_safe")
        old_lp = self._get(tensordict, k.sample_log_prob, "sample_log_prob")
        self._check_shapes(shape, amask, logits_t, logits_s, old_lp)

        # old (behaviour) log-probs, recomputed from the head logits stored at collection time
        with torch.no_grad():
            legal = amask.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)
            if not bool((legal | ~valid).all()):
                n_bad = int((~legal & valid).sum())
                raise ValueError(
                    f"{n_bad} alive agent-steps took an action that the stored {k.action_mask!r} forbids; the data "
                    "must come from the masked actor (or mark those agents dead in the mask key)"
                )
            old_lp_t = masked_log_softmax(logits_t, amask)
            old_lp_s = masked_log_softmax(logits_s, amask)
            idx = action.long().unsqueeze(-1)
            old_lp_t, old_lp_s = old_lp_t.gather(-1, idx).squeeze(-1), old_lp_s.gather(-1, idx).squeeze(-1)
            old_lp = self._get(tensordict, k.sample_log_prob, "sample_log_prob")
        if old_lp.requires_grad:
            raise RuntimeError(f"the stored {k.sample_log_prob!r} requires grad: collect data under torch.no_grad()")

        # current policy, evaluated on a copy so that the stored (old) head logits are not overwritten
        actor_in = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self._functional("actor_network"):
            dist = self.actor_network.get_dist(actor_in)
        if not isinstance(dist, HybridMaskedCategorical):
            raise TypeError(
                f"DualPPOLoss needs an actor whose distribution is HybridMaskedCategorical, got {type(dist).__name__};"
                " build it with drs_torchrl.modules.make_drs_actor"
            )
        lp_t, lp_s = dist.task_log_prob(action), dist.safe_log_prob(action)
        if self.ratio_mode in ("paper", "paper_is"):
            logw_t, logw_s = lp_t - old_lp_t, lp_s - old_lp_s
        else:
            p_t, p_s = lp_t.exp(), lp_s.exp()
            logw_t = ((1 - alpha) * p_t + alpha * p_s.detach()).clamp_min(self.eps).log() - old_lp
            logw_s = ((1 - alpha) * p_t.detach() + alpha * p_s).clamp_min(self.eps).log() - old_lp

        clip_range = self._clip_range()
        gain_t, clip_t = self._clipped_gain(logw_t, adv_t, alive, clip_range)
        gain_s, clip_s = self._clipped_gain(logw_s, adv_s, alive, clip_range)
        w_t, w_s = (1 - alpha, alpha) if self.head_weights == "alpha" else (torch.ones_like(alpha),) * 2
        c_t = c_s = 1.0
        if self.ratio_mode == "paper_is":  # each head's truncated IS weight against the behaviour (hybrid) policy
            fin_old = torch.where(torch.isfinite(old_lp), old_lp, torch.zeros_like(old_lp))
            c_t = (old_lp_t - fin_old).exp().clamp(max=1.0)
            c_s = (old_lp_s - fin_old).exp().clamp(max=1.0)
        out = {
            "loss_objective_task": -wmean(w_t * c_t * gain_t),
            "loss_objective_safe": -wmean(w_s * c_s * gain_s),
            "clip_fraction_task": clip_t,
            "clip_fraction_safe": clip_s,
        }
        ent_t, ent_s = dist.task_entropy(), dist.safe_entropy()
        if self.entropy_coeff > 0:
            out["loss_entropy_task"] = -self.entropy_coeff * wmean(w_t * ent_t)
        if self.safety_entropy_coeff > 0:
            out["loss_entropy_safe"] = -self.safety_entropy_coeff * wmean(w_s * ent_s)

        with torch.no_grad():
            lp = dist.log_prob(action)
            fin = valid & torch.isfinite(old_lp)
            out["kl_approx_task"] = _masked_mean(torch.where(valid, old_lp_t - lp_t, 0.0), alive)
            out["kl_approx_safe"] = _masked_mean(torch.where(valid, old_lp_s - lp_s, 0.0), alive)
            out["kl_approx"] = _masked_mean(torch.where(fin, old_lp - lp, 0.0), fin)
            out["kl_k3_task"] = _masked_mean(torch.where(valid, kl_k3(lp_t - old_lp_t), 0.0), alive)
            out["kl_k3_safe"] = _masked_mean(torch.where(valid, kl_k3(lp_s - old_lp_s), 0.0), alive)
            out["kl_k3"] = _masked_mean(torch.where(fin, kl_k3(lp - old_lp), 0.0), fin)
            out["entropy_task"] = _masked_mean(ent_t, alive)
            out["entropy_safe"] = _masked_mean(ent_s, alive)
            out["entropy"] = _masked_mean(dist.entropy(), alive)
            out["alpha_mean"] = _masked_mean(alpha, alive)
            if self.ratio_mode == "paper_is":
                out["is_weight_task"], out["is_weight_safe"] = _masked_mean(c_t, alive), _masked_mean(c_s, alive)

        # critics
        critic_in = tensordict.select(*self._critic_in_keys(), strict=False)
        values = self._run_critics(critic_in, detach=False)
        for stream, vkey, tkey in (("task", k.value, k.value_target), ("safe", k.safety_value, k.safety_value_target)):
            pred = self._get(values, vkey, "value" if stream == "task" else "safety_value").squeeze(-1)
            target = self._get(tensordict, tkey, "value_target" if stream == "task" else "safety_value_target")
            target = target.squeeze(-1)
            dist_loss = distance_loss(target, pred, loss_function=self.loss_critic_type)
            out[f"loss_critic_{stream}"] = self.critic_coeff * wmean(dist_loss)
            out[f"explained_variance_{stream}"] = self._explained_variance(target, pred.detach(), alive)
        return TensorDict(out, [])

    @property
    def kl_keys(self) -> tuple[str, ...]:
        """The KL outputs of the ratios this loss clips (what a KL early stop watches; the non-negative k3
        estimates): each head's own (``kl_k3_task``, ``kl_k3_safe``) under ``ratio_mode="paper"`` / ``"paper_is"``, the hybrid
        policy's (``kl_k3``) under ``"hybrid"``."""
        return ("kl_k3",) if self.ratio_mode == "hybrid" else ("kl_k3_task", "kl_k3_safe")

    def _critic_in_keys(self) -> list:
        keys = list(self.critic_network.in_keys)
        if self.safety_critic_network is not None:
            keys += list(self.safety_critic_network.in_keys)
        return keys

    @property
    def in_keys(self) -> list:
        k = self.tensor_keys
        keys = list(self.actor_network.in_keys) + self._critic_in_keys()
        keys += [k.action, k.sample_log_prob, k.logits_task, k.logits_safe, k.mask, k.priority_weight]
        keys += [("next", key) for key in (k.reward, k.safety_reward, k.done, k.terminated)]
        return list(dict.fromkeys(keys))

    @property
    def out_keys(self) -> list:
        keys = ["loss_objective_task", "loss_objective_safe"]
        if self.entropy_coeff > 0:
            keys.append("loss_entropy_task")
        if self.safety_entropy_coeff > 0:
            keys.append("loss_entropy_safe")
        keys += ["loss_critic_task", "loss_critic_safe"]
        return keys

