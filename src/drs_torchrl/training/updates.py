"""The PPO-family recipes' update of one iteration, built from the run config: one definition that the recipes and
the learning-ladder tests both call, so the ladder exercises the recipes' own wiring (reward scale, the GAEs, the
sampler, the projection, the optimiser settings).

* :class:`PPOUpdate` (CPPO, PPO-Lagrangian): rewards x ``loss.reward_scale`` -> GAE (the loss's value estimator) ->
  uniform minibatches without replacement -> ``optim.epochs`` of guarded Adam steps (ended early by
  ``optim.target_kl`` when set, on the loss's ``kl_keys``, else ``optimise_epochs``'s default).
* :class:`DualPPOUpdate` (DRS-PPO): rewards x ``loss.reward_scale`` -> both GAEs -> risk-prioritised minibatches with
  IS weights (``cfg.sampler``) -> guarded Adam steps, each followed by the parameter-norm projection
  (``cfg.projection``).

Examples:
    >>> import torch
    >>> from drs_torchrl.training import build_policy, get_algorithm
    >>> from drs_torchrl.training.updates import build_projection
    >>> cfg = {"model": {"gcn_hidden": [8], "mlp_hidden": [8]},
    ...        "projection": {"enabled": True, "headroom": 2.0, "safety_headroom": None}}
    >>> actor, modules = build_policy("drs_ppo", cfg)
    >>> proj = build_projection(cfg, modules)
    >>> norm = lambda m: float(torch.cat([p.detach().flatten() for p in m.parameters()]).norm())
    >>> c_task, c_safe = proj.bounds
    >>> round(c_task / norm(modules["task_actor"]), 3), round(c_safe / norm(modules["safety_actor"]), 3)
    (2.0, 2.0)
    >>> build_projection({"projection": {"max_norm": 12.0, "safety_ratio": 0.27}}, modules).bounds  # the paper's
    (12.0, 3.24)
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from drs_torchrl.training.builders import cfg_get, cfg_kwargs
from drs_torchrl.training.stats import optimise_epochs
from drs_torchrl.training.targets import scale_rewards_

__all__ = ["PPOUpdate", "DualPPOUpdate", "build_projection", "make_optimizer", "scheduled_lr", "set_scheduled_lr"]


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


def scheduled_lr(cfg: Any, progress: float) -> float:
    """The learning rate of an iteration under ``optim.lr_schedule``: ``optim.lr`` throughout (``constant``; also
    for a plain config without the key) or decayed linearly from it to 0 over the run (``linear``, the recipes'
    default, as Stable-Baselines3's PPO schedules it),
    ``progress`` being the share of the run's iterations done before this one.

    Examples:
        >>> cfg = {"optim": {"lr": 1e-3, "lr_schedule": "linear"}}
        >>> [round(scheduled_lr(cfg, p), 6) for p in (0.0, 0.5, 0.9)]
        [0.001, 0.0005, 0.0001]
    """
    lr, schedule = float(cfg_get(cfg, "optim.lr")), cfg_get(cfg, "optim.lr_schedule", "constant")
    if schedule == "constant":
        return lr
    if schedule == "linear":
        return lr * (1.0 - min(max(float(progress), 0.0), 1.0))
    raise ValueError(f"optim.lr_schedule={schedule!r} is invalid: it must be 'constant' or 'linear'.")


def set_scheduled_lr(cfg: Any, optim: torch.optim.Optimizer, progress: float) -> float:
    """Sets every parameter group of ``optim`` to :func:`scheduled_lr` and returns it (the PPO recipes, before each
    iteration's update)."""
    lr = scheduled_lr(cfg, progress)
    for group in optim.param_groups:
        group["lr"] = lr
    return lr


def build_projection(cfg: Any, modules: dict):
    """The DRS-PPO parameter-norm projection of ``cfg.projection`` (``None`` when disabled).

    * ``projection.max_norm`` set: a fixed ``C`` and ``rho = projection.safety_ratio`` (default 0.27), the paper's
      form (its preset: ``C = 12``, ``rho = 0.27``).
    * ``projection.max_norm`` null (the recipe default): each ball at a multiple of its actor's initial norm,
      ``C = headroom ||theta_0||``, ``rho C = safety_headroom ||phi_0||`` (2.4 and 2.65 when both are unset; a
      null ``safety_headroom`` beside a ``headroom`` = ``headroom``;
      :meth:`~drs_torchrl.objectives.ParameterNormProjection.from_initial_norms`): ``rho`` comes from the two
      initial norms, so ``projection.safety_ratio`` must be null there.

    Raises:
        ValueError: ``projection.safety_ratio`` given without ``projection.max_norm``; a headroom < 1.
    """
    from drs_torchrl.objectives import (
        DEFAULT_HEADROOM, DEFAULT_NORM_RATIO, DEFAULT_SAFETY_HEADROOM, ParameterNormProjection,
    )

    if not bool(cfg_get(cfg, "projection.enabled", True)):
        return None
    ratio = cfg_get(cfg, "projection.safety_ratio")
    task, safe = modules["task_actor"], modules["safety_actor"]
    if (max_norm := cfg_get(cfg, "projection.max_norm")) is not None:
        return ParameterNormProjection(task, safe, max_norm=max_norm,
                                       ratio=DEFAULT_NORM_RATIO if ratio is None else ratio)
    if ratio is not None:
        raise ValueError(f"projection.safety_ratio={ratio!r} is only used with a fixed projection.max_norm: with "
                         "max_norm=null each ball sits at a multiple of its actor's initial norm and rho follows from "
                         "them; set projection.safety_ratio=null (and projection.safety_headroom for the safety "
                         "ball), or give both, e.g. projection.max_norm=12.0 projection.safety_ratio=0.27 (the paper).")
    headroom, safety_headroom = cfg_get(cfg, "projection.headroom"), cfg_get(cfg, "projection.safety_headroom")
    if headroom is None:  # both unset: the library's defaults; a headroom alone sets both balls
        headroom = DEFAULT_HEADROOM
        safety_headroom = DEFAULT_SAFETY_HEADROOM if safety_headroom is None else safety_headroom
    return ParameterNormProjection.from_initial_norms(task, safe, headroom=headroom, safety_headroom=safety_headroom)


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

    def __call__(self, batch: TensorDictBase, progress: float = 0.0) -> dict[str, float]:
        """Updates on ``batch``; ``progress`` (the share of the run's iterations done before it) sets the learning
        rate of ``optim.lr_schedule`` (:func:`scheduled_lr`), logged as ``loss/lr``."""
        cfg = self.cfg
        lr = set_scheduled_lr(cfg, self.optim, progress)
        scale_rewards_(batch, float(cfg_get(cfg, "loss.reward_scale", 1.0)))
        with torch.no_grad():
            self.advantages(batch)  # on the whole rollout, before minibatching
        logs = optimise_epochs(self.loss, self.minibatches(batch), self.optim, epochs=int(cfg_get(cfg, "optim.epochs")),
                               max_grad_norm=float(cfg_get(cfg, "optim.max_grad_norm")), after_step=self.after_step(),
                               max_bad_steps=int(cfg_get(cfg, "optim.max_bad_steps", 3)),
                               target_kl=cfg_get(cfg, "optim.target_kl"),
                               **({"kl_keys": self.loss.kl_keys} if hasattr(self.loss, "kl_keys") else {}))
        return {**logs, "loss/lr": lr}


class DualPPOUpdate(PPOUpdate):
    """DRS-PPO's update: both GAEs, risk-prioritised minibatches with IS weights (``cfg.sampler``) and the
    parameter-norm projection (``cfg.projection``, :func:`build_projection`) after every step.

    Each iteration logs the share of its optimiser steps in which each ball acted (``loss/proj_active_task``,
    ``loss/proj_active_safe``) and warns once per actor when that share was 1 for
    ``projection.warn_pinned_iterations`` iterations in a row
    (:class:`~drs_torchrl.objectives.projection.ProjectionPinMonitor`).

    Args:
        cfg, loss, optim: as :class:`PPOUpdate` (``loss`` a :class:`~drs_torchrl.objectives.DualPPOLoss`).
        modules: the policy's modules (``task_actor``, ``safety_actor``) for the projection.
    """

    def __init__(self, cfg: Any, loss: torch.nn.Module, optim: torch.optim.Optimizer, modules: dict) -> None:
        from drs_torchrl.data import RiskRolloutMinibatcher

        from drs_torchrl.contract import Keys

        from drs_torchrl.objectives.projection import DEFAULT_PIN_PATIENCE, ProjectionPinMonitor

        self.cfg, self.loss, self.optim = cfg, loss, optim
        self.projection = build_projection(cfg, modules)
        self.pin_monitor = None if self.projection is None else ProjectionPinMonitor(
            cfg_get(cfg, "projection.warn_pinned_iterations", DEFAULT_PIN_PATIENCE))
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

    def __call__(self, batch: TensorDictBase, progress: float = 0.0) -> dict[str, float]:
        logs = super().__call__(batch, progress)
        if self.pin_monitor is not None:
            self.pin_monitor.update(logs.get("loss/proj_active_task"), logs.get("loss/proj_active_safe"))
        return logs
