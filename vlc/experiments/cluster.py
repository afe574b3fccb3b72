"""The runs of a sweep on a Ray cluster (``--ray ADDRESS``; docs/cluster.md).

The Ray driver runs in a child process of the command (:func:`_driver_main`), which talks to
it over a pipe. Ray ends its driver process by itself when the cluster's head goes away
(after about a minute of retrying, with no word to the program), and its connection
attempts to an address where no cluster answers can retry for minutes; with the driver in a
child, the command keeps control: it bounds the connection time, watches a heartbeat, and
when the cluster is missing or lost it says so in one line, with every finished run already
written. What each run needs travels through Ray and nowhere else:

- inputs (model files): the command reads their bytes, the driver puts them into Ray's
  object store once each, and the task writes them to a scratch directory of the node that
  runs it (:func:`_task`), so no node needs the driver's files or a shared file system;
- outputs: a run returns its files as bytes in its result (``"artefacts"``, e.g. a trained
  model), and the command writes them (:func:`vlc.experiments.cache.run_all`).

Every node must run the same code: a check task on every node at the start compares the
package version, a digest of its Python files, and the torch and Python versions with the
command's (:func:`fingerprint`), and each run checks again where it lands (a node that
joins later). Node failures are retried by Ray (``MAX_RETRIES``); an exception of the run
itself is not (it is the run's result: counted as failed). At most one run per CPU of the
cluster is submitted at a time, so a time budget or Ctrl-C never strands queued work: when
the budget is spent, runs already going finish and are kept, and no new one starts.
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing as mp
import os
import re
import socket
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

CONNECT_TIMEOUT_S = 60.0  # connection and the version check of every node
PROBE_TIMEOUT_S = 5.0  # TCP connect to host:port before Ray is asked
HEARTBEAT_S = 2.0  # the driver reports the cluster's nodes this often
HEARTBEAT_TIMEOUT_S = 30.0  # no report for this long: the cluster is lost
MAX_RETRIES = 3  # a run whose node died is tried again on another node this often
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class ClusterError(RuntimeError):
    """The cluster cannot be used: a one-line reason; ``exit_code`` 2 for a bad request or a
    missing cluster, 1 for a cluster lost mid-run."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def parse_address(text: str) -> tuple[str, str | None, int | None]:
    """``(address for ray.init, host, port)`` of a ``--ray`` value: ``auto`` (the cluster
    this machine belongs to, RAY_ADDRESS or the last ``ray start``), ``HOST:PORT`` (the
    head's GCS port, 6379 by default) or ``ray://HOST:PORT`` (Ray Client, 10001 by default).
    Anything else is a :class:`ClusterError` naming the value."""
    s = str(text).strip()
    if s == "auto":
        return s, None, None
    m = re.fullmatch(r"(ray://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9._-]+):(\d{1,5})", s)
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise ClusterError(f"--ray {text!r} is not a cluster address: give auto, HOST:PORT (the head's port, "
                           "e.g. 127.0.0.1:6379) or ray://HOST:PORT (Ray Client, e.g. ray://10.0.0.1:10001)")
    return s, m.group(2).strip("[]"), int(m.group(3))


def fingerprint() -> dict[str, str]:
    """What must agree between the command and every node: the package version, a digest
    of the package's Python files (``vlc``), torch's and Python's versions."""
    import importlib.metadata
    import platform

    import torch

    try:
        version = importlib.metadata.version("uav-vlc")
    except importlib.metadata.PackageNotFoundError:
        version = "not installed"
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        if "__pycache__" not in f.parts:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return {"uav-vlc": version, "code": h.hexdigest()[:16], "torch": str(torch.__version__),
            "python": platform.python_version()}


def _mismatch(mine: dict[str, str], theirs: dict[str, str]) -> str:
    return ", ".join(f"{k} {theirs.get(k)} (here {v})" for k, v in mine.items() if theirs.get(k) != v)


def _materialise(files: list[tuple[str, str]], blobs: tuple[bytes, ...]) -> dict[str, str]:
    """Write the shipped input files of one run into one scratch directory of this node
    (named by their digests, so files that belong together, a model and the metadata
    beside it, stay together); returns the map from the command's path to the local one."""
    out: dict[str, str] = {}
    d = Path(tempfile.gettempdir()) / "uav-vlc-inputs" / hashlib.sha256(
        "".join(f"{Path(p).name}:{dg};" for p, dg in files).encode()).hexdigest()[:20]
    d.mkdir(parents=True, exist_ok=True)
    for (path, _digest), blob in zip(files, blobs, strict=True):
        local = d / Path(path).name
        if not local.is_file() or local.stat().st_size != len(blob):
            tmp = d / f".{local.name}.{os.getpid()}.tmp"
            tmp.write_bytes(blob)
            tmp.replace(local)
        out[path] = str(local)
    return out


def _replace_paths(obj: Any, paths: dict[str, str]) -> Any:
    if isinstance(obj, str):
        return paths.get(obj, obj)
    if isinstance(obj, dict):
        return {k: _replace_paths(v, paths) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_replace_paths(v, paths) for v in obj)
    return obj


def _task(fn: Callable[[dict[str, Any]], dict[str, Any]], config: dict[str, Any], expected: dict[str, str],
          files: list[tuple[str, str]], *blobs: bytes) -> dict[str, Any]:
    """One run on a Ray worker: the node's code checked, the inputs written locally (each
    path in the configuration replaced by the local copy), then ``fn(config)``."""
    mine = fingerprint()
    if mine != expected:
        node = socket.gethostname()
        raise RuntimeError(f"node {node} runs other code than the command: {_mismatch(expected, mine)}; "
                           "install the same uav-vlc and torch on every node (docs/cluster.md)")
    local = _materialise(files, blobs) if files else {}
    return fn(_replace_paths(config, local) if local else config)


def _node_check() -> dict[str, str]:
    return {**fingerprint(), "host": socket.gethostname()}


def _reason(exc: BaseException) -> str:
    """One line for a failed run: the run's own exception when Ray wraps one."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        exc = cause
    first = (str(exc).strip().splitlines() or [""])[0]
    return f"{type(exc).__name__}: {first[:300]}"


# ----------------------------------------------------------------------------- the driver (child)
def _driver_main(conn: Any, address: str, host: str | None, expected: dict[str, str], log_path: str) -> None:
    """The Ray driver, in its own process: connect, check every node, then run what the
    command submits and send back results and heartbeats until told to stop."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the command's to handle
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)  # Ray's own messages go to the log, not through the command's output
    lock = threading.Lock()

    def send(*msg: Any) -> None:
        with lock:
            conn.send(msg)

    if host in LOOPBACK:
        # a cluster on this machine's loopback: without this Ray swaps 127.0.0.1 for the
        # machine's network address and misses a head bound to loopback
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    try:
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    except ImportError:
        send("error", "--ray needs Ray, an optional extra: pip install 'uav-vlc[ray]'")
        return
    try:
        import logging

        ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
    except BaseException as exc:  # ConnectionError, TimeoutError, SystemExit, ...: whatever Ray raises
        send("error", f"cannot connect to the Ray cluster at {address}: {_reason(exc)}")
        return
    try:
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        check = ray.remote(num_cpus=0)(_node_check)
        refs = [check.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote()
                for n in nodes]
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=CONNECT_TIMEOUT_S)
        bad = []
        for n, ref in zip(nodes, refs, strict=True):
            if ref not in ready:
                bad.append(f"node {n.get('NodeManagerAddress')} did not answer the version check")
                continue
            theirs = ray.get(ref)
            diff = _mismatch(expected, theirs)
            if diff:
                bad.append(f"node {theirs.get('host')} ({n.get('NodeManagerAddress')}) runs {diff}")
        if bad:
            send("error", "; ".join(bad) + ": install the same uav-vlc and torch on every node (docs/cluster.md)")
            return
        cpus = int(ray.cluster_resources().get("CPU", 0))
        send("connected", {"nodes": len(nodes), "cpus": cpus})
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_task)
        stop = threading.Event()

        def heartbeat() -> None:
            while not stop.wait(HEARTBEAT_S):
                alive = [n for n in ray.nodes() if n.get("Alive")]  # blocks while the head is gone
                cpu = sum(int(n.get("Resources", {}).get("CPU", 0)) for n in alive)
                send("heartbeat", {"nodes": len(alive), "cpus": cpu})

        threading.Thread(target=heartbeat, daemon=True).start()
        blobs: dict[str, Any] = {}
        inflight: dict[Any, Any] = {}
        while True:
            while conn.poll(0 if inflight else 0.2):
                msg = conn.recv()
                if msg[0] == "file":
                    blobs[msg[1]] = ray.put(msg[2])
                elif msg[0] == "submit":
                    _, key, fn, config, files = msg
                    ref = remote.remote(fn, config, expected, files, *[blobs[d] for _p, d in files])
                    inflight[ref] = key
                elif msg[0] == "cancel":
                    for ref in inflight:
                        ray.cancel(ref, force=True)
                    inflight.clear()
                elif msg[0] == "stop":
                    stop.set()
                    return
            if inflight:
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
                for ref in ready:
                    key = inflight.pop(ref)
                    try:
                        send("result", key, ray.get(ref), None)
                    except Exception as exc:
                        send("result", key, None, _reason(exc))
    finally:
        with contextlib.suppress(BaseException):
            ray.shutdown()


def _ray_installed() -> bool:
    import importlib.util
    import sys

    if "ray" in sys.modules:
        return sys.modules["ray"] is not None
    try:
        return importlib.util.find_spec("ray") is not None
    except (ValueError, ImportError):
        return False


def _resolve_auto() -> tuple[str | None, int | None]:
    """The head ``--ray auto`` would reach (RAY_ADDRESS, the last ``ray start`` recorded in
    Ray's temp directory, a GCS process of this machine), to probe it first; a
    :class:`ClusterError` when there is none. Ray's own lookup (not a public API: when it
    changes, the probe is skipped and the connection timeout still bounds the wait)."""
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except Exception:
        return None, None
    try:
        found = canonicalize_bootstrap_address("auto")
    except ConnectionError as exc:
        raise ClusterError(f"--ray auto found no Ray cluster on this machine ({_reason(exc)}); start one with "
                           "`ray start --head` or give its address (docs/cluster.md)") from None
    except Exception:
        return None, None
    try:
        _, host, port = parse_address(str(found))
    except ClusterError:
        return None, None
    return host, port


# ----------------------------------------------------------------------------- the command's side
class RayPool:
    """The command's handle on the driver process: ``submit`` runs, ``results`` yields
    ``(key, result, error)`` as they finish; heartbeats and the driver's life are watched."""

    def __init__(self, address: str, log_path: Path, *, connect_timeout_s: float = CONNECT_TIMEOUT_S,
                 heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S) -> None:
        self.address, host, port = parse_address(address)
        if not _ray_installed():
            raise ClusterError("--ray needs Ray, an optional extra: pip install 'uav-vlc[ray]'")
        if self.address == "auto":
            host, port = _resolve_auto()
        if host is not None and port is not None:
            try:
                socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S).close()
            except OSError as exc:
                raise ClusterError(f"no Ray cluster at {address}: {host}:{port} does not answer "
                                   f"({exc.strerror or exc}); start one with `ray start --head` (docs/cluster.md)") from None
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self.heartbeat_timeout_s = heartbeat_timeout_s
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_driver_main, args=(child, self.address, host, fingerprint(), str(log_path)),
                                daemon=True, name="uav-vlc-ray-driver")
        self.proc.start()
        child.close()
        self.sent_files: set[str] = set()
        self.cpus = 0
        msg = self._recv(connect_timeout_s, f"the Ray cluster at {address} did not answer within "
                                             f"{connect_timeout_s:.0f} s", exit_code=2)
        if msg[0] == "error":
            self.close(kill=True)
            raise ClusterError(f"{msg[1]} (Ray's log: {log_path})")
        self.cpus = int(msg[1]["cpus"])
        self.nodes = int(msg[1]["nodes"])
        self.last_beat = time.monotonic()

    def _recv(self, timeout: float, what: str, exit_code: int) -> Any:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.close(kill=True)
                raise ClusterError(f"{what} (Ray's log: {self.log_path})", exit_code)
            try:
                if self.conn.poll(min(left, 0.5)):
                    return self.conn.recv()
            except (EOFError, OSError):
                pass
            if not self.proc.is_alive() and not self._pending():
                self.close(kill=True)
                raise ClusterError(f"{what}: the Ray driver ended (Ray's log: {self.log_path})", exit_code)

    def _pending(self) -> bool:
        try:
            return bool(self.conn.poll(0))
        except (EOFError, OSError):
            return False

    def capacity(self) -> int:
        return max(1, self.cpus)

    def submit(self, key: Any, fn: Callable[..., Any], config: dict[str, Any], files: list[str]) -> None:
        shipped = []
        for path in files:
            data = Path(path).read_bytes()
            digest = hashlib.sha256(data).hexdigest()[:20]
            if digest not in self.sent_files:
                self.conn.send(("file", digest, data))
                self.sent_files.add(digest)
            shipped.append((path, digest))
        self.conn.send(("submit", key, fn, config, shipped))

    def results(self, timeout: float) -> list[tuple[Any, Any, str | None]]:
        """The runs finished within ``timeout`` s; a :class:`ClusterError` when the cluster is lost."""
        out: list[tuple[Any, Any, str | None]] = []
        end = time.monotonic() + timeout
        while True:
            try:
                ready = self.conn.poll(max(0.0, end - time.monotonic()))
            except (EOFError, OSError):
                ready = False
            if ready:
                try:
                    msg = self.conn.recv()
                except (EOFError, OSError):
                    msg = ("gone",)
                if msg[0] == "result":
                    out.append((msg[1], msg[2], msg[3]))
                elif msg[0] == "heartbeat":
                    self.last_beat = time.monotonic()
                    self.cpus, self.nodes = int(msg[1]["cpus"]), int(msg[1]["nodes"])
                elif msg[0] == "gone" or not self.proc.is_alive():
                    self._lost("the Ray driver ended")
                if out and not self._pending():
                    return out
                continue
            if not self.proc.is_alive():
                self._lost("the Ray driver ended")
            if time.monotonic() - self.last_beat > self.heartbeat_timeout_s:
                self._lost(f"no word from the cluster for {self.heartbeat_timeout_s:.0f} s")
            if time.monotonic() >= end:
                return out

    def _lost(self, why: str) -> None:
        self.close(kill=True)
        raise ClusterError(f"the Ray cluster at {self.address} was lost mid-run ({why}; Ray's log: {self.log_path})",
                           exit_code=1)

    def cancel(self) -> None:
        with contextlib.suppress(OSError, EOFError):
            self.conn.send(("cancel",))

    def close(self, kill: bool = False) -> None:
        if not kill:
            with contextlib.suppress(OSError, EOFError):
                self.conn.send(("stop",))
            self.proc.join(15.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
        self.conn.close()
