"""`uav-vlc evaluate`: held-out tasks, statistics, CLI errors."""

import json

import numpy as np
import pytest

from companion.cli import main
from vlc.experiments.evaluate import EVAL_STREAM, evaluate, held_out_tasks, params_for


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
    p = params_for("physical", n_slots=5)
    res = evaluate("greedy", p, n_tasks=3, seed=0)
    d = res.to_dict()
    assert d["n_tasks"] == 3 and d["n_slots"] == 5 and len(d["task_seeds"]) == 3
    for k, s in d["summary"].items():
        vals = d["per_task"][k]
        assert s["mean"] == pytest.approx(np.mean(vals))
        assert s["low"] <= s["mean"] <= s["high"]
    # P_tot = P_led + P_cir + P_prop slot by slot, hence also in the means
    assert d["summary"]["p_tot"]["mean"] == pytest.approx(
        d["summary"]["p_tx"]["mean"] + d["summary"]["p_prop"]["mean"])
    assert d["latency_ms"] == {}  # no clock given: no timing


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


def test_reproduce_ray_without_ray_is_a_clear_error(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    try:
        import ray  # noqa: F401
        pytest.skip("ray is installed")
    except ImportError:
        pass
    rc = main(["reproduce", "--preset", "smoke", "--out", str(tmp_path), "--ray", "auto",
               "--profiles", "physical", "--no-progress"])
    assert rc == 2
    assert "pip install 'uav-vlc[ray]'" in capsys.readouterr().err
