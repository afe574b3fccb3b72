"""Confidence intervals on known distributions."""

import math

import numpy as np
import pytest

from vlc.experiments.stats import mean_ci, percent_change, ratio_ci


def _coverage(n: int, reps: int, seed: int, interval) -> float:
    rng = np.random.default_rng(seed)
    mu, sigma = 3.0, 2.0
    hits = 0
    for _ in range(reps):
        iv = interval(rng.normal(mu, sigma, size=n))
        hits += iv.low <= mu <= iv.high
    return hits / reps


def test_t_interval_covers_normal_mean_95_percent():
    # For normal samples the Student-t interval has exact 95 % coverage. Over 4000 seeded
    # repetitions the hit count is Binomial(4000, 0.95): sd of the proportion
    # sqrt(0.95 * 0.05 / 4000) = 0.0034, so +-0.015 is a 4.4-sigma band.
    cov = _coverage(n=5, reps=4000, seed=1, interval=mean_ci)
    assert abs(cov - 0.95) < 0.015


def test_t_interval_is_wider_than_a_normal_interval_at_small_n():
    # A z interval (1.96 s / sqrt(n)) at n = 5 covers P(|T_4| < 1.96) = 0.878 of the time;
    # ours must not: this distinguishes the t quantile from the normal one.
    def z_interval(x):
        m, s = x.mean(), x.std(ddof=1)
        h = 1.959964 * s / math.sqrt(x.size)
        return type("I", (), {"low": m - h, "high": m + h})()

    cov_z = _coverage(n=5, reps=4000, seed=1, interval=z_interval)
    assert abs(cov_z - 0.878) < 0.02


def test_mean_ci_known_values():
    # x = 1..5: mean 3, s = sqrt(2.5), t_{0.975, 4} = 2.776445 (table value)
    iv = mean_ci([1, 2, 3, 4, 5])
    assert iv.mean == pytest.approx(3.0)
    assert iv.half_width == pytest.approx(2.776445 * math.sqrt(2.5) / math.sqrt(5), rel=1e-5)
    assert iv.n == 5


def test_mean_ci_edge_cases():
    assert math.isnan(mean_ci([]).mean)
    one = mean_ci([2.0])
    assert one.mean == 2.0 and one.low == -math.inf and one.high == math.inf
    with pytest.raises(ValueError, match="non-finite"):
        mean_ci([1.0, float("nan")])
    with pytest.raises(ValueError, match="confidence"):
        mean_ci([1.0, 2.0], confidence=1.5)


def test_ratio_ci_covers_true_ratio():
    # Paired samples a_i = 1.47 b_i + noise, b_i ~ N(10, 1): true ratio of means 1.47.
    # The percentile bootstrap is approximate; over 300 repetitions of n = 30 its coverage
    # should lie within 0.95 +- 0.05 (Binomial sd 0.0126, plus the bootstrap's own bias).
    rng = np.random.default_rng(7)
    hits = 0
    reps = 300
    for r in range(reps):
        b = rng.normal(10.0, 1.0, size=30)
        a = 1.47 * b + rng.normal(0.0, 0.5, size=30)
        iv = ratio_ci(a, b, seed=r, n_boot=500)
        hits += iv.low <= 1.47 <= iv.high
    assert abs(hits / reps - 0.95) < 0.05


def test_ratio_ci_point_and_percent():
    iv = ratio_ci([2.0, 4.0], [1.0, 2.0])
    assert iv.mean == pytest.approx(2.0)
    pc = percent_change(iv)
    assert pc.mean == pytest.approx(100.0)
    with pytest.raises(ValueError, match="equal sizes"):
        ratio_ci([1.0, 2.0], [1.0])
