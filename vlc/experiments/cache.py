"""Result cache keyed by a configuration hash, and the runner that uses it.

Every run of a reproduction is a pure function of a JSON-able configuration (parameters,
policy, seeds, and the content hash of any model file it loads). Its result is stored as
``<dir>/<hash>.json``; a rerun finds it and does no work. Writes are atomic (temporary
file + ``os.replace``), so an interrupted run never leaves a half-written result, and
finished runs survive a crash of the others.

Runs execute serially in-process (``workers=0``), in a local process pool (default), or on
a Ray cluster (``ray_address``; Ray is an optional extra, imported only then).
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


def _progress(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", dynamic_ncols=True)


def run_all(configs: Sequence[dict[str, Any]], fn: Callable[[dict[str, Any]], dict[str, Any]],
            cache: ResultCache, *, workers: int = 2, ray_address: str | None = None,
            progress: bool = True, desc: str = "runs",
            on_result: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
            should_stop: Callable[[], bool] | None = None,
            ) -> tuple[list[dict[str, Any] | None], RunStats]:
    """Run ``fn(config)`` for every config not in ``cache``; return results in order.

    fn must be a picklable top-level function (it runs in worker processes). A failing run
    is logged, counted in ``RunStats.failed`` and gives ``None``; the others go on.
    workers: 0 runs serially in this process; >= 1 uses a local process pool.
    ray_address: run on a Ray cluster instead (``"auto"`` or ``"ray://host:10001"``).
    should_stop: polled between runs; once it returns True no new run starts (runs already
    going finish and are kept); the runs not started count as ``RunStats.skipped``.
    """
    stats = RunStats()
    keys = [config_hash(c) for c in configs]
    results: list[dict[str, Any] | None] = [None] * len(configs)
    todo: list[int] = []
    seen: dict[str, int] = {}
    for i, key in enumerate(keys):
        hit = cache.get(key)
        if hit is not None:
            results[i] = hit
            stats.cached += 1
        elif key in seen:
            continue  # duplicate config: filled from its twin below
        else:
            seen[key] = i
            todo.append(i)
    bar = _progress(len(todo), desc, progress and bool(todo))

    def done(i: int, res: dict[str, Any] | None, err: BaseException | None) -> None:
        if err is not None:
            stats.failed += 1
            stats.errors[keys[i]] = f"{type(err).__name__}: {err}"
            log.error("run %s failed: %s: %s", keys[i], type(err).__name__, err)
        else:
            assert res is not None
            cache.put(keys[i], configs[i], res)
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
            stats.skipped = _run_ray(todo, configs, fn, ray_address, done, stop)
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
    finally:
        if bar is not None:
            bar.close()
    for i, key in enumerate(keys):  # duplicates share their twin's result
        if results[i] is None and key in seen and results[seen[key]] is not None:
            results[i] = results[seen[key]]
    return results, stats


def _run_pool(todo: Iterable[int], configs: Sequence[dict[str, Any]], fn: Callable[..., Any],
              workers: int, done: Callable[..., None], stop: Callable[[], bool]) -> int:
    import multiprocessing as mp

    skipped = 0
    # spawn: workers start clean (no inherited torch threads or locks).
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        pending: dict[Future[Any], int] = {pool.submit(fn, configs[i]): i for i in todo}
        while pending:
            finished, _ = wait(pending, timeout=5.0, return_when=FIRST_COMPLETED)
            for fut in finished:
                i = pending.pop(fut)
                exc = fut.exception()
                done(i, None if exc else fut.result(), exc)
            if stop():
                for fut in list(pending):
                    if fut.cancel():
                        pending.pop(fut)
                        skipped += 1
    return skipped


def _run_ray(todo: Sequence[int], configs: Sequence[dict[str, Any]], fn: Callable[..., Any],
             address: str, done: Callable[..., None], stop: Callable[[], bool]) -> int:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "--ray needs Ray, an optional extra: pip install 'uav-vlc[ray]'"
        ) from exc
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(fn)
    refs = {remote.remote(configs[i]): i for i in todo}
    skipped = 0
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1, timeout=5.0)
        for ref in ready:
            i = refs.pop(ref)
            try:
                res = ray.get(ref)
            except Exception as exc:
                done(i, None, exc)
            else:
                done(i, res, None)
        if stop() and refs:
            for ref in list(refs):
                ray.cancel(ref)
                refs.pop(ref)
                skipped += 1
    return skipped
