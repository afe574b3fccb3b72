"""The Ray tier: sweeps on a real local Ray cluster of two nodes that each test starts
(``ray.cluster_utils.Cluster``, Ray's own way to run several nodes on one machine), bound to
loopback only. Not in the default run (it takes minutes and needs the ``ray`` extra):

    pip install 'uav-vlc[ray]'
    python -m pytest -m ray tests/vlc/experiments/test_ray_cluster.py

Without Ray every test here is skipped with that reason; with it, none is.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# Ray otherwise swaps 127.0.0.1 for the machine's network address; set before ray is imported
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
ray = pytest.importorskip("ray", reason="the Ray tier needs the ray extra: pip install 'uav-vlc[ray]'")
torch = pytest.importorskip("torch")

from ray.cluster_utils import Cluster  # noqa: E402

from tests.vlc.experiments.interactive import sigint_state, uav_vlc_argv  # noqa: E402
from vlc.experiments.report import metrics_of  # noqa: E402

pytestmark = [pytest.mark.ray, pytest.mark.timeout(900)]
ROOT = Path(__file__).resolve().parents[3]
# a real training sweep, short: 3 seeds x 3 N, the smoke networks, 1 500 slot-steps each
SWEEP = ["--algo", "sac", "--preset", "smoke", "--leds", "1", "10", "20", "--seed", "1", "2", "3",
         "--steps", "1500", "--eval-every", "750", "--eval-tasks", "4", "--no-progress"]


def _uav_vlc(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *args], cwd=kw.pop("cwd", ROOT), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _listening_addresses(pids: set[int]) -> list[str]:
    """Local addresses of the listening TCP sockets of these processes (``ss``)."""
    out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout
    found = []
    for line in out.splitlines():
        owners = {int(p) for p in re.findall(r"pid=(\d+)", line)}
        if owners & pids:
            found.append(line.split()[3])
    return found


def _cluster_pids() -> set[int]:
    """Every process of the Ray session on this machine (gcs_server, raylets, workers, ...)."""
    out = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
    return {int(line.split(None, 1)[0]) for line in out.splitlines()
            if re.search(r"ray/core/src|gcs_server|raylet|ray::|default_worker|ray/_private", line)}


@pytest.fixture
def cluster():
    """A head and one worker node, one CPU each, on loopback; torn down after the test."""
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    worker = c.add_node(num_cpus=1)
    c.wait_for_nodes()
    try:
        yield c, worker
    finally:
        c.shutdown()


def test_the_cluster_listens_on_loopback_only(cluster):
    addrs = _listening_addresses(_cluster_pids())
    assert addrs, "no listening socket of the Ray session found"
    # 127.0.0.1, ::1, or 127.0.0.1 as an IPv4-mapped IPv6 address (gRPC's listeners)
    bad = [a for a in addrs if not a.startswith(("127.0.0.1:", "[::1]:", "[::ffff:127.0.0.1]:"))]
    assert not bad, bad


def test_training_sweep_survives_a_killed_node_with_the_local_pools_weights(cluster, tmp_path):
    """3 seeds x 3 N on the two-node cluster, the worker node killed (no grace) as soon as
    the first model is written: Ray runs what it held again on the head, the sweep finishes
    with every model, and each has bit-identical weights to the local pool's (training with a
    slot-step budget and one torch thread is deterministic given its seed)."""
    c, worker = cluster
    proc = _uav_vlc("train", *SWEEP, "--out", str(tmp_path / "ray"), "--ray", c.address)
    deadline = time.monotonic() + 600
    while not list((tmp_path / "ray").glob("*.pt")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.5)
    c.remove_node(worker, allow_graceful=False)
    rc, out, err = _finish(proc)
    assert rc == 0, err[-2000:]
    assert "train: 9 runs executed, 0 cached, 0 failed" in out
    rc, out, err = _finish(_uav_vlc("train", *SWEEP, "--out", str(tmp_path / "local"), "--workers", "2"))
    assert rc == 0, err[-2000:]
    names = sorted(p.name for p in (tmp_path / "local").glob("*.pt"))
    assert len(names) == 9 and names == sorted(p.name for p in (tmp_path / "ray").glob("*.pt"))
    for name in names:
        a = torch.load(tmp_path / "ray" / name, weights_only=False)
        b = torch.load(tmp_path / "local" / name, weights_only=False)
        for part in ("actor", "critic"):
            assert a[part].keys() == b[part].keys()
            for k in a[part]:
                assert torch.equal(a[part][k], b[part][k]), (name, part, k)
        assert a["log_alpha"] == b["log_alpha"]


def test_reproduce_on_ray_equals_the_local_pool_and_a_lost_cluster_resumes(cluster, tmp_path):
    """The smoke reproduction (physical profile) on the cluster equals the local pool's
    results.json in every metric. Then the head is killed mid-run of a fresh reproduction:
    one line, exit 1, the finished runs kept; the same command on a new cluster does only the
    rest and gives the same numbers again."""
    import json

    c, _ = cluster
    args = ["reproduce", "--preset", "smoke", "--profiles", "physical", "--no-progress"]
    rc, _, err = _finish(_uav_vlc(*args, "--out", str(tmp_path / "local"), "--workers", "2"))
    assert rc == 0, err[-2000:]
    rc, _, err = _finish(_uav_vlc(*args, "--out", str(tmp_path / "ray"), "--ray", c.address))
    assert rc == 0, err[-2000:]
    local = json.loads((tmp_path / "local" / "results.json").read_text())
    assert metrics_of(json.loads((tmp_path / "ray" / "results.json").read_text())) == metrics_of(local)
    # the head dies mid-run
    proc = _uav_vlc(*args, "--out", str(tmp_path / "lost"), "--ray", c.address)
    cache = tmp_path / "lost" / "cache"
    deadline = time.monotonic() + 300
    while (not cache.is_dir() or len(list(cache.glob("*.json"))) < 5) and time.monotonic() < deadline:
        time.sleep(0.2)
    c.head_node.kill_all_processes(check_alive=False, allow_graceful=False)
    rc, _, err = _finish(proc, timeout=240)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 1 and len(lines) == 1, err[-2000:]
    assert "was lost mid-run" in lines[0] and "rerun the same command to continue" in lines[0]
    kept = len(list(cache.glob("*.json")))
    assert kept >= 5
    c2 = Cluster(initialize_head=True, head_node_args={"num_cpus": 2, "include_dashboard": False})
    try:
        rc, out, err = _finish(_uav_vlc(*args, "--out", str(tmp_path / "lost"), "--ray", c2.address))
    finally:
        c2.shutdown()
    assert rc == 0, err[-2000:]
    m = re.search(r"(\d+) runs executed, (\d+) cached, 0 failed", out)
    assert m and int(m.group(2)) >= kept, out
    assert metrics_of(json.loads((tmp_path / "lost" / "results.json").read_text())) == metrics_of(local)


def _slow_square(config):
    time.sleep(3.0)
    return {"y": config["x"] ** 2}


def test_time_budget_on_ray_keeps_the_running_runs(cluster, tmp_path):
    """The budget is spent when the first result comes back: the run still going on the
    other CPU finishes and is kept (it is not cancelled: nothing fails), no new one starts,
    the rest count as skipped; the local pool does the same."""
    from vlc.experiments.cache import ResultCache, run_all

    c, _ = cluster
    configs = [{"x": i} for i in range(8)]
    for where in ({"ray_address": c.address}, {"workers": 2}):
        got: list[int] = []
        res, st = run_all(configs, _slow_square, ResultCache(tmp_path / next(iter(where))), progress=False,
                          on_result=lambda cfg, r, got=got: got.append(cfg["x"]), should_stop=lambda got=got: bool(got),
                          **where)
        assert st.failed == 0 and st.executed == 2 and st.skipped == 6, (where, st)
        assert sorted(got) == [0, 1] and [r["y"] for r in res[:2]] == [0, 1] and res[2:] == [None] * 6


def test_a_node_with_other_code_is_named_before_anything_runs(tmp_path):
    """A worker node whose Python finds another copy of the package (one file changed): the
    command stops before running anything, in one line naming the node and what differs."""
    import vlc

    copy = tmp_path / "other"
    shutil.copytree(Path(vlc.__file__).parent, copy / "vlc")
    with open(copy / "vlc" / "params.py", "a") as f:
        f.write("\n# another version\n")
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        c.add_node(num_cpus=1, env_vars={"PYTHONPATH": str(copy)})
        c.wait_for_nodes()
        # run from elsewhere: Ray puts the driver's working directory on its workers' path
        rc, out, err = _finish(_uav_vlc("evaluate", "--policy", "greedy", "random", "--tasks", "2", "--slots", "3",
                                        "--no-progress", "--ray", c.address, cwd=tmp_path), timeout=240)
    finally:
        c.shutdown()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, err[-2000:]
    assert "runs code" in lines[0] and "install the same uav-vlc and torch on every node" in lines[0]
    assert "evaluate:" not in out


@pytest.mark.parametrize("address", ["127.0.0.1:1", "ray://127.0.0.1:1", "auto"])
def test_no_cluster_is_one_line_and_exit_2_within_seconds(address, tmp_path):
    """Nothing listens: one line, exit 2, in well under the connection timeout (``auto``
    with no cluster recorded on this machine: RAY_ADDRESS unset, an empty Ray temp dir)."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["RAY_TMPDIR"] = str(tmp_path)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "evaluate", "--policy", "greedy", "random",
                           "--tasks", "2", "--slots", "3", "--no-progress", "--ray", address],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert time.monotonic() - t0 < 60
    assert any(w in lines[0] for w in ("does not answer", "cannot connect", "found no Ray cluster")), lines[0]


def test_ctrl_c_on_ray_keeps_the_finished_runs(cluster, tmp_path):
    """SIGINT mid-sweep: exit 130, one line saying what is kept; the rerun does only the rest."""
    c, _ = cluster
    args = ["train", "--algo", "sac", "--preset", "smoke", "--leds", "1", "10", "--seed", "1", "2", "--steps", "1500",
            "--eval-every", "750", "--eval-tasks", "4", "--no-progress", "--out", str(tmp_path), "--ray", c.address]
    # Ctrl-C as at a terminal, whatever this process inherited (tests/vlc/experiments/interactive.py)
    proc = subprocess.Popen(uav_vlc_argv(*args), cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not list(tmp_path.glob("*.pt")) and time.monotonic() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    rc, _, err = _finish(proc, timeout=120)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 130 and len(lines) == 1 and "interrupted:" in lines[0], (sigint_state(), err[-2000:])
    done = len(list(tmp_path.glob("*.pt")))
    rc, out, err = _finish(_uav_vlc(*args))
    assert rc == 0, err[-2000:]
    assert "cached" in out and len(list(tmp_path.glob("*.pt"))) == 4
    m = re.search(r"(\d+) runs executed, (\d+) cached", out)
    assert m and int(m.group(2)) >= done and int(m.group(1)) + int(m.group(2)) == 4
