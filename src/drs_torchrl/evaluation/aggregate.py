"""Aggregation over training seeds: mean and a 95 % confidence interval from Student's t distribution.

A training recipe run once per seed gives one evaluation summary per seed (:func:`~drs_torchrl.evaluation.summarize`
over the evaluation episodes). The paper-style table reports, per metric, the mean over seeds and the half width
``t_{0.975, n-1} * s / sqrt(n)`` of the 95 % interval, with ``s`` the sample standard deviation (``ddof=1``). One
seed has no interval: the half width is NaN and tables print the mean alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

from scipy import stats

__all__ = ["SeedStat", "aggregate_seeds", "t_interval"]


@dataclass(frozen=True)
class SeedStat:
    """Mean and 95 % interval of one metric over training seeds.

    Attributes:
        mean: the mean over seeds.
        half_width: half width of the interval (NaN for fewer than 2 seeds).
        n: number of seeds with a finite value.
        values: the per-seed values, in input order.
    """

    mean: float
    half_width: float
    n: int
    values: tuple[float, ...]

    @property
    def low(self) -> float:
        """Lower end of the interval."""
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        """Upper end of the interval."""
        return self.mean + self.half_width

    def to_dict(self) -> dict:
        """A JSON-friendly dict (``mean``, ``ci95``, ``low``, ``high``, ``n``, ``values``)."""
        d = asdict(self)
        d["values"] = list(self.values)
        d["ci95"] = d.pop("half_width")
        d["low"], d["high"] = self.low, self.high
        return d


def t_interval(values: Sequence[float], confidence: float = 0.95) -> SeedStat:
    """Mean and Student-t confidence half width of ``values`` (NaN values are ignored).

    Args:
        values: one number per training seed.
        confidence: the two-sided level, in (0, 1).

    Examples:
        >>> from drs_torchrl.evaluation import t_interval
        >>> s = t_interval([1.0, 2.0, 3.0])
        >>> s.mean, round(s.half_width, 4), s.n   # t_{0.975,2} = 4.3027, s = 1
        (2.0, 2.4841, 3)
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"t_interval: confidence={confidence!r} must be in (0, 1), e.g. 0.95.")
    vals = tuple(float(v) for v in values)
    finite = [v for v in vals if math.isfinite(v)]
    n = len(finite)
    if n == 0:
        return SeedStat(float("nan"), float("nan"), 0, vals)
    mean = sum(finite) / n
    if n < 2:
        return SeedStat(mean, float("nan"), n, vals)
    sd = math.sqrt(sum((v - mean) ** 2 for v in finite) / (n - 1))
    q = float(stats.t.ppf(0.5 + confidence / 2.0, df=n - 1))
    return SeedStat(mean, q * sd / math.sqrt(n), n, vals)


def aggregate_seeds(
    summaries: Sequence[Mapping[str, float]], confidence: float = 0.95, metrics: Sequence[str] | None = None
) -> dict[str, SeedStat]:
    """Aggregates per-seed evaluation summaries into ``{metric: SeedStat}``.

    Args:
        summaries: one ``{metric: value}`` mapping per training seed (e.g. from ``summarize``).
        confidence: interval level.
        metrics: which metrics to keep (default: every key present in any summary, in first-seen order).

    Examples:
        >>> from drs_torchrl.evaluation import aggregate_seeds
        >>> agg = aggregate_seeds([{"cr": 10.0}, {"cr": 20.0}, {"cr": 30.0}])
        >>> agg["cr"].mean, agg["cr"].n
        (20.0, 3)
    """
    if not summaries:
        raise ValueError("aggregate_seeds: no summaries given (pass one evaluation summary per training seed).")
    names = list(metrics) if metrics is not None else list(dict.fromkeys(k for s in summaries for k in s))
    return {k: t_interval([float(s.get(k, float("nan"))) for s in summaries], confidence) for k in names}
