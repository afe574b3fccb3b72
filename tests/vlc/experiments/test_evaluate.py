"""`uav-vlc evaluate`: held-out tasks, statistics, CLI errors."""

import json
import re

import numpy as np
import pytest

from companion.cli import main
from vlc.experiments.evaluate import EVAL_STREAM, evaluate, format_table, held_out_tasks, params_for
from vlc.experiments.stats import MIN_N_BOOT


def test_held_out_tasks_are_reproducible_and_differ_from_the_training_stream():
    p = params_for("physical")
    a = held_out_tasks(p, 4, seed=1)
    b = held_out_tasks(p, 4, seed=1)
    assert [t.seed for t in a] == [t.seed for t in b]
    assert [t.seed for t in held_out_tasks(p, 4, seed=2)] != [t.seed for t in a]
    # a training run drawing from default_rng(1) (BatchedUavVlcEnv's task stream) gets other tasks
    train = np.random.default_rng(1)
    assert {int(train.integers(0, 2**62)) for _ in range(100)}.isdisjoint({t.seed for t in a})
    assert EVAL_STREAM != 0


def test_evaluate_greedy_summary_is_consistent_with_per_task_values():
    p = params_for("physical", n_slots=4)
    res = evaluate("greedy", p, n_tasks=MIN_N_BOOT, seed=0)
    d = res.to_dict()
    assert d["n_tasks"] == MIN_N_BOOT and d["n_slots"] == 4 and len(d["task_seeds"]) == MIN_N_BOOT
    for k, vals in d["per_task"].items():
        s = d["summary"][k]
        assert s["mean"] == pytest.approx(np.mean(vals))
        # a percentile-bootstrap interval of a mean lies within the samples' range, so a
        # fraction's interval stays in [0, 1] and a distance's above 0
        assert min(vals) - 1e-12 <= s["low"] <= s["mean"] <= s["high"] <= max(vals) + 1e-12, k
    # every mission returns home (the env's projection): Wilson interval of 5/5 is
    # [1 / (1 + z^2/5), 1] = [0.5655, 1]
    home = d["summary"]["at_home"]
    assert home["mean"] == 1.0 and home["high"] == 1.0
    assert home["low"] == pytest.approx(1.0 / (1.0 + 1.959964**2 / 5), abs=1e-5)
    # P_tot = P_led + P_cir + P_prop slot by slot, hence also in the means
    assert d["summary"]["p_tot"]["mean"] == pytest.approx(
        d["summary"]["p_tx"]["mean"] + d["summary"]["p_prop"]["mean"])
    assert d["latency_ms"] == {}  # no clock given: no timing


def test_table_rows_are_aligned_and_small_n_has_no_interval():
    p = params_for("physical", n_slots=3)
    d = evaluate("greedy", p, n_tasks=2, seed=0).to_dict()
    text = format_table(d)
    assert "loaded" not in text and "shared" not in text
    rows = [ln for ln in text.splitlines() if ln.endswith("(n = 2, no interval)")]
    assert len(rows) == len(d["summary"])  # every metric, none with an interval at n = 2
    # the mean column ends at the same place in every row (fixed-point, same width)
    ends = {ln.index("   (n = 2") for ln in rows}
    assert len(ends) == 1
    assert not any(re.search(r"\d[eE][+-]\d", ln) for ln in rows)  # no exponent notation


def test_same_seed_same_numbers_for_random():
    p = params_for("physical", n_slots=4)
    a = evaluate("random", p, 2, seed=3).per_task
    b = evaluate("random", p, 2, seed=3).per_task
    assert a == b


def test_cli_json_and_errors(capsys):
    assert main(["evaluate", "--policy", "greedy", "--tasks", "2", "--slots", "3", "--json",
                 "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["policy"] == "greedy" and out["latency_ms"]["n"] == 2 * 3
    assert main(["evaluate", "--policy", "nonsense", "--tasks", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy 'nonsense'" in err and len(err.strip().splitlines()) == 1
    assert main(["evaluate", "--policy", "greedy", "--leds", "0", "--no-progress"]) == 2
    assert "n_leds" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "greedy", "--tasks", "0", "--no-progress"]) == 2
    capsys.readouterr()
    assert main(["evaluate", "--policy", "/nonexistent/x.zip", "--no-progress"]) == 2
    assert "no PPO model at /nonexistent/x.zip" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "/nonexistent/x.pt", "--no-progress"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_reproduce_ray_without_ray_is_a_clear_error(tmp_path, capsys, monkeypatch):
    """Ray hidden from the import system (installed here or not): one line, exit 2."""
    import sys

    pytest.importorskip("stable_baselines3")
    monkeypatch.setitem(sys.modules, "ray", None)
    rc = main(["reproduce", "--preset", "smoke", "--out", str(tmp_path), "--ray", "auto",
               "--profiles", "physical", "--no-progress"])
    assert rc == 2
    assert "pip install 'uav-vlc[ray]'" in capsys.readouterr().err


def test_cli_field_profile_orbit_and_adapt_errors(capsys):
    assert main(["evaluate", "--policy", "orbit", "--profile", "field", "--tasks", "2", "--json",
                 "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["profile"] == "field" and out["n_tasks"] == 2 and 0.0 <= out["summary"]["feasible"]["mean"] <= 1.0
    # --adapt needs something that adapts: a clear one-line error, no traceback
    assert main(["evaluate", "--policy", "greedy", "--profile", "field", "--tasks", "1", "--adapt", "1",
                 "--no-progress"]) == 2
    assert "--adapt needs a learned policy or orbit-fit, got 'greedy'" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "orbit-fit", "--profile", "field", "--tasks", "1", "--no-progress"]) == 2
    assert "use it with --adapt K" in capsys.readouterr().err
