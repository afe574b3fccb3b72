"""Confidence intervals: known values derived by hand from the formulas, coverage on known
distributions, ranges that bounded quantities cannot leave, and no interval below the
minimum n."""

import math

import numpy as np
import pytest

from vlc.experiments.stats import (
    MIN_N,
    MIN_N_BOOT,
    bootstrap_ci,
    diff_ci,
    fmt_interval,
    hierarchical_ci,
    mean_ci,
    percent_change,
    ratio_ci,
    wilson_ci,
)

Z95 = 1.959963984540054  # Phi^-1(0.975)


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
        h = Z95 * s / math.sqrt(x.size)
        return type("I", (), {"low": m - h, "high": m + h})()

    cov_z = _coverage(n=5, reps=4000, seed=1, interval=z_interval)
    assert abs(cov_z - 0.878) < 0.02


def test_mean_ci_known_values():
    # x = 1..5: mean 3, s = sqrt(2.5), t_{0.975, 4} = 2.776445 (table value)
    iv = mean_ci([1, 2, 3, 4, 5])
    assert iv.mean == pytest.approx(3.0)
    assert iv.half_width == pytest.approx(2.776445 * math.sqrt(2.5) / math.sqrt(5), rel=1e-5)
    assert iv.n == 5


def test_no_interval_below_minimum_n():
    assert math.isnan(mean_ci([]).mean)
    for n in range(1, MIN_N):
        iv = mean_ci([2.0, 4.0][:n])
        assert not iv.has_interval and math.isnan(iv.low) and math.isnan(iv.high)
    two = mean_ci([2.0, 4.0])
    assert two.mean == 3.0
    assert fmt_interval(two.to_dict()) == "3 (n = 2, no interval)"
    # the paired bootstrap used to give a zero-width interval at n = 1 and min/max at n = 2
    for n in range(1, MIN_N_BOOT):
        r = ratio_ci([2.0 + i for i in range(n)], [1.0] * n)
        assert r.mean == pytest.approx(sum(2.0 + i for i in range(n)) / n)
        assert not r.has_interval
        assert f"n = {n}, no interval" in fmt_interval(percent_change(r).to_dict())
        assert not bootstrap_ci([0.5] * n).has_interval
        assert not diff_ci([1.0] * n, [0.0] * n).has_interval
    with pytest.raises(ValueError, match="non-finite"):
        mean_ci([1.0, float("nan")])
    with pytest.raises(ValueError, match="confidence"):
        mean_ci([1.0, 2.0], confidence=1.5)


def test_wilson_interval_of_8_of_10_from_the_formula():
    # p = 0.8, n = 10, z^2 = 3.841459: denominator 1 + z^2/n = 1.3841459,
    # centre (0.8 + 0.1920729) / 1.3841459 = 0.716741,
    # half z sqrt(0.016 + 0.0096037) / 1.3841459 = 0.226578  ->  [0.49016, 0.94332]
    # (the Wilson interval for 8/10 tabulated by Newcombe, Stat. Med. 17 (1998) 857: 0.490-0.943).
    iv = wilson_ci(8, 10)
    assert iv.mean == pytest.approx(0.8)
    assert iv.low == pytest.approx(0.49016, abs=1e-5)
    assert iv.high == pytest.approx(0.94332, abs=1e-5)
    # 0 of 10: low 0, high z^2/n / (1 + z^2/n) = 0.384146 / 1.384146 = 0.277533
    zero = wilson_ci(0, 10)
    assert zero.low == 0.0 and zero.high == pytest.approx(0.277533, abs=2e-6)
    with pytest.raises(ValueError, match="successes"):
        wilson_ci(11, 10)


def test_wilson_interval_never_leaves_unit_range_and_contains_p():
    for n in range(MIN_N, 60):
        for k in range(n + 1):
            iv = wilson_ci(k, n)
            assert 0.0 <= iv.low <= k / n <= iv.high <= 1.0, (k, n, iv)


def test_wilson_mean_coverage_is_nominal():
    # Exact coverage at p: the Binomial(40, p) probability of the k whose interval contains
    # p. It oscillates in p, but its average over p is close to the nominal 0.95 (Brown, Cai
    # and DasGupta, Stat. Sci. 16 (2001) 101, Sec. 4.1).
    from scipy.stats import binom

    n = 40
    ivs = [wilson_ci(k, n) for k in range(n + 1)]
    covs = [sum(binom.pmf(k, n, p) for k in range(n + 1) if ivs[k].low <= p <= ivs[k].high)
            for p in np.linspace(0.1, 0.9, 81)]
    assert abs(float(np.mean(covs)) - 0.95) < 0.01


def test_bootstrap_of_a_bounded_quantity_stays_in_range():
    # A fraction near 0 (where a t interval goes negative: here mean 0.02, s 0.063, n = 10,
    # t half-width 0.045 -> low -0.025) keeps a bootstrap interval inside [min, max] of the data.
    x = np.array([0.0] * 9 + [0.2])
    t = mean_ci(x)
    assert t.low < 0.0
    b = bootstrap_ci(x)
    assert 0.0 <= b.low <= b.mean <= b.high <= 0.2
    rng = np.random.default_rng(3)
    for _ in range(50):
        y = rng.uniform(0, 1, size=rng.integers(MIN_N_BOOT, 30)) ** 4
        iv = bootstrap_ci(y, seed=int(rng.integers(1000)))
        assert y.min() <= iv.low <= iv.mean <= iv.high <= y.max()


def test_bootstrap_covers_normal_mean():
    # The percentile bootstrap of the mean at n = 30 covers close to 95 % (it is a bit
    # short at small n: 0.93-0.95 for normal data); 400 reps -> Binomial sd 0.011.
    cov = _coverage(n=30, reps=400, seed=5, interval=lambda x: bootstrap_ci(x, n_boot=500))
    assert 0.90 <= cov <= 0.98


def test_hierarchical_interval_carries_seed_variance():
    # Five seeds whose tasks agree perfectly but whose seed means differ (0, 1, 2, 3, 4):
    # a pooled task bootstrap of 50 tasks would be narrow; resampling seeds first gives the
    # bootstrap of the five seed means, whose spread (sd sqrt(2.5) / sqrt(5) = 0.71) is large.
    groups = [[float(s)] * 10 for s in range(5)]
    h = hierarchical_ci(groups)
    assert h.mean == pytest.approx(2.0) and h.n_seeds == 5 and h.n == 50
    assert h.high - h.low > 2.0  # the 95 % range of a mean of 5 draws from {0..4}
    pooled = bootstrap_ci(np.concatenate(groups))
    assert h.high - h.low > 1.5 * (pooled.high - pooled.low)
    # one seed: the task bootstrap, labelled single seed
    one = hierarchical_ci([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    assert one.n_seeds == 1 and "single seed" in one.method and one.has_interval
    # three seeds: Student-t over the seed means 1, 2, 3: half-width t_{.975,2} * 1 / sqrt(3)
    three = hierarchical_ci([[1.0] * 4, [2.0] * 4, [3.0] * 4])
    assert three.half_width == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)
    # two seeds: no interval
    assert not hierarchical_ci([[1.0] * 6, [2.0] * 6]).has_interval


def test_three_seeds_that_disagree_keep_a_fraction_inside_its_range():
    # Seed means 0, 0, 0.39 of a fraction (two seeds that never serve a slot, one that does):
    # mean 0.13, sd 0.2252, t_{.975,2} = 4.302653, half-width 4.302653 * 0.2252 / sqrt(3)
    # = 0.5594, so the t interval is [-0.429, 0.689]: below 0, where no fraction can be. Cut
    # to [0, 1] it keeps its upper end and still covers every mean the t interval covers.
    from vlc.experiments.tables import within_range

    groups = [[0.0] * 20, [0.0] * 20, [0.39] * 20]
    free = hierarchical_ci(groups).to_dict()
    assert free["low"] == pytest.approx(0.13 - 4.302653 * np.std([0, 0, 0.39], ddof=1) / math.sqrt(3), rel=1e-5)
    assert free["low"] < 0
    cut = within_range(free, "feasible")
    assert (cut["mean"], cut["high"]) == (free["mean"], free["high"]) and cut["low"] == 0.0
    assert cut["half_width"] == pytest.approx(0.5 * free["high"])
    assert "cut to the quantity's range" in cut["method"]
    # one that stays inside is left alone, and so is a quantity without an interval
    inside = hierarchical_ci([[0.4] * 5, [0.5] * 5, [0.6] * 5]).to_dict()
    assert within_range(inside, "feasible") == inside
    none = hierarchical_ci([[0.0] * 5, [0.1] * 5]).to_dict()
    assert within_range(none, "feasible") == none


def test_merged_seeds_of_every_table_metric_stay_in_range():
    from vlc.experiments.tables import merge_seeds, metric_range

    per = [{"feasible": [0.0] * 5, "qos": [0.0] * 5, "ee": [0.0] * 5, "p_tot": [160.0] * 5},
           {"feasible": [0.0] * 5, "qos": [0.1] * 5, "ee": [0.0] * 5, "p_tot": [161.0] * 5},
           {"feasible": [0.4] * 5, "qos": [0.9] * 5, "ee": [0.02] * 5, "p_tot": [180.0] * 5}]
    runs = [{"task_seeds": [1, 2, 3, 4, 5], "per_task": p, "summary": {}} for p in per]
    merged = merge_seeds("ppo", runs)
    for k, v in merged["summary"].items():
        lo, hi = metric_range(k)
        assert lo <= v["low"] <= v["mean"] <= v["high"] <= hi, (k, v)
    assert metric_range("feasible") == (0.0, 1.0) and metric_range("p_tot") == (0.0, math.inf)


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


def test_ratio_and_difference_points():
    iv = ratio_ci([2.0, 4.0, 6.0, 8.0, 10.0], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert iv.mean == pytest.approx(2.0)
    # a_i = 2 b_i exactly: every paired resample has ratio 2
    assert iv.low == pytest.approx(2.0) and iv.high == pytest.approx(2.0)
    pc = percent_change(iv)
    assert pc.mean == pytest.approx(100.0)
    d = diff_ci([3.0, 4.0, 5.0, 6.0, 7.0], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert d.mean == pytest.approx(2.0) and d.low == pytest.approx(2.0) and d.high == pytest.approx(2.0)
    with pytest.raises(ValueError, match="equal sizes"):
        ratio_ci([1.0, 2.0], [1.0])
