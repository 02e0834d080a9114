"""Figures: training curves per algorithm with 95 % confidence bands over seeds (matplotlib, PNG).

Each training run writes ``history.jsonl`` (one JSON object per iteration, see
:class:`drs_torchrl.training.RunLogger`); :func:`load_history` reads one metric of a run and
:func:`plot_training_curves` draws, per algorithm, the mean over seeds on a common frame grid (linear
interpolation inside each run's range) with a Student-t band.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from drs_torchrl.evaluation.aggregate import t_interval

__all__ = ["load_history", "plot_training_curves"]

Curve = tuple[Sequence[float], Sequence[float]]


def load_history(run_dir: str | Path, metric: str, step_key: str = "frames") -> Curve:
    """Reads ``(steps, values)`` of ``metric`` from ``<run_dir>/history.jsonl`` (rows lacking it are skipped).

    Raises:
        FileNotFoundError: no history file in ``run_dir``.
        KeyError: no row of the history holds ``metric``.
    """
    path = Path(run_dir) / "history.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"load_history: {path} does not exist; pass the run directory of a training recipe.")
    steps, values = [], []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        if metric in row and step_key in row:
            steps.append(float(row[step_key]))
            values.append(float(row[metric]))
    if not steps:
        raise KeyError(f"load_history: {path} has no rows with {metric!r} and {step_key!r}.")
    return steps, values


def plot_training_curves(
    curves: Mapping[str, Sequence[Curve]],
    path: str | Path,
    *,
    ylabel: str = "task return",
    xlabel: str = "frames",
    title: str | None = None,
    confidence: float = 0.95,
    points: int = 100,
) -> Path:
    """Plots one mean curve with a confidence band per algorithm and saves it as PNG.

    Args:
        curves: ``{algorithm: [(steps, values) per seed]}``.
        path: output PNG path (parent folders are created).
        ylabel, xlabel, title: axis labels and title.
        confidence: band level (Student t over seeds; no band with one seed).
        points: size of the common step grid.

    Returns:
        The written path.

    Examples:
        >>> import tempfile, os
        >>> from drs_torchrl.evaluation import plot_training_curves
        >>> runs = {"CPPO": [([0, 10, 20], [0.0, 1.0, 2.0]), ([0, 10, 20], [0.0, 2.0, 3.0])]}
        >>> p = plot_training_curves(runs, os.path.join(tempfile.mkdtemp(), "curves.png"))
        >>> p.stat().st_size > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not curves:
        raise ValueError("plot_training_curves: no curves given ({algorithm: [(steps, values), ...]}).")
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=120)
    for algo, runs in curves.items():
        runs = [(np.asarray(s, float), np.asarray(v, float)) for s, v in runs if len(s) > 0]
        if not runs:
            continue
        lo = max(s.min() for s, _ in runs)
        hi = min(s.max() for s, _ in runs)
        if hi <= lo:  # runs do not overlap: plot the first one alone
            grid = runs[0][0]
            ys = [runs[0][1]]
        else:
            grid = np.linspace(lo, hi, points)
            ys = [np.interp(grid, s, v) for s, v in runs]
        stack = np.stack(ys)
        stats = [t_interval(stack[:, j], confidence) for j in range(stack.shape[1])]
        mean = np.array([s.mean for s in stats])
        (line,) = ax.plot(grid, mean, label=f"{algo} (n={len(ys)})")
        hw = np.array([s.half_width for s in stats])
        if np.isfinite(hw).all():
            ax.fill_between(grid, mean - hw, mean + hw, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


