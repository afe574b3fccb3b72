"""Statistics for evaluation: means with Student-t confidence intervals, and paired
bootstrap intervals for ratios of means (the paper's "+47 %" style comparisons).

The unit of replication is a held-out task (one episode): slots within an episode are
correlated, so intervals are computed over per-task means, never over pooled slots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Interval:
    """mean and a two-sided confidence interval [low, high] from n samples."""

    mean: float
    low: float
    high: float
    n: int
    confidence: float = 0.95

    @property
    def half_width(self) -> float:
        return 0.5 * (self.high - self.low)

    def to_dict(self) -> dict[str, float | int]:
        d = asdict(self)
        d["half_width"] = self.half_width
        return d

    def fmt(self, digits: int = 3) -> str:
        """``mean ± half_width`` with ``digits`` significant digits."""
        if not math.isfinite(self.mean):
            return "n/a"
        if not math.isfinite(self.half_width):
            return f"{self.mean:.{digits}g}"
        return f"{self.mean:.{digits}g} ± {self.half_width:.{max(digits - 1, 1)}g}"


def mean_ci(samples: Sequence[float] | np.ndarray, confidence: float = 0.95) -> Interval:
    """Sample mean and the Student-t interval mean ± t_{(1+c)/2, n-1} s / sqrt(n).

    Exact coverage for normal samples; for n = 1 the interval is (-inf, inf); an empty
    input gives NaN. Non-finite samples are a ``ValueError``.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = np.asarray(samples, dtype=float).ravel()
    n = int(x.size)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, confidence)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"mean_ci: samples contain non-finite values: {x[~np.isfinite(x)][:5]!r}")
    m = float(x.mean())
    if n == 1:
        return Interval(m, -math.inf, math.inf, 1, confidence)
    from scipy.stats import t as student_t

    s = float(x.std(ddof=1))
    half = float(student_t.ppf(0.5 * (1.0 + confidence), n - 1)) * s / math.sqrt(n)
    return Interval(m, m - half, m + half, n, confidence)


def ratio_ci(numerator: Sequence[float] | np.ndarray, denominator: Sequence[float] | np.ndarray,
             *, paired: bool = True, confidence: float = 0.95, n_boot: int = 2000,
             seed: int = 0) -> Interval:
    """mean(numerator) / mean(denominator) with a percentile bootstrap interval.

    paired: the i-th samples come from the same task (same seed), and are resampled
    together; otherwise the two samples are resampled independently. The generator is
    seeded (``seed``), so the interval is reproducible. NaN when either side is empty or
    the denominator's mean is 0.
    """
    a = np.asarray(numerator, dtype=float).ravel()
    b = np.asarray(denominator, dtype=float).ravel()
    if a.size == 0 or b.size == 0 or b.mean() == 0.0:
        return Interval(math.nan, math.nan, math.nan, int(min(a.size, b.size)), confidence)
    if paired and a.size != b.size:
        raise ValueError(f"ratio_ci(paired=True) needs equal sizes, got {a.size} and {b.size}")
    rng = np.random.default_rng(seed)
    if paired:
        idx = rng.integers(0, a.size, size=(n_boot, a.size))
        num, den = a[idx].mean(axis=1), b[idx].mean(axis=1)
    else:
        num = a[rng.integers(0, a.size, size=(n_boot, a.size))].mean(axis=1)
        den = b[rng.integers(0, b.size, size=(n_boot, b.size))].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = num / den
    r = r[np.isfinite(r)]
    point = float(a.mean() / b.mean())
    if r.size < 2:
        return Interval(point, math.nan, math.nan, int(a.size), confidence)
    alpha = 1.0 - confidence
    lo, hi = np.quantile(r, [alpha / 2.0, 1.0 - alpha / 2.0])
    return Interval(point, float(lo), float(hi), int(a.size), confidence)


def percent_change(ratio: Interval) -> Interval:
    """A ratio interval as a percentage change: 100 (r - 1)."""
    return Interval(100.0 * (ratio.mean - 1.0), 100.0 * (ratio.low - 1.0),
                    100.0 * (ratio.high - 1.0), ratio.n, ratio.confidence)
