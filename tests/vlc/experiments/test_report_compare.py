"""Comparing two reproductions' results.json metric for metric (a cluster run against the
local pool's): what measures the run is left out, every other difference is named."""

import math

from vlc.experiments.report import metric_differences, metrics_of


def test_run_measurements_are_left_out_and_equal_metrics_compare_equal():
    a = {"date": "d1", "wall_s": 12.0, "profiles": {"physical": {"ee": [0.5, math.nan]}}, "runs": {"n": 3}}
    b = {"date": "d2", "wall_s": 99.0, "profiles": {"physical": {"ee": [0.5, math.nan]}}, "runs": {"n": 4}}
    assert metrics_of(a) == {"profiles": {"physical": {"ee": [0.5, math.nan]}}}
    assert metric_differences(a, b) == []  # NaN is NaN here: an undefined metric in both runs


def test_every_difference_is_named_by_its_path():
    a = {"profiles": {"physical": {"ee": [0.5, 0.25], "n": 20, "only_a": 1}}, "latency_ms": 1}
    b = {"profiles": {"physical": {"ee": [0.5, 0.2500001], "n": 20}}, "latency_ms": 2}
    assert metric_differences(a, b) == [
        "profiles.physical.ee[1]: 0.25 != 0.2500001",
        "profiles.physical.only_a: only in the first",
    ]
    assert metric_differences({"x": [1, 2]}, {"x": [1]}) == ["x: 2 entries != 1"]


def test_value_count_counts_every_leaf():
    from vlc.experiments.report import value_count

    assert value_count({"a": [1, 2, {"b": 3}], "c": {"d": None}, "e": "x"}) == 5
