"""The sections of the run config: one dataclass per section of the recipes' YAML, with its range checks.

Each ``__post_init__`` refuses a value out of range naming the key, the value and the fix (``optim.lr=0.0 is
invalid: it must be a finite number > 0; ...``); unknown keys and wrong types are refused before, by OmegaConf /
Hydra, against the field types. The recipes' top-level configs that compose them are in
:mod:`drs_torchrl.training.config`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from drs_torchrl.envs.scenarios import get_scenario
from drs_torchrl.training.logger import BACKENDS as LOGGER_BACKENDS

__all__ = [
    "EnvConfig", "CollectorConfig", "ModelConfig", "DRSModelConfig", "LoggerConfig", "CheckpointConfig", "EvalConfig",
    "PPOOptimConfig", "DQNOptimConfig", "PPOLossConfig", "DRSPPOLossConfig", "PPOLagLossConfig", "DQNLossConfig",
    "SamplerConfig", "ProjectionConfig", "BufferConfig", "ExplorationConfig",
]


# ---------------------------------------------------------------------------------------------- range checks
def _whole(key: str, value: Any, minimum: int, fix: str, maximum: int | None = None) -> None:
    """Refuses ``value`` unless a whole number in ``minimum..maximum`` (``None``: no upper bound)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and float(value) == int(value)
    if not ok or int(value) < minimum:
        raise ValueError(f"{key}={value!r} is invalid: it must be a whole number >= {minimum}; {fix}")
    if maximum is not None and int(value) > maximum:
        raise ValueError(f"{key}={value!r} is invalid: it must be a whole number in {minimum}..{maximum}; {fix}")


def _real(key: str, value: Any, lo: float, fix: str, hi: float | None = None) -> None:
    """Refuses ``value`` unless a finite number in ``(lo, hi]`` (``hi`` None: ``> lo``)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) and value > lo
    if not ok or (hi is not None and value > hi):
        bounds = f"in ({lo:g}, {hi:g}]" if hi is not None else f"> {lo:g}"
        raise ValueError(f"{key}={value!r} is invalid: it must be a finite number {bounds}; {fix}")


def _choice(key: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{key}={value!r} is invalid: it must be one of {choices}; e.g. {key}={choices[0]}.")


# ---------------------------------------------------------------------------------------------- shared sections
@dataclass
class EnvConfig:
    """``env``: the scenario and the env built by :func:`~drs_torchrl.training.make_env_factory`.

    ``None`` leaves a value to the scenario or the simulation core (``horizon``: the scenario's; ``train_horizon``:
    ``horizon``; ``constraints``: all of the mask's). ``kwargs`` is forwarded to the core as it is.

    Examples:
        >>> from drs_torchrl.training.config import EnvConfig
        >>> EnvConfig(scenario="ij", n_av=3).decision_interval
        5
        >>> EnvConfig(n_av=5)
        Traceback (most recent call last):
        ...
        ValueError: env.n_av=5 is invalid: it must be a whole number in 1..4; the scenarios hold 1 to 4 AVs, ...
    """

    scenario: str = "lveb"
    n_av: int = 2
    obs_mode: str = "fused"
    backend: str = "libsumo"
    horizon: Optional[int] = None
    train_horizon: Optional[int] = 140
    max_nodes: Optional[int] = None
    decision_interval: int = 5
    constraints: Optional[List[str]] = None
    crash_penalty: str = "severity"
    reward: str = "kit"
    kwargs: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            get_scenario(self.scenario)
        except ValueError as exc:
            raise ValueError(f"env.scenario={self.scenario!r} is invalid: {exc}") from None
        _whole("env.n_av", self.n_av, 1, "the scenarios hold 1 to 4 AVs, e.g. env.n_av=2.", maximum=4)
        _choice("env.obs_mode", self.obs_mode, ("fused", "local"))
        _choice("env.backend", self.backend, ("libsumo", "traci"))
        if self.horizon is not None:
            _whole("env.horizon", self.horizon, 1, "it is the episode length in 0.1 s steps, e.g. 300, or null.")
        if self.train_horizon is not None:
            _whole("env.train_horizon", self.train_horizon, 1,
                   "it is the training episodes' length in 0.1 s steps, e.g. 140, or null.")
        if self.max_nodes is not None:
            _whole("env.max_nodes", self.max_nodes, 1, "it is the graph's node budget, e.g. 16, or null.")
        _whole("env.decision_interval", self.decision_interval, 1,
               "it is the SUMO steps (0.1 s) per action, e.g. env.decision_interval=5.")
        _choice("env.crash_penalty", self.crash_penalty, ("severity", "flat"))
        _choice("env.reward", self.reward, ("kit", "paper"))


@dataclass
class CollectorConfig:
    """``collector``: the frame budget and where the env steps run (:func:`~drs_torchrl.training.make_collector`).

    Examples:
        >>> from drs_torchrl.training.config import CollectorConfig
        >>> CollectorConfig(frames_per_batch=600, total_frames=100)
        Traceback (most recent call last):
        ...
        ValueError: collector.total_frames=100 is invalid: the run collects whole batches of ...
    """

    num_workers: int = 1
    #: worlds per collection process, all in one SUMO simulation (envs.tiled_env.MASCSTiledEnv); 1 = one world
    num_worlds: int = 1
    frames_per_batch: int = 600
    total_frames: int = 48000
    reset_at_each_iter: bool = True
    backend: str = "local"
    ray_address: Optional[str] = None
    ray_num_cpus: Optional[int] = None
    worker_timeout_s: Optional[float] = 300.0

    def __post_init__(self) -> None:
        fpb, total = self.frames_per_batch, self.total_frames
        t = self.worker_timeout_s
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not t > 0):
            raise ValueError(f"collector.worker_timeout_s={t!r} is invalid: it is the seconds a collection worker may "
                             "take to answer (longer than its slowest batch), e.g. 300, or null to wait forever.")
        _whole("collector.frames_per_batch", fpb, 1,
               "it is the number of env steps per iteration over all workers, e.g. collector.frames_per_batch=600.")
        if isinstance(total, bool) or not isinstance(total, (int, float)) or float(total) != int(total) or total < fpb:
            raise ValueError(
                f"collector.total_frames={total!r} is invalid: the run collects whole batches of "
                f"collector.frames_per_batch={fpb} frames, so it must be a whole number >= {fpb} (else 0 iterations "
                f"run and an untrained checkpoint is written); e.g. collector.total_frames={fpb * 40}.")
        if total % fpb:
            warnings.warn(f"collector.total_frames={total} is not a multiple of collector.frames_per_batch={fpb}: the "
                          f"run stops after {total // fpb} iterations ({total // fpb * fpb} frames).", stacklevel=2)
        _whole("collector.num_workers", self.num_workers, 1, "e.g. collector.num_workers=1 (in process).")
        if fpb % self.num_workers:
            raise ValueError(f"collector.frames_per_batch={fpb} is not divisible by collector.num_workers="
                             f"{self.num_workers}; pass a multiple, e.g. collector.frames_per_batch="
                             f"{fpb - fpb % self.num_workers or self.num_workers}.")
        _whole("collector.num_worlds", self.num_worlds, 1,
               "it is the worlds of one SUMO simulation per worker, e.g. collector.num_worlds=8 (1 = one world).")
        _choice("collector.backend", self.backend, ("local", "ray"))
        if self.ray_num_cpus is not None:
            _whole("collector.ray_num_cpus", self.ray_num_cpus, 1, "e.g. collector.ray_num_cpus=16, or null.")


@dataclass
class ModelConfig:
    """``model``: the GCN widths of every actor and critic (:class:`~drs_torchrl.modules.TaskActorNet`)."""

    gcn_hidden: List[int] = field(default_factory=lambda: [64, 128])
    mlp_hidden: List[int] = field(default_factory=lambda: [128])
    ego_skip: int = 64

    def __post_init__(self) -> None:
        for name in ("gcn_hidden", "mlp_hidden"):
            for width in getattr(self, name):
                _whole(f"model.{name}", width, 1, f"layer widths are positive, e.g. model.{name}=[64,128].")
        _whole("model.ego_skip", self.ego_skip, 0, "it is the ego features' width beside the GCN (0: none), e.g. 64.")


@dataclass
class DRSModelConfig(ModelConfig):
    """``model`` of DRS-PPO: also the safety head's size and whether the critics share one network."""

    safety_ratio: float = 0.27
    shared_critic: bool = True
    #: the safety head also reads the agent's DCZ risk (beyond the paper; docs/learner.md)
    safety_reads_risk: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.safety_reads_risk, bool):
            raise ValueError(f"model.safety_reads_risk={self.safety_reads_risk!r} is invalid: it must be true or false, "
                             "e.g. model.safety_reads_risk=true.")
        _real("model.safety_ratio", self.safety_ratio, 0.0, "the safety head's size over the task head's, e.g. 0.27.",
              hi=1.0)


@dataclass
class LoggerConfig:
    """``logger``: ``wandb`` (always offline), ``csv`` or ``none``."""

    backend: str = "wandb"
    project: str = "drs_torchrl"

    def __post_init__(self) -> None:
        if self.backend not in LOGGER_BACKENDS:
            raise ValueError(f"logger.backend={self.backend!r} is invalid: it must be one of {LOGGER_BACKENDS}; "
                             "e.g. logger.backend=csv (or none).")


@dataclass
class CheckpointConfig:
    """``checkpoint``: iterations between checkpoints (0: only the final ``last.pt``)."""

    interval: int = 10

    def __post_init__(self) -> None:
        _whole("checkpoint.interval", self.interval, 0,
               "it is the iterations between checkpoints (0: only the final one), e.g. 10.")


@dataclass
class EvalConfig:
    """``eval``: the final evaluation, the periodic ones and their GIF (:mod:`drs_torchrl.training.media`)."""

    episodes: int = 20
    deterministic: bool = True
    interval: int = 0
    gif: bool = True
    gif_size: List[int] = field(default_factory=lambda: [480, 160])
    gif_fps: float = 4.0
    gif_max_frames: int = 60

    def __post_init__(self) -> None:
        _whole("eval.episodes", self.episodes, 0,
               "it is the final evaluation's episodes (0: skip), e.g. eval.episodes=20.")
        _whole("eval.interval", self.interval, 0, "it is the number of iterations between evaluations during "
               "training (0: only the final one), e.g. eval.interval=10.")
        if len(self.gif_size) != 2 or min(self.gif_size) < 16:
            raise ValueError(f"eval.gif_size={list(self.gif_size)!r} must be [width, height] in pixels (>= 16 each), "
                             "e.g. eval.gif_size=[480,160].")
        if self.gif_max_frames < 2:
            raise ValueError(f"eval.gif_max_frames={self.gif_max_frames!r} must be an integer >= 2, e.g. 60.")
        if not self.gif_fps > 0:
            raise ValueError(f"eval.gif_fps={self.gif_fps!r} must be > 0 frames per second, e.g. 4.")


# ---------------------------------------------------------------------------------------------- learner sections
def _check_optim(cfg: Any) -> None:
    _real("optim.lr", cfg.lr, 0.0, "a learning rate is a finite number > 0, e.g. optim.lr=7.5e-4.")
    _real("optim.max_grad_norm", cfg.max_grad_norm, 0.0,
          "it clips the gradient norm: a finite number > 0, e.g. optim.max_grad_norm=1.0.")
    _whole("optim.max_bad_steps", cfg.max_bad_steps, 1,
           "it is the number of non-finite steps in a row tolerated, e.g. 3.")


@dataclass
class PPOOptimConfig:
    """``optim`` of the PPO family: Adam, the passes over each batch and the guarded steps."""

    lr: float = 1.5e-3
    fused: bool = True
    epochs: int = 10
    minibatch_size: int = 256
    max_grad_norm: float = 1.0
    max_bad_steps: int = 3
    #: KL early stop (Stable-Baselines3's ``target_kl``): the iteration's update ends before the first minibatch
    #: whose approximate KL from the collecting policy exceeds 1.5 x this; null = all ``epochs``
    target_kl: Optional[float] = None
    #: constant (optim.lr throughout) | linear (from optim.lr down to 0 over the run, as SB3's PPO schedule)
    lr_schedule: str = "linear"

    def __post_init__(self) -> None:
        _check_optim(self)
        _choice("optim.lr_schedule", self.lr_schedule, ("constant", "linear"))
        if self.target_kl is not None:
            _real("optim.target_kl", self.target_kl, 0.0, "it is the approximate KL per update at which (x 1.5) the "
                  "PPO epochs stop, e.g. optim.target_kl=0.05, or null for no early stop.")
        _whole("optim.epochs", self.epochs, 1, "it is the passes over each batch, e.g. optim.epochs=10.")
        _whole("optim.minibatch_size", self.minibatch_size, 1, "e.g. optim.minibatch_size=64.")


@dataclass
class DQNOptimConfig:
    """``optim`` of CDQN / CD3QN: Adam and the gradient steps per collected batch."""

    lr: float = 5.0e-4
    fused: bool = True
    updates_per_batch: int = 150
    max_grad_norm: float = 10.0
    max_bad_steps: int = 3

    def __post_init__(self) -> None:
        _check_optim(self)
        _whole("optim.updates_per_batch", self.updates_per_batch, 1,
               "it is the DQN gradient steps per collected batch, e.g. 150.")


def _check_gamma(cfg: Any) -> None:
    _real("loss.gamma", cfg.gamma, 0.0, "a discount is in (0, 1], e.g. loss.gamma=0.9.", hi=1.0)
    if getattr(cfg, "gamma_per_second", None) is not None:
        _real("loss.gamma_per_second", cfg.gamma_per_second, 0.0, "a discount per second is in (0, 1], e.g. 0.9, "
              "or null.", hi=1.0)


@dataclass
class PPOLossConfig:
    """``loss`` of CPPO: the clipped-PPO loss's keyword arguments plus the recipe's discount and reward scale.

    ``ratio_mode`` and ``head_weights`` are DualPPOLoss's (set by the shared ``+preset=paper``): ``None`` here, and
    never passed to the single-head losses.
    """

    gamma: float = 0.9
    gamma_per_second: Optional[float] = 0.9
    reward_scale: float = 0.01
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.003
    critic_coeff: float = 0.5
    loss_critic_type: str = "smooth_l1"
    normalize_advantage: bool = True
    ratio_mode: Optional[str] = None
    head_weights: Optional[str] = None

    def __post_init__(self) -> None:
        _check_gamma(self)
        _real("loss.reward_scale", self.reward_scale, 0.0, "both rewards are multiplied by it, e.g. 0.01.")
        _real("loss.lmbda", self.lmbda, -1e-12, "GAE's lambda is in [0, 1], e.g. loss.lmbda=0.95.", hi=1.0)
        _real("loss.clip_epsilon", self.clip_epsilon, 0.0, "e.g. loss.clip_epsilon=0.2.", hi=1.0)
        for name in ("entropy_coeff", "critic_coeff"):
            _real(f"loss.{name}", getattr(self, name), -1e-12, f"a weight >= 0, e.g. loss.{name}=0.5.")
        _choice("loss.loss_critic_type", self.loss_critic_type, ("smooth_l1", "l2", "l1"))


@dataclass
class DRSPPOLossConfig(PPOLossConfig):
    """``loss`` of DRS-PPO (:class:`~drs_torchrl.objectives.DualPPOLoss`): each head's ratio and surrogate weight."""

    ratio_mode: Optional[str] = "paper"
    head_weights: Optional[str] = "alpha"

    def __post_init__(self) -> None:
        super().__post_init__()
        _choice("loss.ratio_mode", self.ratio_mode, ("paper", "paper_is", "hybrid"))
        _choice("loss.head_weights", self.head_weights, ("alpha", "none"))


@dataclass
class PPOLagLossConfig(PPOLossConfig):
    """``loss`` of PPO-Lagrangian: the cost critic, the cost limit and the multiplier's updates."""

    cost_critic_coeff: float = 0.5
    cost_limit: float = 0.02
    lagrange_init: float = 0.0
    lagrange_lr: float = 0.05
    lagrange_max: Optional[float] = 100.0
    ttc_threshold: Optional[float] = 1.5
    ttc_cost_weight: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        _real("loss.cost_limit", self.cost_limit, -1e-12, "the allowed mean cost per AV-step, >= 0, e.g. 0.02.")
        _real("loss.lagrange_lr", self.lagrange_lr, 0.0, "e.g. loss.lagrange_lr=0.05.")
        if self.ttc_threshold is not None:
            _real("loss.ttc_threshold", self.ttc_threshold, 0.0, "seconds, e.g. 1.5, or null (collisions only).")


@dataclass
class DQNLossConfig:
    """``loss`` of CDQN / CD3QN: the discount, TorchRL's ``DQNLoss`` function and the target network's updates."""

    gamma: float = 0.9
    loss_function: str = "l2"
    target_update: str = "soft"
    tau: float = 0.01
    hard_update_interval: int = 500

    def __post_init__(self) -> None:
        _check_gamma(self)
        _choice("loss.loss_function", self.loss_function, ("l2", "l1", "smooth_l1"))
        _choice("loss.target_update", self.target_update, ("soft", "hard"))
        _real("loss.tau", self.tau, 0.0, "the Polyak weight of a soft update, in (0, 1], e.g. 0.01.", hi=1.0)
        _whole("loss.hard_update_interval", self.hard_update_interval, 1, "optimiser steps, e.g. 500.")


@dataclass
class SamplerConfig:
    """``sampler``: :class:`~drs_torchrl.data.RiskRolloutMinibatcher`'s keyword arguments (DRS-PPO)."""

    kappa: float = 1.0
    beta: float = 1.0
    floor: float = 0.001
    without_replacement: bool = False

    def __post_init__(self) -> None:
        for name in ("kappa", "beta"):
            _real(f"sampler.{name}", getattr(self, name), -1e-12, f"an exponent >= 0, e.g. sampler.{name}=1.0.")
        _real("sampler.floor", self.floor, 0.0, "the smallest priority, > 0, e.g. 0.001.")


@dataclass
class ProjectionConfig:
    """``projection``: DRS-PPO's parameter-norm projection (the other PPO recipes accept and ignore it, for the
    shared ``+preset=paper``).

    Without ``max_norm`` each ball sits at its headroom times its actor's initial norm (``safety_headroom`` null:
    ``headroom``); ``safety_ratio`` is rho with a fixed ``max_norm`` (docs/learner.md, "Projection bounds").
    """

    enabled: bool = True
    max_norm: Optional[float] = None
    headroom: Optional[float] = 2.4
    safety_headroom: Optional[float] = 2.65
    safety_ratio: Optional[float] = None
    warn_pinned_iterations: int = 10

    def __post_init__(self) -> None:
        if self.max_norm is not None:
            _real("projection.max_norm", self.max_norm, 0.0, "a fixed C, e.g. 12.0, or null (from the initial norms).")
        for name in ("headroom", "safety_headroom"):
            if getattr(self, name) is not None and not getattr(self, name) >= 1.0:
                raise ValueError(f"projection.{name}={getattr(self, name)!r} is invalid: a ball inside the initial "
                                 f"norm acts from the first step; pass a number >= 1, e.g. projection.{name}=1.5.")
        if self.safety_ratio is not None:
            _real("projection.safety_ratio", self.safety_ratio, 0.0, "rho, e.g. 0.27.", hi=1.0)
        _whole("projection.warn_pinned_iterations", self.warn_pinned_iterations, 1, "iterations, e.g. 10.")


@dataclass
class BufferConfig:
    """``buffer``: the DQN replay (``risk_prioritized``: :class:`~drs_torchrl.data.RiskPrioritizedSampler`)."""

    size: int = 50000
    batch_size: int = 64
    risk_prioritized: bool = False
    kappa: float = 1.0
    beta: float = 0.4

    def __post_init__(self) -> None:
        _whole("buffer.size", self.size, 1, "it is the replay capacity in transitions, e.g. buffer.size=50000.")
        _whole("buffer.batch_size", self.batch_size, 1, "e.g. buffer.batch_size=64.")
        if self.batch_size > self.size:
            raise ValueError(f"buffer.batch_size={self.batch_size} is larger than buffer.size={self.size}: the replay "
                             "could never fill one sample; pass buffer.batch_size <= buffer.size.")
        for name in ("kappa", "beta"):
            _real(f"buffer.{name}", getattr(self, name), -1e-12, f"an exponent >= 0, e.g. buffer.{name}=0.4.")


@dataclass
class ExplorationConfig:
    """``exploration``: the DQN recipes' e-greedy schedule."""

    eps_init: float = 1.0
    eps_end: float = 0.05
    annealing_frames: int = 12000

    def __post_init__(self) -> None:
        for name in ("eps_init", "eps_end"):
            _real(f"exploration.{name}", getattr(self, name), -1e-12, "a probability, e.g. 0.05.", hi=1.0)
        _whole("exploration.annealing_frames", self.annealing_frames, 1, "frames, e.g. 12000.")
