"""Training room: the algorithm registry, ``Run`` (a recipe's bookkeeping), builders, checkpoints, the collector
factory and per-iteration statistics for the recipes.

Above ``evaluation`` (it scores training episodes with the one metrics module) and below ``recipes``.
"""

from drs_torchrl.training.algorithms import (
    ALGORITHMS,
    AlgorithmSpec,
    build_policy,
    get_algorithm,
    register_algorithm,
    unregister_algorithm,
)
from drs_torchrl.training.builders import action_spec, cfg_get, cfg_kwargs, decision_dt, make_env_factory
from drs_torchrl.training.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from drs_torchrl.training.config import SCHEMAS, to_plain, to_schema  # registers the recipes' YAML schema
from drs_torchrl.training.collector import DeterministicEpisodes, iteration_seed, make_collector, seed_iteration
from drs_torchrl.training.logger import BACKENDS, RunLogger, make_logger, run_name
from drs_torchrl.training.recipe import (Checkpointer, ReplayContents, evaluate_checkpoint, final_evaluation, hydra_run_dir,
                                         load_policy, seed_everything)
from drs_torchrl.training.run import Run
from drs_torchrl.training.targets import scale_rewards_, step_discount
from drs_torchrl.training.guard import NonFiniteError, StepGuard, nonfinite_tensors
from drs_torchrl.training.reliability import (
    INTERRUPT,
    CollectorWorkerDied,
    CollectorWorkerHung,
    GracefulInterrupt,
    ResumeError,
    TrainingInterrupted,
    TrainingStopped,
    check_resume,
    continue_history,
    validate_run_config,
)
from drs_torchrl.training.stats import LossAverager, TrainingStats, optimise_epochs, parameter_norms

__all__ = [
    "INTERRUPT",
    "GracefulInterrupt",
    "NonFiniteError",
    "ResumeError",
    "StepGuard",
    "TrainingInterrupted",
    "TrainingStopped",
    "CollectorWorkerDied",
    "CollectorWorkerHung",
    "check_resume",
    "continue_history",
    "nonfinite_tensors",
    "validate_run_config",
    "ALGORITHMS",
    "AlgorithmSpec",
    "Checkpointer",
    "Run",
    "action_spec",
    "build_policy",
    "cfg_get",
    "cfg_kwargs",
    "decision_dt",
    "evaluate_checkpoint",
    "load_policy",
    "final_evaluation",
    "get_algorithm",
    "hydra_run_dir",
    "make_env_factory",
    "register_algorithm",
    "unregister_algorithm",
    "seed_everything",
    "BACKENDS",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "DeterministicEpisodes",
    "ReplayContents",
    "RunLogger",
    "LossAverager",
    "TrainingStats",
    "optimise_epochs",
    "parameter_norms",
    "iteration_seed",
    "load_checkpoint",
    "make_collector",
    "make_logger",
    "rng_state",
    "run_name",
    "save_checkpoint",
    "seed_iteration",
    "set_rng_state",
    "scale_rewards_",
    "step_discount",
    "SCHEMAS",
    "to_plain",
    "to_schema",
]
