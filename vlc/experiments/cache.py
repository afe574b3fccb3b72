"""Result cache keyed by a configuration hash, and the runner that uses it.

Every run of a reproduction is a pure function of a JSON-able configuration (parameters,
policy, seeds, and the content hash of any model file it loads). Its result is stored as
``<dir>/<hash>.json``; a rerun finds it and does no work. Writes are atomic (temporary
file + ``os.replace``), so an interrupted run never leaves a half-written result, and
finished runs survive a crash of the others.

Runs execute serially in-process (``workers=0``), in a local process pool (default), or on
a Ray cluster (``ray_address``; Ray is an optional extra, :mod:`vlc.experiments.cluster`).
Whichever executes them, the command writes every result and every file a run returns
(``"artefacts"``: name -> bytes, e.g. a trained model) itself, as each run finishes; a
cached result whose files are gone or changed is run again. What a sweep does on Ctrl-C,
on a full disk or when its cluster is lost is a :class:`SweepError` with one line to say
and the finished runs kept; rerunning the same command continues from them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

# Bump when the meaning of a cached result changes (metrics, rollout rules).
CACHE_SCHEMA = 1


def _canonical(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, list | tuple):
        return [_canonical(v) for v in obj]
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    if hasattr(obj, "item"):  # numpy scalar
        return obj.item()
    raise ValueError(f"configuration value {obj!r} of type {type(obj).__name__} is not JSON-able")


def config_hash(config: dict[str, Any]) -> str:
    """sha256 (hex, 20 chars) of the canonical JSON of ``config`` plus the cache schema."""
    text = json.dumps({"schema": CACHE_SCHEMA, "config": _canonical(config)}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def file_digest(path: str | os.PathLike[str]) -> str:
    """sha256 (hex, 16 chars) of a file's content; put it in a config that loads the file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


class ResultCache:
    """Directory of ``<hash>.json`` files, each ``{"config": ..., "result": ...}``."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        p = self.path(key)
        if not p.exists():
            return None
        try:
            with open(p) as f:
                return dict(json.load(f)["result"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring unreadable cache entry %s: %s", p, exc)
            return None

    def put(self, key: str, config: dict[str, Any], result: dict[str, Any]) -> None:
        fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=".tmp-", suffix=".json")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump({"config": _canonical(config), "result": result}, f, indent=1,
                          allow_nan=True)
            os.replace(tmp, self.path(key))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


@dataclass
class RunStats:
    """What a call of :func:`run_all` did."""

    executed: int = 0
    cached: int = 0
    failed: int = 0
    skipped: int = 0  # not started because ``should_stop()`` said so
    errors: dict[str, str] = field(default_factory=dict)


class SweepError(RuntimeError):
    """A sweep that could not go on: one line (``str``), the exit status for the command
    (2: bad request or no cluster; 1: lost cluster, results not writable; 130: interrupted)
    and what was done until then (``stats``; every finished run is in the cache)."""

    def __init__(self, message: str, exit_code: int = 1, stats: RunStats | None = None) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.stats = stats or RunStats()


def _progress(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", dynamic_ncols=True)


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _files_intact(res: dict[str, Any], artefact_dir: Path | None) -> bool:
    files = res.get("files")
    if not files:
        return True
    if artefact_dir is None:
        return False
    return all((artefact_dir / name).is_file() and file_digest(artefact_dir / name) == digest
               for name, digest in files.items())


def run_all(configs: Sequence[dict[str, Any]], fn: Callable[[dict[str, Any]], dict[str, Any]],
            cache: ResultCache, *, workers: int = 2, ray_address: str | None = None,
            progress: bool = True, desc: str = "runs",
            on_result: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
            should_stop: Callable[[], bool] | None = None,
            artefact_dir: str | os.PathLike[str] | None = None,
            inputs: Callable[[dict[str, Any]], list[str]] | None = None,
            ) -> tuple[list[dict[str, Any] | None], RunStats]:
    """Run ``fn(config)`` for every config not in ``cache``; return results in order.

    fn must be a picklable top-level function (it runs in worker processes). A failing run
    is logged, counted in ``RunStats.failed`` and gives ``None``; the others go on.
    workers: 0 runs serially in this process; >= 1 uses a local process pool.
    ray_address: run on a Ray cluster instead (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``).
    should_stop: polled between runs; once it returns True no new run starts (runs already
    going finish and are kept); the runs not started count as ``RunStats.skipped``.
    artefact_dir: where the files a run returns (``result["artefacts"]``: name -> bytes)
    are written; the stored result names them with their digests (``"files"``).
    inputs: the files a config's run reads (shipped to the nodes of a Ray cluster; a local
    run reads them where they are).
    Raises :class:`SweepError` on Ctrl-C (130), when results cannot be written (1) and when
    the cluster is missing (2) or lost (1); every run finished until then is kept.
    """
    stats = RunStats()
    adir = None if artefact_dir is None else Path(artefact_dir)
    keys = [config_hash(c) for c in configs]
    results: list[dict[str, Any] | None] = [None] * len(configs)
    todo: list[int] = []
    seen: dict[str, int] = {}
    for i, key in enumerate(keys):
        hit = cache.get(key)
        if hit is not None and _files_intact(hit, adir):
            results[i] = hit
            stats.cached += 1
        elif key in seen:
            continue  # duplicate config: filled from its twin below
        else:
            seen[key] = i
            todo.append(i)
    bar = _progress(len(todo), desc, progress and bool(todo))

    def done(i: int, res: dict[str, Any] | None, err: BaseException | str | None) -> None:
        if err is not None:
            stats.failed += 1
            msg = err if isinstance(err, str) else f"{type(err).__name__}: {err}"
            stats.errors[keys[i]] = msg
            log.error("run %s failed: %s", keys[i], msg)
        else:
            assert res is not None
            files = res.pop("artefacts", None) or {}
            try:
                if files:
                    if adir is None:
                        raise ValueError("the run returned files but no artefact_dir was given")
                    for name, data in files.items():
                        _write_atomic(adir / name, data)
                    res["files"] = {name: hashlib.sha256(data).hexdigest()[:16] for name, data in files.items()}
                cache.put(keys[i], configs[i], res)
            except OSError as exc:
                raise SweepError(f"cannot write the results into {cache.dir.parent}: {exc}; "
                                 f"{stats.executed} runs finished before are kept", 1, stats) from None
            results[i] = res
            stats.executed += 1
            if on_result is not None:
                on_result(configs[i], res)
        if bar is not None:
            bar.update(1)

    stop = should_stop or (lambda: False)
    try:
        if not todo:
            pass
        elif ray_address is not None:
            stats.skipped = _run_ray(todo, configs, fn, ray_address, done, stop, inputs,
                                     cache.dir.parent / "ray.log", stats)
        elif workers <= 0:
            for n, i in enumerate(todo):
                if stop():
                    stats.skipped = len(todo) - n
                    break
                try:
                    res = fn(configs[i])
                except Exception as exc:
                    done(i, None, exc)
                else:
                    done(i, res, None)
        else:
            stats.skipped = _run_pool(todo, configs, fn, workers, done, stop)
    except KeyboardInterrupt:
        raise SweepError(f"interrupted: {stats.executed} runs finished and kept in {cache.dir}, "
                         f"{len(todo) - stats.executed - stats.failed} not finished; rerun the same command to continue",
                         130, stats) from None
    except SweepError as exc:
        exc.stats = stats
        raise
    finally:
        if bar is not None:
            bar.close()
    for i, key in enumerate(keys):  # duplicates share their twin's result
        if results[i] is None and key in seen and results[seen[key]] is not None:
            results[i] = results[seen[key]]
    return results, stats


def _init_worker() -> None:
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the command's: it ends the workers
    try:  # a thread lock for tqdm: its default, a process semaphore, leaks when the worker is ended
        from tqdm import tqdm

        tqdm.set_lock(threading.RLock())
    except ImportError:
        pass


def _run_pool(todo: Iterable[int], configs: Sequence[dict[str, Any]], fn: Callable[..., Any],
              workers: int, done: Callable[..., None], stop: Callable[[], bool]) -> int:
    import multiprocessing as mp

    skipped = 0
    queue = list(todo)
    # spawn: workers start clean (no inherited torch threads or locks).
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker)
    try:
        pending: dict[Future[Any], int] = {}
        while queue or pending:
            if stop() and queue:  # no new run starts; the ones going finish (one per worker)
                skipped, queue = skipped + len(queue), []
            while queue and len(pending) < workers:  # no more than the workers: nothing waits in the pool
                i = queue.pop(0)
                pending[pool.submit(fn, configs[i])] = i
            if not pending:
                break
            finished, _ = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            for fut in finished:
                i = pending.pop(fut)
                exc = fut.exception()
                done(i, None if exc else fut.result(), exc)
    except BaseException:  # Ctrl-C, or results that cannot be written: end the workers now
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.kill()
        pool.shutdown(wait=True, cancel_futures=True)  # the pool sees them gone and closes its queues
        raise
    pool.shutdown(wait=True)
    return skipped


def _run_ray(todo: Sequence[int], configs: Sequence[dict[str, Any]], fn: Callable[..., Any], address: str,
             done: Callable[..., None], stop: Callable[[], bool],
             inputs: Callable[[dict[str, Any]], list[str]] | None, log_path: Path, stats: RunStats) -> int:
    from vlc.experiments.cluster import ClusterError, RayPool

    try:
        pool = RayPool(address, log_path)
    except ClusterError as exc:
        raise SweepError(str(exc), exc.exit_code) from None
    queue = list(todo)
    running: set[int] = set()
    try:
        while queue or running:
            if stop():
                if queue:
                    log.info("time budget spent: %d runs not started, %d running finish", len(queue), len(running))
                skipped, queue = len(queue), []
                stats.skipped = skipped
            while queue and len(running) < pool.capacity():
                i = queue.pop(0)
                pool.submit(i, fn, configs[i], inputs(configs[i]) if inputs else [])
                running.add(i)
            for i, res, err in pool.results(1.0):
                running.discard(i)
                done(i, res, err)
        pool.close()
    except ClusterError as exc:
        not_done = len(queue) + len(running)
        raise SweepError(f"{exc}; {stats.executed} runs finished and kept, {not_done} not finished: "
                         "rerun the same command to continue", exc.exit_code) from None
    except BaseException:
        pool.cancel()
        pool.close(kill=True)
        raise
    return stats.skipped
