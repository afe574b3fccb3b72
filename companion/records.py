"""Per-slot records and failsafe events: crash-safe journals, Parquet at the end.

Choice (and why): a Parquet file only becomes readable when its footer is written, so a
flight killed with ``kill -9`` would leave nothing readable. The companion therefore
appends one JSON line per slot to ``slots.jsonl`` and flushes it to the OS after every
slot (the page cache survives the death of the process, so the file is complete up to
the last finished slot); ``events.jsonl`` gets one line per failsafe/state event the
moment it happens. At the end of a flight (and in ``uav-vlc analyze``) the journal is
converted to ``slots.parquet``. Both formats are read directly by pandas
(``read_json(lines=True)``, ``read_parquet``) and polars (``read_ndjson``,
``read_parquet``). A torn last line (crash in the middle of a write) is skipped.

A journal that cannot be written (disk full, unwritable directory) never stops the flight:
like the tlog it stops at its first failure, which is logged once and reported once
(:func:`watch_logs`: an event, and ``log_failures`` in the summary); the file then ends
after its last whole record, and ``count`` of ``offered`` says how many it holds.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from companion.tlog import LogFailure

log = logging.getLogger(__name__)


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


class Journal(LogFailure):
    """Append-only JSON-lines file, each record written whole with one unbuffered write
    (``fsync=True``: and to disk). ``write`` never raises; ``offered`` counts the records
    given to it, ``count`` those in the file (the same unless the disk failed: then the file
    ends after record ``count``, with no torn line)."""

    def __init__(self, path: str | Path, fsync: bool = False) -> None:
        self.path = Path(path)
        self._init_failure()
        self._f: IO[bytes] | None = None
        self._open()
        self._fsync = fsync
        self.count = 0
        self.offered = 0
        self._closed = False

    def write(self, record: dict[str, Any]) -> None:
        if self._closed:
            return  # after the end of the flight: not the journal's
        self.offered += 1
        if self._f is None:
            return
        line = (json.dumps(_jsonable(record), separators=(",", ":")) + "\n").encode()
        try:
            self._write_all(line)
            if self._fsync:
                os.fsync(self._f.fileno())
        except (OSError, ValueError) as exc:
            self._fail(exc)
            return
        self.count += 1

    def close(self) -> None:
        self._closed = True
        if self._f is not None:
            try:
                self._f.close()
            except (OSError, ValueError) as exc:
                self._fail(exc)
            self._f = None


def watch_logs(writers: Iterable[LogFailure | None], report: Callable[[str, str], None]) -> None:
    """Call ``report(file name, error)`` once per log that fails (now, if it already has)."""
    for w in writers:
        if w is None:
            continue
        w.on_failure = report
        if w.error:
            report(w.path.name, w.error)


def log_failures(writers: Iterable[LogFailure | None]) -> dict[str, str]:
    """``{file name: error}`` of the logs that failed (for ``summary.json``)."""
    return {w.path.name: w.error for w in writers if w is not None and w.error}


def iter_journal(path: str | Path) -> Iterator[tuple[int, dict[str, Any] | None, str]]:
    """``(line number, record, "")`` for each record of a journal, ``(line number, None,
    why)`` for a line that is none: torn (the file ends inside it, a crash mid-write), not
    JSON, not a JSON object, or beyond what the parser takes (an integer of thousands of
    digits, nesting thousands deep)."""
    p = Path(path)
    if not p.exists():
        return
    with open(p, encoding="utf-8", errors="replace") as f:
        for i, raw in enumerate(f, 1):
            line = raw.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                yield i, None, "torn (the file ends inside it)" if not raw.endswith("\n") else "not JSON"
                continue
            except (ValueError, RecursionError) as exc:
                yield i, None, f"not readable ({type(exc).__name__})"
                continue
            if isinstance(rec, dict):
                yield i, rec, ""
            else:
                yield i, None, "not a JSON object"


def read_journal(path: str | Path) -> list[dict[str, Any]]:
    """All complete records of a journal; a torn or corrupt line is skipped (logged)."""
    out: list[dict[str, Any]] = []
    for i, rec, why in iter_journal(path):
        if rec is None:
            log.warning("%s:%d: record skipped: %s", path, i, why)
        else:
            out.append(rec)
    return out


def write_parquet(records: Iterable[dict[str, Any]], path: str | Path) -> Path | None:
    """Convert journal records to one Parquet file (None when there are no records, or
    when pyarrow is not installed: the flight install keeps only the JSON-lines journal).
    A failed write raises its OSError and leaves no file behind."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        log.info("slots.parquet not written: pyarrow is not installed (the journal has every record)")
        return None

    rows = list(records)
    if not rows:
        return None
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    cols = {k: [r.get(k) for r in rows] for k in keys}
    table = pa.table(cols)
    from companion.outputs import atomic_write

    # never a half-written file (a full disk, a signal): a temporary file, synced, renamed
    return atomic_write(path, b"", writer=lambda tmp: pq.write_table(table, tmp))
