"""Training room: logger factory, checkpoints, collector factory and per-iteration statistics for the recipes.

Above ``evaluation`` (it scores training episodes with the one metrics module) and below ``recipes``.
"""

from drs_torchrl.training.builders import ALGORITHMS, build_policy, cfg_get, make_env_factory
from drs_torchrl.training.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from drs_torchrl.training.collector import DeterministicEpisodes, SeededEnvFactory, iteration_seed, make_collector, seed_iteration
from drs_torchrl.training.logger import BACKENDS, RunLogger, make_logger, run_name
from drs_torchrl.training.recipe import Checkpointer, ReplayContents, evaluate_checkpoint, final_evaluation, end_iteration, hydra_run_dir, make_run_collector, seed_everything, start_run
from drs_torchrl.training.targets import scale_rewards_, step_discount
from drs_torchrl.training.guard import NonFiniteError, StepGuard, nonfinite_tensors
from drs_torchrl.training.reliability import (
    INTERRUPT,
    GracefulInterrupt,
    ResumeError,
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
    "check_resume",
    "continue_history",
    "nonfinite_tensors",
    "validate_run_config",
    "ALGORITHMS",
    "Checkpointer",
    "build_policy",
    "cfg_get",
    "end_iteration",
    "evaluate_checkpoint",
    "make_run_collector",
    "final_evaluation",
    "hydra_run_dir",
    "make_env_factory",
    "seed_everything",
    "start_run",
    "BACKENDS",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "DeterministicEpisodes",
    "ReplayContents",
    "RunLogger",
    "SeededEnvFactory",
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
]
