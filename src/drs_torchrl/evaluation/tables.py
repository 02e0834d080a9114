"""Result tables: a markdown table like the paper's Table I, plus JSON and CSV files.

The common structure is ``results[scenario][algorithm][metric] -> SeedStat`` (see
:func:`~drs_torchrl.evaluation.aggregate_seeds`). Markdown cells read ``mean ± half width`` (95 % CI over seeds;
the mean alone for one seed); the best algorithm of each row is bold, as in the paper (lower is better for CR,
TT, ALA and ALO, higher for AS and Reward, following the paper's bolding).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from drs_torchrl.evaluation.aggregate import SeedStat
from drs_torchrl.evaluation.metrics import METRIC_LABELS

__all__ = ["TABLE_METRICS", "BETTER", "markdown_table", "summary_markdown", "write_results", "read_results"]

#: The rows of the paper's Table I for each scenario.
TABLE_METRICS = ("cr", "as", "tt", "ala", "alo", "reward")

#: Direction of "better" per metric (-1 lower, +1 higher), used to bold the best algorithm of each row.
BETTER = {"cr": -1, "cr_av": -1, "as": 1, "tt": -1, "ala": -1, "alo": -1, "reward": 1, "off_road": -1, "arrived": 1}

Results = Mapping[str, Mapping[str, Mapping[str, SeedStat]]]

_SHORT = {"cr": "CR", "cr_av": "CR/AV", "as": "AS", "tt": "TT", "ala": "ALA", "alo": "ALO", "reward": "Reward",
          "off_road": "Off-road", "arrived": "Arrived", "steps": "Steps"}


def _cell(stat: SeedStat | None, decimals: int) -> str:
    if stat is None or not math.isfinite(stat.mean):
        return "-"
    if math.isfinite(stat.half_width):
        return f"{stat.mean:.{decimals}f} ± {stat.half_width:.{decimals}f}"
    return f"{stat.mean:.{decimals}f}"


def markdown_table(
    results: Results,
    *,
    algorithms: Sequence[str] | None = None,
    metrics: Sequence[str] = TABLE_METRICS,
    decimals: int = 2,
    bold_best: bool = True,
) -> str:
    """A markdown table with one row per (scenario, metric) and one column per algorithm.

    Args:
        results: ``results[scenario][algorithm][metric] -> SeedStat``.
        algorithms: column order (default: first-seen order).
        metrics: row order within each scenario.
        decimals: digits after the point.
        bold_best: bold the best mean of each row (ties all bold; needs at least two algorithms).

    Examples:
        >>> from drs_torchrl.evaluation import aggregate_seeds, markdown_table
        >>> res = {"lveb": {"CPPO": aggregate_seeds([{"cr": 30.0}, {"cr": 40.0}]),
        ...                 "DRS-PPO": aggregate_seeds([{"cr": 0.0}, {"cr": 2.0}])}}
        >>> print(markdown_table(res, metrics=["cr"]))
        | Scenario | Metric | CPPO | DRS-PPO |
        |---|---|---|---|
        | LVEB | CR | 35.00 ± 63.53 | **1.00 ± 12.71** |
    """
    algos = list(algorithms) if algorithms is not None else list(dict.fromkeys(a for s in results.values() for a in s))
    lines = ["| Scenario | Metric | " + " | ".join(algos) + " |", "|" + "---|" * (len(algos) + 2)]
    for scenario, by_algo in results.items():
        for i, metric in enumerate(metrics):
            stats = [by_algo.get(a, {}).get(metric) for a in algos]
            cells = [_cell(s, decimals) for s in stats]
            means = [round(s.mean, decimals) if s is not None and math.isfinite(s.mean) else None for s in stats]
            finite = [m for m in means if m is not None]
            if bold_best and metric in BETTER and len(finite) >= 2:
                best = max(finite) if BETTER[metric] > 0 else min(finite)
                cells = [f"**{c}**" if m == best else c for c, m in zip(cells, means)]
            label = scenario.upper() if i == 0 else ""
            lines.append(f"| {label} | {_SHORT.get(metric, metric)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_markdown(summary: Mapping[str, float], *, title: str | None = None, decimals: int = 2) -> str:
    """A two-column markdown table of one evaluation summary (``{metric: mean over episodes}``).

    Examples:
        >>> from drs_torchrl.evaluation import summary_markdown
        >>> print(summary_markdown({"cr": 12.5, "as": 9.0, "episodes": 8}))
        | Metric | Value |
        |---|---|
        | CR (%) | 12.50 |
        | AS (m/s) | 9.00 |
        | Episodes | 8 |
    """
    lines = [f"**{title}**", ""] if title else []
    lines += ["| Metric | Value |", "|---|---|"]
    for k, v in summary.items():
        if k == "episodes":
            lines.append(f"| Episodes | {int(v)} |")
        else:
            lines.append(f"| {METRIC_LABELS.get(k, k)} | {float(v):.{decimals}f} |")
    return "\n".join(lines)


def write_results(results: Results, out_dir: str | Path, stem: str = "results", **table_kw) -> dict[str, Path]:
    """Writes ``<stem>.md`` (markdown table), ``<stem>.json`` (nested, with per-seed values) and ``<stem>.csv``
    (long format: scenario, algorithm, metric, mean, ci95, low, high, n) under ``out_dir``.

    Returns:
        ``{"md": path, "json": path, "csv": path}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"{stem}.{ext}" for ext in ("md", "json", "csv")}
    paths["md"].write_text(markdown_table(results, **table_kw) + "\n")
    nested = {s: {a: {m: st.to_dict() for m, st in by_m.items()} for a, by_m in by_a.items()} for s, by_a in results.items()}
    paths["json"].write_text(json.dumps(nested, indent=2, allow_nan=True) + "\n")
    with paths["csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "algorithm", "metric", "mean", "ci95", "low", "high", "n"])
        for s, by_a in results.items():
            for a, by_m in by_a.items():
                for m, st in by_m.items():
                    w.writerow([s, a, m, st.mean, st.half_width, st.low, st.high, st.n])
    return paths


def read_results(path: str | Path) -> dict[str, dict[str, dict[str, SeedStat]]]:
    """Reads a ``<stem>.json`` written by :func:`write_results` back into ``SeedStat`` objects."""
    raw = json.loads(Path(path).read_text())
    return {
        s: {a: {m: SeedStat(d["mean"], d["ci95"], d["n"], tuple(d["values"])) for m, d in by_m.items()}
            for a, by_m in by_a.items()}
        for s, by_a in raw.items()
    }
