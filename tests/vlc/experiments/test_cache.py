"""The result cache: a rerun does no work; a failure is isolated; keys follow content."""

import json
import os
from pathlib import Path

from vlc.experiments.cache import ResultCache, config_hash, run_all

CALLS: list[dict] = []


def _count_in_process(config):
    CALLS.append(config)
    return {"y": config["x"] ** 2}


def _count_by_file(config):
    # Runs in a worker process: count executions with a marker file per call.
    Path(config["dir"], f"ran-{config['x']}-{os.getpid()}-{len(os.listdir(config['dir']))}").touch()
    if config["x"] == 3:
        raise RuntimeError("boom")
    return {"y": config["x"] * 10}


def test_rerun_does_no_work(tmp_path):
    CALLS.clear()
    cache = ResultCache(tmp_path / "cache")
    configs = [{"x": i} for i in range(4)]
    res1, st1 = run_all(configs, _count_in_process, cache, workers=0, progress=False)
    assert [r["y"] for r in res1] == [0, 1, 4, 9]
    assert st1.executed == 4 and st1.cached == 0 and len(CALLS) == 4
    res2, st2 = run_all(configs, _count_in_process, cache, workers=0, progress=False)
    assert res2 == res1
    assert st2.executed == 0 and st2.cached == 4 and len(CALLS) == 4  # no new call
    # one new config: only it runs
    res3, st3 = run_all([*configs, {"x": 5}], _count_in_process, cache, workers=0, progress=False)
    assert st3.executed == 1 and st3.cached == 4 and len(CALLS) == 5 and res3[-1] == {"y": 25}


def test_duplicates_run_once(tmp_path):
    CALLS.clear()
    res, st = run_all([{"x": 2}, {"x": 2}], _count_in_process, ResultCache(tmp_path), workers=0,
                      progress=False)
    assert st.executed == 1 and len(CALLS) == 1 and res == [{"y": 4}, {"y": 4}]


def test_process_pool_caches_and_isolates_failures(tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    cache = ResultCache(tmp_path / "cache")
    configs = [{"x": i, "dir": str(marks)} for i in range(1, 5)]
    res, st = run_all(configs, _count_by_file, cache, workers=2, progress=False)
    assert st.executed == 3 and st.failed == 1 and len(os.listdir(marks)) == 4
    assert res[2] is None and [r["y"] for r in res if r] == [10, 20, 40]
    # rerun: only the failed run is tried again
    _, st2 = run_all(configs, _count_by_file, cache, workers=2, progress=False)
    assert st2.cached == 3 and st2.executed == 0 and st2.failed == 1 and len(os.listdir(marks)) == 5


def test_hash_is_order_independent_and_content_sensitive(tmp_path):
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash({"b": (1, 2), "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})
    cache = ResultCache(tmp_path)
    key = config_hash({"a": 1})
    cache.put(key, {"a": 1}, {"v": 1.5})
    assert cache.get(key) == {"v": 1.5}
    assert json.loads(cache.path(key).read_text())["config"] == {"a": 1}
    cache.path(key).write_text("{not json")
    assert cache.get(key) is None  # a corrupt entry is rerun, not trusted
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_should_stop_skips_the_remaining_runs(tmp_path):
    CALLS.clear()
    cache = ResultCache(tmp_path)
    configs = [{"x": i} for i in range(5)]
    res, st = run_all(configs, _count_in_process, cache, workers=0, progress=False,
                      should_stop=lambda: len(CALLS) >= 2)
    assert st.executed == 2 and st.skipped == 3 and len(CALLS) == 2
    assert res[:2] == [{"y": 0}, {"y": 1}] and res[2:] == [None, None, None]
    # the rerun continues where it stopped
    _, st2 = run_all(configs, _count_in_process, cache, workers=0, progress=False)
    assert st2.cached == 2 and st2.executed == 3
