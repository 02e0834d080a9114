"""The run config as typed objects: one dataclass per section of the recipes' YAML, one per recipe on top.

The dataclasses are the *schema* of ``recipes/config/*.yaml``: each training recipe's YAML names its schema node
first in its defaults list (``defaults: [drs_ppo_schema, base, _self_]``, Hydra's structured-config schema pattern),
so Hydra itself refuses an unknown key, a value of the wrong type or a missing value, naming the key's path, before
the recipe runs. The range checks (``alpha.alpha0`` in (0.5, 1), positive budgets, ``optim.lr > 0``, ...) are in the
dataclasses' ``__post_init__``, which runs when a config becomes typed: :func:`to_schema`.

A default here is the shipped recipe's value (``to_schema({}, "drs_ppo")`` is ``recipes/config/drs_ppo.yaml``), so
a partial plain dict (tests, doctests, notebooks) means "the recipe with these values". The pass-through sections
stay free-form dicts: ``env.kwargs`` (the simulation core's overrides), ``risk`` (the
:class:`~drs_torchrl.transforms.DCZRiskAnnotator`'s keyword arguments) and ``alpha`` (the
:class:`~drs_torchrl.transforms.AlphaScheduler`'s, whose ``alpha0``, ``tau_risk`` and ``mode`` are checked here).

=========  =======================  ==================================  ============
algorithm  schema                   ConfigStore node (YAML)             recipe
=========  =======================  ==================================  ============
drs_ppo    :class:`DRSPPOConfig`    ``drs_ppo_schema`` (drs_ppo.yaml)   drs_ppo.py
cppo       :class:`PPOConfig`       ``ppo_schema`` (ppo.yaml)           ppo.py
ppo_lag    :class:`PPOLagConfig`    ``ppo_lag_schema`` (ppo_lag.yaml)   ppo_lag.py
cdqn       :class:`DQNConfig`       ``dqn_schema`` (dqn.yaml)           dqn.py
cd3qn      :class:`CD3QNConfig`     ``dqn_schema`` (dqn.yaml)           dqn.py
=========  =======================  ==================================  ============

The sections are in :mod:`drs_torchrl.training.sections`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, is_dataclass
from typing import Any, Dict, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue

from drs_torchrl.training.sections import (
    BufferConfig, CheckpointConfig, CollectorConfig, DQNLossConfig, DQNOptimConfig, DRSModelConfig, DRSPPOLossConfig,
    EnvConfig, EvalConfig, ExplorationConfig, LoggerConfig, ModelConfig, PPOLagLossConfig, PPOLossConfig,
    PPOOptimConfig, ProjectionConfig, SamplerConfig, _choice, _real, _whole,
)

__all__ = ["SCHEMA_VERSION", "SCHEMAS", "RunConfig", "DRSPPOConfig", "PPOConfig", "PPOLagConfig", "DQNConfig",
           "CD3QNConfig", "to_schema", "to_plain", "compose_recipe"]

#: The version of the schema stored with a checkpoint's config (:func:`to_plain`); raised when a key changes meaning.
SCHEMA_VERSION = 1


# ---------------------------------------------------------------------------------------------- recipes
_ALPHA_MODES = ("piecewise", "smooth")


@dataclass
class RunConfig:
    """The sections every training recipe shares (``recipes/config/base.yaml``); a recipe's schema extends it."""

    algorithm: str = "???"
    seed: int = 0
    device: str = "cpu"
    env: EnvConfig = field(default_factory=EnvConfig)
    risk: Dict[str, Any] = field(default_factory=lambda: {"ttc_mask_threshold": 1.2})
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    resume: Optional[str] = None
    eval: EvalConfig = field(default_factory=EvalConfig)
    progress: bool = True
    torch_threads: int = 1

    def __post_init__(self) -> None:
        _whole("seed", self.seed, 0, "seeds are non-negative integers, e.g. seed=0.")
        _whole("torch_threads", self.torch_threads, 1, "e.g. torch_threads=1.")
        mb, fpb = getattr(getattr(self, "optim", None), "minibatch_size", None), self.collector.frames_per_batch
        if mb is not None and mb > fpb:
            raise ValueError(f"optim.minibatch_size={mb} is larger than collector.frames_per_batch={fpb}: a minibatch "
                             f"is drawn from one batch; pass optim.minibatch_size <= {fpb}, e.g. {max(fpb // 8, 1)}.")


@dataclass
class PPOConfig(RunConfig):
    """CPPO (``recipes/ppo.py``, ``recipes/config/ppo.yaml``).

    Examples:
        >>> from drs_torchrl.training.config import PPOConfig, to_schema
        >>> cfg = to_schema({"algorithm": "cppo", "optim": {"lr": 1e-3}})
        >>> type(cfg) is PPOConfig, cfg.optim.lr, cfg.optim.epochs, cfg.projection
        (True, 0.001, 10, None)
    """

    algorithm: str = "cppo"
    loss: PPOLossConfig = field(default_factory=PPOLossConfig)
    optim: PPOOptimConfig = field(default_factory=PPOOptimConfig)
    projection: Optional[ProjectionConfig] = None  # set by +preset=paper, unused by CPPO


@dataclass
class PPOLagConfig(RunConfig):
    """PPO-Lagrangian (``recipes/ppo_lag.py``, ``recipes/config/ppo_lag.yaml``)."""

    algorithm: str = "ppo_lag"
    loss: PPOLagLossConfig = field(default_factory=PPOLagLossConfig)
    optim: PPOOptimConfig = field(default_factory=PPOOptimConfig)
    projection: Optional[ProjectionConfig] = None  # set by +preset=paper, unused by PPO-Lagrangian


@dataclass
class DRSPPOConfig(RunConfig):
    """DRS-PPO (``recipes/drs_ppo.py``, ``recipes/config/drs_ppo.yaml``).

    ``alpha`` holds the :class:`~drs_torchrl.transforms.AlphaScheduler`'s keyword arguments (free-form: any of its
    arguments may be added, ``+alpha.temperature=0.02``); ``alpha0``, ``tau_risk`` and ``mode`` are checked here.

    Examples:
        >>> from drs_torchrl.training.config import to_schema
        >>> cfg = to_schema({"algorithm": "drs_ppo", "projection": {"headroom": 4}})
        >>> cfg.alpha["alpha0"], cfg.projection.headroom, cfg.model.safety_ratio
        (0.8, 4.0, 0.27)
        >>> to_schema({"algorithm": "drs_ppo", "alpha": {"alpha0": 0.4}})
        Traceback (most recent call last):
        ...
        ValueError: alpha.alpha0=0.4 is invalid: it must lie in the open interval (0.5, 1) (the paper), e.g. ...
    """

    algorithm: str = "drs_ppo"
    #: the main job's collection: 2 processes x 11 worlds in one SUMO each, one 28-decision episode per world a batch
    collector: CollectorConfig = field(default_factory=lambda: CollectorConfig(
        num_workers=2, num_worlds=11, frames_per_batch=616, total_frames=48048))
    alpha: Dict[str, Any] = field(default_factory=lambda: {"alpha0": 0.8, "tau_risk": 0.5, "mode": "piecewise"})
    model: DRSModelConfig = field(default_factory=DRSModelConfig)
    loss: DRSPPOLossConfig = field(default_factory=DRSPPOLossConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    optim: PPOOptimConfig = field(default_factory=PPOOptimConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        alpha0, tau = self.alpha.get("alpha0", 0.8), self.alpha.get("tau_risk", 0.5)
        if isinstance(alpha0, bool) or not isinstance(alpha0, (int, float)) or not 0.5 < alpha0 < 1.0:
            raise ValueError(f"alpha.alpha0={alpha0!r} is invalid: it must lie in the open interval (0.5, 1) (the "
                             "paper), e.g. alpha.alpha0=0.8.")
        _real("alpha.tau_risk", tau, 0.0, "risk is in [w0, 1], e.g. alpha.tau_risk=0.5.", hi=1.0)
        _choice("alpha.mode", self.alpha.get("mode", "piecewise"), _ALPHA_MODES)


@dataclass
class DQNConfig(RunConfig):
    """CDQN (``recipes/dqn.py``, ``recipes/config/dqn.yaml``; its schema node also takes ``algorithm=cd3qn``).

    Examples:
        >>> from drs_torchrl.training.config import to_schema
        >>> type(to_schema({"algorithm": "cd3qn"})).__name__, to_schema({"algorithm": "cdqn"}).buffer.size
        ('CD3QNConfig', 50000)
    """

    algorithm: str = "cdqn"
    double_dqn: Optional[bool] = None  # None: true for cd3qn, false for cdqn
    loss: DQNLossConfig = field(default_factory=DQNLossConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    optim: DQNOptimConfig = field(default_factory=DQNOptimConfig)


@dataclass
class CD3QNConfig(DQNConfig):
    """CD3QN: CDQN's schema with double Q-learning and the dueling head (``python recipes/dqn.py algorithm=cd3qn``)."""

    algorithm: str = "cd3qn"


#: ``{algorithm: its schema}``; the recipes' YAML name theirs in the ConfigStore as ``<config_name>_schema``.
SCHEMAS: Dict[str, type] = {"drs_ppo": DRSPPOConfig, "cppo": PPOConfig, "ppo_lag": PPOLagConfig, "cdqn": DQNConfig,
                            "cd3qn": CD3QNConfig}
_STORE_NODES = {"drs_ppo_schema": DRSPPOConfig, "ppo_schema": PPOConfig, "ppo_lag_schema": PPOLagConfig,
                "dqn_schema": DQNConfig}


def to_schema(cfg: Any, algorithm: str | None = None, *, recipe: str | None = None) -> RunConfig:
    """The typed config of a run: a plain dict (partial or whole) or a Hydra ``DictConfig`` merged onto its schema.

    Missing sections and keys take the recipe's defaults, unknown keys and wrong types are refused (naming the key's
    path), then every section's range checks run (``__post_init__``). A ``schema_version`` key (:func:`to_plain`) is
    dropped.

    Args:
        cfg: the run config.
        algorithm: the schema's algorithm; default ``cfg["algorithm"]``.
        recipe: the calling recipe's config name (``"dqn"``); an algorithm another recipe trains is refused.

    Raises:
        MissingMandatoryValue: a value left ``???``, naming its path.
        ValueError: an unknown algorithm, an unknown key, a wrong type (``omegaconf.ValidationError`` and
            ``ConfigKeyError`` are ``ValueError``/``KeyError`` subclasses naming ``full_key``) or a value out of range.

    Examples:
        >>> from drs_torchrl.training.config import to_schema
        >>> to_schema({"algorithm": "cppo", "optim": {"lrr": 1e-3}})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        omegaconf.errors.ConfigKeyError: Key 'lrr' not in 'PPOOptimConfig'
            full_key: optim.lrr
        ...
    """
    if OmegaConf.is_config(cfg):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    elif is_dataclass(cfg):
        cfg = to_plain(cfg)
    cfg = {k: v for k, v in dict(cfg or {}).items() if k not in ("schema_version", "hydra")}
    name = str(algorithm if algorithm is not None else cfg.get("algorithm", "???"))
    if name not in SCHEMAS:
        raise ValueError(f"algorithm={name!r} is invalid: it must be one of {tuple(SCHEMAS)}; e.g. algorithm=drs_ppo.")
    if recipe is not None and not issubclass(SCHEMAS[name], _STORE_NODES[f"{recipe}_schema"]):
        ours = [a for a, schema in SCHEMAS.items() if issubclass(schema, _STORE_NODES[f"{recipe}_schema"])]
        theirs = next(node[: -len("_schema")] for node, schema in _STORE_NODES.items()
                      if issubclass(SCHEMAS[name], schema))
        raise ValueError(f"recipes/{recipe}.py trains algorithm={' or algorithm='.join(ours)}, got algorithm={name!r} "
                         f"(trained by recipes/{theirs}.py).")
    # a ??? merged onto a default keeps the default: look for them before
    if missing := sorted(OmegaConf.missing_keys(OmegaConf.create(cfg))):
        raise MissingMandatoryValue(f"missing value(s) of {', '.join(missing)} (???): set them, e.g. {missing[0]}=...")
    merged: DictConfig = OmegaConf.merge(OmegaConf.structured(SCHEMAS[name]), {**cfg, "algorithm": name})
    return OmegaConf.to_object(merged)


def to_plain(cfg: Any) -> Dict[str, Any]:
    """The plain dict of a typed config (or a ``DictConfig``) with ``schema_version``: what a checkpoint stores.

    Examples:
        >>> from drs_torchrl.training.config import to_plain, to_schema
        >>> plain = to_plain(to_schema({"algorithm": "cdqn"}))
        >>> plain["schema_version"], plain["optim"]["lr"], to_schema(plain).loss.target_update
        (1, 0.0005, 'soft')
    """
    node = OmegaConf.structured(cfg) if is_dataclass(cfg) else cfg
    plain = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else dict(node)
    return {**plain, "schema_version": SCHEMA_VERSION}


def compose_recipe(config_name: str, overrides: Any = (), config_dir: Any = None) -> DictConfig:
    """Hydra's compose of a recipe's YAML (``recipes/config/<config_name>.yaml``) outside ``@hydra.main``.

    The training YAMLs name their schema node first, so composing them needs this module's ConfigStore nodes: a
    bare ``hydra.compose`` before ``drs_torchrl.training`` was imported fails with "Could not load
    'drs_ppo_schema'". Benchmarks, tests and notebooks compose through here.

    Args:
        config_name: the YAML's name without ``.yaml`` (``"drs_ppo"``, ``"ppo"``, ``"ppo_lag"``, ``"dqn"``, ...).
        overrides: Hydra overrides (``["seed=1", "env.scenario=ij"]``).
        config_dir: the config folder; default ``recipes/config`` of the current directory's checkout.

    Raises:
        FileNotFoundError: ``config_dir`` does not exist (run from the repository root or pass it).

    Examples:
        >>> from drs_torchrl.training.config import compose_recipe
        >>> cfg = compose_recipe("drs_ppo", ["seed=3"])  # from the repository root
        >>> cfg.seed
        3
    """
    import pathlib

    from hydra import compose, initialize_config_dir

    folder = pathlib.Path(config_dir if config_dir is not None else "recipes/config").resolve()
    if not folder.is_dir():
        raise FileNotFoundError(f"config_dir {folder} does not exist; run from the repository root or pass "
                                "config_dir=<checkout>/recipes/config")
    with initialize_config_dir(config_dir=str(folder), version_base="1.3"):
        return compose(config_name=config_name, overrides=list(overrides))


def _register() -> None:
    store = ConfigStore.instance()
    for name, schema in _STORE_NODES.items():
        store.store(name=name, node=schema)


_register()
