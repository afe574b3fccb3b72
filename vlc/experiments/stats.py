"""Statistics for evaluation: intervals that fit the quantity they describe.

The unit of replication is a held-out task (one episode): slots within an episode are
correlated, so intervals are computed over per-task means, never over pooled slots. A
learned policy adds a second level, its training seed: :func:`hierarchical_ci` resamples
seeds, then tasks within each seed, so the interval carries the seed-to-seed variance (with
one seed it cannot, and says "single seed").

- :func:`mean_ci`: Student-t interval, for unbounded quantities;
- :func:`bootstrap_ci`: percentile bootstrap of the mean, for bounded quantities (a fraction
  in [0, 1], a power >= 0): every resampled mean lies between the sample's extremes, so the
  interval never leaves the quantity's range;
- :func:`wilson_ci`: Wilson score interval of a fraction of independent units (e.g. tasks);
- :func:`ratio_ci` / :func:`diff_ci`: paired (or unpaired) bootstrap of a ratio or a
  difference of means (the paper's "+47 %" style comparisons);
- below :data:`MIN_N` samples (:data:`MIN_N_BOOT` for the bootstrap) no interval is given at
  all: the Interval has NaN bounds and prints "n = 2, no interval". A bootstrap of two
  samples would only return their min and max, and of one a zero-width interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

MIN_N = 3  # fewest samples for a t or Wilson interval
MIN_N_BOOT = 5  # fewest samples (per level) for a bootstrap interval: below it the
# resampled means take too few distinct values to give a percentile


@dataclass(frozen=True)
class Interval:
    """mean and a two-sided confidence interval [low, high] from n samples.

    low = high = NaN when there is no interval (too few samples); ``method`` names how it
    was computed; ``n_seeds`` counts training seeds behind it (0: not a learned quantity).
    """

    mean: float
    low: float
    high: float
    n: int
    confidence: float = 0.95
    method: str = "t"
    n_seeds: int = 0

    @property
    def half_width(self) -> float:
        return 0.5 * (self.high - self.low)

    @property
    def has_interval(self) -> bool:
        return math.isfinite(self.low) and math.isfinite(self.high)

    def to_dict(self) -> dict[str, float | int | str]:
        d = asdict(self)
        d["half_width"] = self.half_width
        return d

    def fmt(self, digits: int = 3) -> str:
        """``mean [low, high]`` with ``digits`` significant digits, or ``mean (n = 2, no
        interval)``."""
        return fmt_interval(self.to_dict(), digits)


def no_interval_text(n: int) -> str:
    return f"n = {n}, no interval"


def fmt_interval(s: Mapping[str, Any] | None, digits: int = 3, *, unit: str = "") -> str:
    """An interval dict (``Interval.to_dict()``) as text: ``m [lo, hi]`` when it has an
    interval, ``m (n = 2, no interval)`` when n is too small, ``n/a`` when there is no mean."""
    if not s:
        return "n/a"
    m = float(s.get("mean", math.nan))
    if not math.isfinite(m):
        return "n/a"
    lo, hi = float(s.get("low", math.nan)), float(s.get("high", math.nan))
    if math.isfinite(lo) and math.isfinite(hi):
        return f"{m:.{digits}g}{unit} [{lo:.{digits}g}, {hi:.{digits}g}]"
    n = s.get("n")
    return f"{m:.{digits}g}{unit} ({no_interval_text(int(n))})" if isinstance(n, int | float) else f"{m:.{digits}g}{unit}"


def _check(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def _finite(samples: Sequence[float] | np.ndarray, who: str) -> np.ndarray:
    x = np.asarray(samples, dtype=float).ravel()
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{who}: samples contain non-finite values: {x[~np.isfinite(x)][:5]!r}")
    return x


def _none(mean: float, n: int, confidence: float, method: str, n_seeds: int = 0) -> Interval:
    return Interval(mean, math.nan, math.nan, n, confidence, method, n_seeds)


def _prelude(samples: Sequence[float] | np.ndarray, confidence: float, name: str, method: str,
             min_n: int) -> tuple[np.ndarray, Interval | None]:
    """The checked finite samples, and the interval-less result when there are fewer than
    ``min_n`` of them (NaN mean when there are none), else None."""
    _check(confidence)
    x = _finite(samples, name)
    if x.size == 0:
        return x, _none(math.nan, 0, confidence, method)
    if x.size < min_n:
        return x, _none(float(x.mean()), int(x.size), confidence, method)
    return x, None


def mean_ci(samples: Sequence[float] | np.ndarray, confidence: float = 0.95) -> Interval:
    """Sample mean and the Student-t interval mean ± t_{(1+c)/2, n-1} s / sqrt(n).

    Exact coverage for normal samples; no interval below :data:`MIN_N` samples; an empty
    input gives NaN. Non-finite samples are a ``ValueError``.
    """
    x, early = _prelude(samples, confidence, "mean_ci", "t", MIN_N)
    if early is not None:
        return early
    n, m = int(x.size), float(x.mean())
    from scipy.stats import t as student_t

    s = float(x.std(ddof=1))
    half = float(student_t.ppf(0.5 * (1.0 + confidence), n - 1)) * s / math.sqrt(n)
    return Interval(m, m - half, m + half, n, confidence, "t")


def _quantiles(boot: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = 1.0 - confidence
    lo, hi = np.quantile(boot, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lo), float(hi)


def bootstrap_ci(samples: Sequence[float] | np.ndarray, confidence: float = 0.95, *,
                 n_boot: int = 2000, seed: int = 0) -> Interval:
    """Mean with a percentile bootstrap interval (seeded, reproducible).

    Every bootstrap mean is an average of samples, so low >= min(samples) and high <=
    max(samples): a bounded quantity's interval stays in its range. No interval below
    :data:`MIN_N_BOOT` samples.
    """
    x, early = _prelude(samples, confidence, "bootstrap_ci", "bootstrap", MIN_N_BOOT)
    if early is not None:
        return early
    n, m = int(x.size), float(x.mean())
    rng = np.random.default_rng(seed)
    boot = x[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
    lo, hi = _quantiles(boot, confidence)
    return Interval(m, lo, hi, n, confidence, "bootstrap")


def wilson_ci(successes: int, n: int, confidence: float = 0.95) -> Interval:
    """Wilson score interval of the fraction successes / n of independent units:

        (p + z^2 / 2n ± z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)

    always inside [0, 1]. No interval below :data:`MIN_N` units.
    """
    _check(confidence)
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_ci needs 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return _none(math.nan, 0, confidence, "wilson")
    p = successes / n
    if n < MIN_N:
        return _none(p, n, confidence, "wilson")
    from scipy.stats import norm

    z = float(norm.ppf(0.5 * (1.0 + confidence)))
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends: the formula gives
    high = 1.0 if successes == n else min(1.0, centre + half)  # 0 and 1 up to rounding
    return Interval(p, low, high, n, confidence, "wilson")


def hierarchical_ci(groups: Sequence[Sequence[float] | np.ndarray], confidence: float = 0.95, *,
                    n_boot: int = 2000, seed: int = 0) -> Interval:
    """Mean over training seeds of the per-seed task means, with a two-level bootstrap:
    resample the seeds (groups) with replacement, then the tasks within each drawn seed.

    One group: the seed level cannot be resampled, the interval is the task bootstrap
    (``n_seeds`` = 1: tables say "single seed"). With :data:`MIN_N` <= seeds <
    :data:`MIN_N_BOOT` (or a seed with fewer tasks than that) the seed level is too small to
    resample and the interval is the Student-t one over the per-seed means (each of which
    carries its own task noise, so both levels are in it); with 2 seeds there is none.
    ``n`` is the total task count.
    """
    _check(confidence)
    gs = [_finite(g, "hierarchical_ci") for g in groups]
    gs = [g for g in gs if g.size]
    s = len(gs)
    n = int(sum(g.size for g in gs))
    if s == 0:
        return _none(math.nan, 0, confidence, "hierarchical bootstrap")
    m = float(np.mean([g.mean() for g in gs]))
    if s == 1:
        iv = bootstrap_ci(gs[0], confidence, n_boot=n_boot, seed=seed)
        return Interval(m, iv.low, iv.high, n, confidence, "bootstrap (single seed)", 1)
    if s < MIN_N_BOOT or min(g.size for g in gs) < MIN_N_BOOT:
        iv = mean_ci([g.mean() for g in gs], confidence)
        return Interval(m, iv.low, iv.high, n, confidence, "t over seed means", s)
    rng = np.random.default_rng(seed)
    boot = np.empty(n_boot)
    for b in range(n_boot):
        pick = rng.integers(0, s, size=s)
        boot[b] = np.mean([gs[i][rng.integers(0, gs[i].size, size=gs[i].size)].mean() for i in pick])
    lo, hi = _quantiles(boot, confidence)
    return Interval(m, lo, hi, n, confidence, "hierarchical bootstrap", s)


def _two_sample_ci(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, *, ratio: bool,
                   paired: bool, confidence: float, n_boot: int, seed: int, who: str, method: str) -> Interval:
    """mean(a) / mean(b) (``ratio``) or mean(a) - mean(b) with a percentile bootstrap interval:
    paired samples (the i-th of each from the same task) are resampled together, unpaired
    ones independently; seeded, so reproducible. NaN when a side is empty (or, for a ratio,
    mean(b) is 0); no interval below :data:`MIN_N_BOOT` samples on a side."""
    _check(confidence)
    x, y = _finite(a, who), _finite(b, who)
    n = int(min(x.size, y.size))
    if x.size == 0 or y.size == 0 or (ratio and y.mean() == 0.0):
        return _none(math.nan, n, confidence, method)
    if paired and x.size != y.size:
        raise ValueError(f"{who}(paired=True) needs equal sizes, got {x.size} and {y.size}")
    point = float(x.mean() / y.mean()) if ratio else float(x.mean() - y.mean())
    if n < MIN_N_BOOT:
        return _none(point, n, confidence, method)
    rng = np.random.default_rng(seed)
    if paired:
        idx = rng.integers(0, x.size, size=(n_boot, x.size))
        mx, my = x[idx].mean(axis=1), y[idx].mean(axis=1)
    else:
        mx = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
        my = y[rng.integers(0, y.size, size=(n_boot, y.size))].mean(axis=1)
    if ratio:
        with np.errstate(divide="ignore", invalid="ignore"):
            boot = mx / my
        boot = boot[np.isfinite(boot)]  # a resample whose denominator mean is 0
        if boot.size < 2:
            return _none(point, n, confidence, method)
    else:
        boot = mx - my
    lo, hi = _quantiles(boot, confidence)
    return Interval(point, lo, hi, n, confidence, method)


def ratio_ci(numerator: Sequence[float] | np.ndarray, denominator: Sequence[float] | np.ndarray,
             *, paired: bool = True, confidence: float = 0.95, n_boot: int = 2000,
             seed: int = 0) -> Interval:
    """mean(numerator) / mean(denominator) with a (paired) percentile bootstrap interval,
    see :func:`_two_sample_ci`."""
    return _two_sample_ci(numerator, denominator, ratio=True, paired=paired, confidence=confidence,
                          n_boot=n_boot, seed=seed, who="ratio_ci", method="ratio bootstrap")


def diff_ci(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, *, paired: bool = True,
            confidence: float = 0.95, n_boot: int = 2000, seed: int = 0) -> Interval:
    """mean(a) - mean(b) with a (paired) percentile bootstrap interval, see
    :func:`_two_sample_ci`."""
    return _two_sample_ci(a, b, ratio=False, paired=paired, confidence=confidence,
                          n_boot=n_boot, seed=seed, who="diff_ci", method="difference bootstrap")


def percent_change(ratio: Interval) -> Interval:
    """A ratio interval as a percentage change: 100 (r - 1)."""
    return Interval(100.0 * (ratio.mean - 1.0), 100.0 * (ratio.low - 1.0),
                    100.0 * (ratio.high - 1.0), ratio.n, ratio.confidence, ratio.method,
                    ratio.n_seeds)
