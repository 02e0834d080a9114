"""The PPO-family recipes' update of one iteration, built from the run config: one definition that the recipes and
the learning-ladder tests both call, so the ladder exercises the recipes' own wiring (reward scale, the GAEs, the
sampler, the projection, the optimiser settings).

* :class:`PPOUpdate` (CPPO, PPO-Lagrangian): rewards x ``loss.reward_scale`` -> GAE (the loss's value estimator) ->
  uniform minibatches without replacement -> ``optim.epochs`` of guarded Adam steps.
* :class:`DualPPOUpdate` (DRS-PPO): rewards x ``loss.reward_scale`` -> both GAEs -> risk-prioritised minibatches with
  IS weights (``cfg.sampler``) -> guarded Adam steps, each followed by the parameter-norm projection
  (``cfg.projection``).

Examples:
    >>> import torch
    >>> from drs_torchrl.training import build_policy, get_algorithm
    >>> from drs_torchrl.training.updates import build_projection
    >>> cfg = {"model": {"gcn_hidden": [8], "mlp_hidden": [8]}, "projection": {"enabled": True, "headroom": 1.5}}
    >>> actor, modules = build_policy("drs_ppo", cfg)
    >>> proj = build_projection(cfg, modules)
    >>> round(proj.max_norm / max(float(torch.cat([p.flatten() for p in modules["task_actor"].parameters()]).norm()),
    ...       float(torch.cat([p.flatten() for p in modules["safety_actor"].parameters()]).norm()) / 0.27), 3)
    1.5
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from drs_torchrl.training.builders import cfg_get, cfg_kwargs
from drs_torchrl.training.stats import optimise_epochs
from drs_torchrl.training.targets import scale_rewards_

__all__ = ["PPOUpdate", "DualPPOUpdate", "build_projection", "make_optimizer"]


def make_optimizer(cfg: Any, loss: torch.nn.Module) -> torch.optim.Adam:
    """The recipes' Adam over ``loss.parameters()`` at ``cfg.optim.lr``.

    With ``optim.fused`` (default true) it runs torch's fused Adam kernel: one call for all parameters instead of
    ~10 tensor ops per parameter (on the recipes' networks 5x less CPU time per step than the per-tensor loop, the
    same update up to float rounding). It falls back to the default loop where torch has no fused kernel for the
    parameters (a device other than CPU/CUDA, non-float parameters).

    Raises:
        ValueError: ``optim.fused`` is not a boolean.

    Examples:
        >>> import torch
        >>> from drs_torchrl.training.updates import make_optimizer
        >>> opt = make_optimizer({"optim": {"lr": 1e-3}}, torch.nn.Linear(2, 1))
        >>> type(opt).__name__, opt.defaults["lr"], opt.defaults["fused"]
        ('Adam', 0.001, True)
    """
    params = list(loss.parameters())
    fused = cfg_get(cfg, "optim.fused", True)
    if not isinstance(fused, bool):
        raise ValueError(f"optim.fused={fused!r} is invalid: it must be true (torch's fused Adam kernel) or false "
                         "(the per-tensor loop), e.g. optim.fused=false.")
    if fused and not all(p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in params):
        fused = False  # no fused kernel there
    return torch.optim.Adam(params, lr=float(cfg_get(cfg, "optim.lr")), fused=True if fused else None)


def build_projection(cfg: Any, modules: dict):
    """The DRS-PPO parameter-norm projection of ``cfg.projection`` (``None`` when disabled): a fixed ``max_norm``
    (the paper preset's C = 12) or C from the initial norms times ``headroom`` (inactive at initialisation)."""
    from drs_torchrl.objectives import ParameterNormProjection

    if not bool(cfg_get(cfg, "projection.enabled", True)):
        return None
    ratio = float(cfg_get(cfg, "projection.safety_ratio", 0.27))
    task, safe = modules["task_actor"], modules["safety_actor"]
    if (max_norm := cfg_get(cfg, "projection.max_norm")) is not None:
        return ParameterNormProjection(task, safe, max_norm=float(max_norm), ratio=ratio)
    return ParameterNormProjection.from_initial_norms(task, safe, ratio=ratio,
                                                      headroom=float(cfg_get(cfg, "projection.headroom", 1.5)))


class PPOUpdate:
    """One iteration's update of a clipped-PPO loss (CPPO, PPO-Lagrangian) from the run config.

    Args:
        cfg: the run config (``loss.reward_scale``, ``collector.frames_per_batch``, ``optim.*``).
        loss: the algorithm's loss (``AlgorithmSpec.build_loss``); its ``value_estimator`` writes the advantages.
        optim: the optimiser of ``loss.parameters()``.

    Calling it with a collected batch (raw rewards) updates the networks and returns the loss averages.
    """

    def __init__(self, cfg: Any, loss: torch.nn.Module, optim: torch.optim.Optimizer) -> None:
        from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer

        self.cfg, self.loss, self.optim = cfg, loss, optim
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(int(cfg_get(cfg, "collector.frames_per_batch"))),
                                             sampler=SamplerWithoutReplacement(),
                                             batch_size=int(cfg_get(cfg, "optim.minibatch_size")))

    def advantages(self, batch: TensorDictBase) -> None:
        from drs_torchrl.objectives.masked_ppo import check_rollout_keys

        k = self.loss.tensor_keys  # what TorchRL's GAE reads, named (else: 'NoneType' has no attribute 'device')
        check_rollout_keys(f"{type(self.loss).__name__}.value_estimator", batch,
                           {"reward": k.reward, "done": k.done, "terminated": k.terminated})
        self.loss.value_estimator(batch, params=self.loss.critic_network_params,
                                  target_params=self.loss.target_critic_network_params)

    def minibatches(self, batch: TensorDictBase):
        self.buffer.empty()
        self.buffer.extend(batch.reshape(-1))
        return self.buffer

    def after_step(self):
        return None

    def __call__(self, batch: TensorDictBase) -> dict[str, float]:
        cfg = self.cfg
        scale_rewards_(batch, float(cfg_get(cfg, "loss.reward_scale", 1.0)))
        with torch.no_grad():
            self.advantages(batch)  # on the whole rollout, before minibatching
        return optimise_epochs(self.loss, self.minibatches(batch), self.optim, epochs=int(cfg_get(cfg, "optim.epochs")),
                               max_grad_norm=float(cfg_get(cfg, "optim.max_grad_norm")), after_step=self.after_step(),
                               max_bad_steps=int(cfg_get(cfg, "optim.max_bad_steps", 3)))


class DualPPOUpdate(PPOUpdate):
    """DRS-PPO's update: both GAEs, risk-prioritised minibatches with IS weights (``cfg.sampler``) and the
    parameter-norm projection (``cfg.projection``, :func:`build_projection`) after every step.

    Args:
        cfg, loss, optim: as :class:`PPOUpdate` (``loss`` a :class:`~drs_torchrl.objectives.DualPPOLoss`).
        modules: the policy's modules (``task_actor``, ``safety_actor``) for the projection.
    """

    def __init__(self, cfg: Any, loss: torch.nn.Module, optim: torch.optim.Optimizer, modules: dict) -> None:
        from drs_torchrl.data import RiskRolloutMinibatcher

        from drs_torchrl.contract import Keys

        self.cfg, self.loss, self.optim = cfg, loss, optim
        self.projection = build_projection(cfg, modules)
        sampler_kwargs = cfg_kwargs(cfg_get(cfg, "sampler"))
        self.minibatcher = RiskRolloutMinibatcher(int(cfg_get(cfg, "optim.minibatch_size")), **sampler_kwargs)
        # what the minibatches carry: the loss's inputs once the GAEs are written (no ("next", ...) entries), the
        # advantages and value targets, the sampler's risk and agent mask; the rest of the rollout (next
        # observations, env info) is not copied at every minibatch
        k = loss.tensor_keys
        keys = [key for key in loss.in_keys if not (isinstance(key, tuple) and key[0] == "next")]
        keys += [k.advantage, k.safety_advantage, k.value_target, k.safety_value_target,
                 sampler_kwargs.get("risk_key", Keys.risk), sampler_kwargs.get("mask_key", Keys.mask)]
        self.minibatch_keys = list(dict.fromkeys(key for key in keys if key is not None))

    def advantages(self, batch: TensorDictBase) -> None:
        self.loss.estimate_advantages(batch)

    def minibatches(self, batch: TensorDictBase):
        self.minibatcher.set_rollout(batch.select(*self.minibatch_keys, strict=False))
        return self.minibatcher

    def after_step(self):
        return self.projection
