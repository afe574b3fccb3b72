"""The files a flight leaves at its end, and what they hold when the disk fails.

A full or failing disk must never end a flight, never leave a file empty or half-written,
and never be hidden:

- :func:`atomic_write`: a temporary file in the target's directory, written, fsync'ed and
  renamed over the target (then the directory fsync'ed): a reader finds the old file or the
  whole new one, never a part of it, also after ``kill -9`` or a power cut mid-write.
  ``summary.json``, ``slots.parquet`` and the plots are written this way.
- :func:`prepare_log_dir`: before anything is armed, the flight directory is created and a
  :data:`RESERVE_BYTES` file written into it and synced (the probe that finds a read-only,
  unwritable or full log directory: a one-line error, exit status 2). The file is kept as a
  reserve while the tlog and the journals fill the disk, and deleted just before
  ``summary.json`` is written, so the summary still has room on a disk the flight filled.
- :class:`FinalWrites`: each closing file in its own guard; a failure is recorded in
  ``summary["log_failures"]`` (the file and the error), and the next file is still written.
- :func:`logs_report` / :func:`logs_line`: what each journal holds, in numbers
  (``summary["logs"]``) and in one line for the console: ``slots.jsonl holds 16 of 20 slot
  records: the disk is full``.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.errors import ConfigError

log = logging.getLogger(__name__)

#: kept free on the log disk during the flight for the closing summary.json (a summary is
#: about 5-10 KiB)
RESERVE_BYTES = 64 * 1024
RESERVE_NAME = ".reserve"

_REASONS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is used up",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EIO: "an input/output error of the disk",
    errno.ENOTDIR: "a part of the path is not a directory",
    errno.EEXIST: "a part of the path is a file",
    errno.ENOENT: "the directory has gone",
}


def reason(exc: BaseException | None = None, *, code: int | None = None, text: str = "") -> str:
    """A failed write in words: ``the disk is full``, ``the file system is read-only``, ..."""
    if exc is not None:
        code = getattr(exc, "errno", None)
        text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    if code in _REASONS:
        return _REASONS[code]
    for c, phrase in _REASONS.items():  # from the text of a recorded error ("OSError: No space ...")
        if text and os.strerror(c) in text:
            return phrase
    kind, sep, rest = text.partition(": ")
    return (rest if sep and kind.isidentifier() else text) or "unknown error"


def _error_text(exc: BaseException) -> str:
    """The ``log_failures`` form: ``OSError: No space left on device``."""
    return f"{type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}"


def _fsync_dir(d: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system syncs a directory
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | Path, data: bytes | str,
                 writer: Callable[[Path], None] | None = None) -> Path:
    """Replace ``path`` by ``data`` (or by what ``writer(temporary path)`` writes) all at once.

    Raises the OSError of a failed write; the target is then untouched and the temporary
    file removed."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    try:
        if writer is not None:
            writer(tmp)
            fd = os.open(tmp, os.O_RDONLY)
        else:
            raw = data.encode() if isinstance(data, str) else bytes(data)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                view = memoryview(raw)
                while view:
                    view = view[os.write(fd, view):]
            except BaseException:
                os.close(fd)
                raise
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(p.parent)
    return p


class Reserve:
    """A file of ``size`` bytes holding disk space for the closing files (see module doc)."""

    def __init__(self, path: Path, size: int) -> None:
        self.path = path
        self.size = size

    def release(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink()


def prepare_log_dir(out: str | Path, what: str = "log directory",
                    reserve_bytes: int = RESERVE_BYTES) -> Reserve:
    """Create the flight directory and prove it writable by writing the reserve into it.

    Raises :class:`ConfigError` (one line, exit status 2) naming the directory and why:
    read-only, no permission, a file in the way, or less than ``reserve_bytes`` free.
    Root is not stopped by permission bits, so writing is the only honest test."""
    d = Path(out)
    try:
        d.mkdir(parents=True, exist_ok=True)
        res = d / RESERVE_NAME
        fd = os.open(res, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            try:
                os.posix_fallocate(fd, 0, reserve_bytes)  # the blocks themselves, not a sparse file
            except OSError as exc:
                if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                view = memoryview(bytes(reserve_bytes))
                while view:
                    view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        with contextlib.suppress(OSError):
            (d / RESERVE_NAME).unlink()
        room = f" (less than {reserve_bytes // 1024} KiB free)" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else ""
        raise ConfigError(f"{what}: cannot write into {str(d)!r}: {reason(exc)}{room}") from None
    return Reserve(res, reserve_bytes)


class FinalWrites:
    """Runs the closing writes one by one; none stops the next. ``failures``: ``{file:
    error}`` (the command says them all in its one closing line, :func:`logs_line`)."""

    def __init__(self) -> None:
        self.failures: dict[str, str] = {}

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except OSError as exc:
            self._failed(name, exc)
        except Exception as exc:  # a bug in a plot or a writer: one line, the others go on
            log.debug("%s failed", name, exc_info=True)
            self._failed(name, exc)
        return None

    def _failed(self, name: str, exc: BaseException) -> None:
        self.failures[name] = _error_text(exc)
        # said once, with everything else that failed, by the command's closing line (logs_line)
        log.debug("%s not written: %s (%s)", name, reason(exc), _error_text(exc))


def journal_entry(writer: Any, of: int | None = None) -> dict[str, Any]:
    """What one log file holds: ``{"records": n, "of": m, "complete": bool[, "error": ...,
    "reason": ...]}``; ``of`` defaults to the records offered to the writer."""
    held = int(getattr(writer, "count", getattr(writer, "records_on_disk", 0)))
    offered = int(of if of is not None else getattr(writer, "offered", getattr(writer, "records", held)))
    out: dict[str, Any] = {"records": held, "of": offered, "complete": held >= offered and not writer.error}
    if writer.error:
        out["error"] = writer.error
        out["reason"] = reason(code=writer.errno, text=writer.error)
    return out


#: what the records of each log are called in the console line
_UNITS = {"slots.jsonl": "slot records", "events.jsonl": "events", "flight.tlog": "MAVLink packets",
          "transitions.jsonl": "transitions"}


def logs_report(journals: dict[str, tuple[Any, int | None]]) -> dict[str, dict[str, Any]]:
    """``summary["logs"]``: :func:`journal_entry` of each ``{name: (writer, of)}`` present."""
    return {name: journal_entry(w, of) for name, (w, of) in journals.items() if w is not None}


def logs_line(summary: dict[str, Any]) -> str:
    """One line saying what the logs hold when any is incomplete or failed ('' if none):
    ``slots.jsonl holds 16 of 20 slot records: the disk is full; summary.json not
    written: the disk is full``."""
    parts: list[str] = []
    logs = summary.get("logs") or {}
    for name, e in sorted(logs.items()):
        if e.get("complete", True):
            continue
        why = e.get("reason") or "not written"
        parts.append(f"{name} holds {e['records']} of {e['of']} {_UNITS.get(name, 'records')}: {why}")
    for name, err in sorted((summary.get("log_failures") or {}).items()):
        if name in logs:
            continue
        parts.append(f"{name} not written: {reason(text=str(err))}")
    return "; ".join(parts)
