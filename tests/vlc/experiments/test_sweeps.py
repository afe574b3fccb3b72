"""Sweeps as an unlucky operator meets them, without a cluster: what --ray accepts, a missing
Ray extra, files returned by runs, a full disk, failed runs, Ctrl-C (the Ray tier is
test_ray_cluster.py)."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.cli import main
from tests.vlc.experiments.interactive import sigint_state, uav_vlc_argv
from vlc.experiments.cache import ResultCache, SweepError, run_all
from vlc.experiments.cluster import ClusterError, parse_address

ROOT = Path(__file__).resolve().parents[3]


def test_a_sweep_run_gets_every_training_option():
    """Each ``uav-vlc train`` option reaches the runs of a sweep (TRAIN_KEYS), but those that
    make the sweep (--leds, --seed, --workers, --ray) and those of the per-run files and
    console. An option added to the parser and not here would be missing in every sweep run
    (an AttributeError in the worker) or, worse, silently at its default."""
    import argparse

    from vlc.alloc.train import add_arguments
    from vlc.experiments.sweeps import TRAIN_KEYS

    p = argparse.ArgumentParser()
    add_arguments(p)
    options = {a.dest for a in p._actions if a.dest != "help"}
    per_sweep = {"leds", "seed", "workers", "ray"}
    per_run = {"out", "checkpoint", "checkpoint_every", "resume", "logdir", "no_tensorboard", "threads", "no_progress"}
    assert options - per_sweep - per_run == set(TRAIN_KEYS)


@pytest.mark.parametrize("text,expected", [
    ("auto", ("auto", None, None)),
    ("127.0.0.1:6379", ("127.0.0.1:6379", "127.0.0.1", 6379)),
    ("ray://head.example:10001", ("ray://head.example:10001", "head.example", 10001)),
    ("[::1]:6379", ("[::1]:6379", "::1", 6379)),
])
def test_ray_addresses_accepted(text, expected):
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["", "foo", "127.0.0.1", "127.0.0.1:notaport", "127.0.0.1:0", "127.0.0.1:70000",
                                  "http://x:1", "ray://", "local", "a b:1"])
def test_bad_ray_values_are_one_line_naming_the_value(text, tmp_path, capsys):
    with pytest.raises(ClusterError) as exc:
        parse_address(text)
    assert repr(text) in str(exc.value) and exc.value.exit_code == 2
    rc = main(["reproduce", "--preset", "smoke", "--out", str(tmp_path), "--ray", text, "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and repr(text) in err


def test_ray_without_ray_installed_is_one_line(tmp_path, capsys, monkeypatch):
    """Whether or not ray is installed here: the command behaves as without it."""
    monkeypatch.setitem(sys.modules, "ray", None)
    rc = main(["evaluate", "--policy", "greedy", "random", "--tasks", "2", "--slots", "3", "--no-progress",
               "--ray", "127.0.0.1:6379"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip() == "uav-vlc evaluate: --ray needs Ray, an optional extra: pip install 'uav-vlc[ray]'"


def _with_file(config):
    return {"y": config["x"], "artefacts": {f"m{config['x']}.bin": bytes([config["x"]]) * 10}}


def test_files_a_run_returns_are_written_by_the_command_and_rerun_when_gone(tmp_path):
    cache = ResultCache(tmp_path / "cache")
    configs = [{"x": i} for i in range(3)]
    res, st = run_all(configs, _with_file, cache, workers=0, progress=False, artefact_dir=tmp_path / "models")
    assert st.executed == 3 and (tmp_path / "models" / "m2.bin").read_bytes() == b"\x02" * 10
    assert "artefacts" not in res[0] and set(res[0]["files"]) == {"m0.bin"}
    (tmp_path / "models" / "m1.bin").unlink()  # gone: that run again, the others from the cache
    (tmp_path / "models" / "m2.bin").write_bytes(b"changed")  # changed: again too
    _, st2 = run_all(configs, _with_file, cache, workers=0, progress=False, artefact_dir=tmp_path / "models")
    assert st2.cached == 1 and st2.executed == 2 and (tmp_path / "models" / "m2.bin").read_bytes() == b"\x02" * 10


class _FullAfter(ResultCache):
    """A cache on a disk that fills after ``n`` results (ENOSPC from the write)."""

    def __init__(self, directory, n):
        super().__init__(directory)
        self.n = n

    def put(self, key, config, result):
        if self.n <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.n -= 1
        super().put(key, config, result)


def _square(config):
    return {"y": config["x"] ** 2}


def test_a_full_disk_ends_the_sweep_in_one_line_with_the_written_results_kept(tmp_path):
    cache = _FullAfter(tmp_path / "cache", 2)
    with pytest.raises(SweepError) as exc:
        run_all([{"x": i} for i in range(5)], _square, cache, workers=0, progress=False)
    assert exc.value.exit_code == 1 and "No space left on device" in str(exc.value)
    assert "2 runs finished before are kept" in str(exc.value) and exc.value.stats.executed == 2
    assert len(list((tmp_path / "cache").glob("*.json"))) == 2
    assert not list((tmp_path / "cache").glob(".tmp-*"))
    # room again: the rerun does only the three others
    _, st = run_all([{"x": i} for i in range(5)], _square, ResultCache(tmp_path / "cache"), workers=0,
                    progress=False)
    assert st.cached == 2 and st.executed == 3


def test_failed_runs_make_the_sweep_exit_1_and_say_how_many(tmp_path, capsys):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a policy")
    rc = main(["evaluate", "--policy", "greedy", str(broken), "--tasks", "2", "--slots", "3", "--no-progress",
               "--workers", "0", "--out", str(tmp_path / "out"), "--json"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "evaluate: 1 runs executed, 0 cached, 1 failed" in cap.err
    assert len(json.loads(cap.out)) == 1  # greedy's result still reported


@pytest.mark.slow
def test_ctrl_c_mid_sweep_keeps_the_finished_runs_and_the_rerun_continues(tmp_path):
    """SIGINT to a local-pool training sweep after its first model is written: exit 130, one
    line, the worker processes gone; the same command then trains only the runs not finished.
    Three seeds on one worker: once the first model is written two runs remain (about 4 s each
    in a warm worker), so the signal lands mid-sweep however late this process sees the file;
    a failure says when it was seen and sent."""
    # Ctrl-C as at a terminal, whatever this process inherited (tests/vlc/experiments/interactive.py)
    args = [*uav_vlc_argv("train"), "--algo", "sac", "--preset", "smoke", "--leds", "1",
            "--seed", "1", "2", "3", "--steps", "700", "--eval-every", "700", "--eval-tasks", "2", "--no-progress",
            "--workers", "1", "--out", str(tmp_path)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.monotonic()
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = t0 + 240
    while not list(tmp_path.glob("*.pt")) and time.monotonic() < deadline:
        time.sleep(0.1)
    seen = sorted(p.name for p in tmp_path.glob("*.pt"))
    t_sent = time.monotonic() - t0
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    said = f"models seen {seen}, signal sent at {t_sent:.1f} s, exit {proc.returncode}; {sigint_state()}; " \
           f"stdout {out!r}; stderr {err!r}"
    assert proc.returncode == 130 and len(lines) == 1 and lines[0].startswith("uav-vlc train: interrupted:"), said
    kept = len(list(tmp_path.glob("*.pt")))
    assert 1 <= kept <= 2, said  # seed 1 written, at least seed 3 cut off (one worker: one run at a time)
    again = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    m = re.search(r"(\d+) runs executed, (\d+) cached, 0 failed", again.stdout)
    assert m and int(m.group(2)) == kept and int(m.group(1)) == 3 - kept
