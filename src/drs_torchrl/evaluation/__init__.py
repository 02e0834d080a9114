"""Evaluation room: the one metrics module, aggregation over seeds, tables, figures, the evaluation runner and episode videos.

Above ``objectives``/``data`` and below ``training`` and ``recipes``; nothing here imports a recipe.
"""

from drs_torchrl.evaluation.aggregate import SeedStat, aggregate_seeds, t_interval
from drs_torchrl.evaluation.figures import load_history, plot_training_curves
from drs_torchrl.evaluation.metrics import METRIC_LABELS, METRICS, EpisodeMetrics, summarize
from drs_torchrl.evaluation.runner import (
    EvaluationResult,
    env_step_length,
    evaluate_policy,
    evaluation_seeds,
    play_episode,
    progress_bar,
)
from drs_torchrl.evaluation.reference import REFERENCE_NAMES, evaluate_reference
from drs_torchrl.evaluation.tables import (
    BETTER,
    TABLE_METRICS,
    markdown_table,
    read_results,
    summary_markdown,
    write_results,
)
from drs_torchrl.evaluation.video import episode_frames, save_gif, side_by_side

__all__ = [
    "BETTER",
    "METRICS",
    "METRIC_LABELS",
    "REFERENCE_NAMES",
    "TABLE_METRICS",
    "EpisodeMetrics",
    "EvaluationResult",
    "SeedStat",
    "aggregate_seeds",
    "env_step_length",
    "episode_frames",
    "evaluate_policy",
    "evaluate_reference",
    "evaluation_seeds",
    "load_history",
    "markdown_table",
    "play_episode",
    "plot_training_curves",
    "progress_bar",
    "read_results",
    "save_gif",
    "side_by_side",
    "summarize",
    "summary_markdown",
    "t_interval",
    "write_results",
]
