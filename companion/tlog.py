"""Telemetry logs (``.tlog``): every MAVLink packet in both directions.

Format (the one QGroundControl, MAVProxy and ``pymavlink.mavutil`` use): a sequence of
records, each an 8-byte big-endian timestamp in microseconds since the Unix epoch followed
by one raw MAVLink packet. The writer appends and flushes at most every
``flush_interval_s`` wall seconds (and on close), so after a crash the file is complete up
to the last flush; a torn last record is skipped by the reader. A disk that fails mid-write
leaves whole records only (:class:`LogFailure`).

A log that cannot be written (disk full, unwritable directory) never stops the flight: the
writer stops at the first failure, logs it once, keeps it in ``error`` and calls
``on_failure(name, error)`` once (the companion records an event and the summary).
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")


class LogFailure:
    """Mixin: the first OSError of a log file is kept, logged once and reported once.

    The file is written with unbuffered ``os.write`` calls, so what is on disk is known:
    ``_good`` bytes of whole records. On the first failure (a full disk writes part of a
    record, then ENOSPC) the file is cut back to ``_good``, so it never ends in a torn
    record and its count of records is exact."""

    path: Path
    _f: IO[Any] | None

    def _init_failure(self) -> None:
        self.error = ""
        self.errno: int | None = None
        self.on_failure: Callable[[str, str], None] | None = None
        self._good = 0
        self._written = 0

    def _open(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "ab", buffering=0)  # noqa: SIM115 - long-lived handle
            self._good = os.fstat(self._f.fileno()).st_size
        except OSError as exc:
            self._fail(exc)

    def _write_all(self, data: bytes) -> None:
        """All of ``data`` or an OSError (a short write is continued, as a full disk makes
        one before it refuses); ``_written`` is how much of it reached the file."""
        assert self._f is not None
        fd = self._f.fileno()
        self._written = 0
        while self._written < len(data):
            self._written += os.write(fd, data[self._written:])
        self._good += len(data)

    def _fail(self, exc: BaseException) -> None:
        if self.error:
            return
        text = getattr(exc, "strerror", None) or str(exc)
        self.error = f"{type(exc).__name__}: {text}"
        self.errno = getattr(exc, "errno", None)
        f, self._f = self._f, None
        if f is not None:
            with contextlib.suppress(OSError, ValueError):
                os.ftruncate(f.fileno(), self._good)  # drop the torn record (not possible on a device)
            with contextlib.suppress(OSError, ValueError):
                f.close()
        log.error("log file %s cannot be written (%s): no more records to it; the flight goes on",
                  self.path, self.error)
        if self.on_failure is not None:
            with contextlib.suppress(Exception):
                self.on_failure(self.path.name, self.error)


class TlogWriter(LogFailure):
    """Append-only .tlog writer. ``write(packet)`` stamps with the wall clock; never raises.

    ``records`` counts the packets given to it, ``records_on_disk`` those written (all of
    them once closed, unless the disk failed)."""

    #: write out at the latest when this much is waiting (a burst between two flushes)
    MAX_PENDING_BYTES = 64 * 1024

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        self._init_failure()
        self._f: BinaryIO | None = None
        self._open()
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._pending = bytearray()
        self._ends: list[int] = []  # where each pending packet ends in _pending
        self.records = 0
        self.records_on_disk = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        self.records += 1
        if self._f is None:
            return
        ts = time.time_ns() // 1000 if t_us is None else t_us
        self._pending += _TS.pack(ts) + packet
        self._ends.append(len(self._pending))
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s or len(self._pending) >= self.MAX_PENDING_BYTES:
            self._last_flush = now
            self.flush()

    def flush(self) -> None:
        if self._f is None or not self._pending:
            return
        data, ends = bytes(self._pending), self._ends
        self._pending.clear()
        self._ends = []
        try:
            self._write_all(data)
        except (OSError, ValueError) as exc:
            # keep the whole packets that reached the disk, cut the torn one
            whole = [e for e in ends if e <= self._written]
            self._good += whole[-1] if whole else 0
            self.records_on_disk += len(whole)
            self._fail(exc)
            return
        self.records_on_disk += len(ends)

    def close(self) -> None:
        self.flush()
        if self._f is not None:
            with contextlib.suppress(OSError, ValueError):
                self._f.close()
            self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_tlog(path: str | Path) -> Iterator[tuple[int, Any]]:
    """Yield ``(t_us, message)`` for every decodable packet in a .tlog.

    Uses the generated codec on each record (no mavutil); bad or torn records are skipped.
    The packet length comes from the MAVLink header, so a record's end is known without
    trusting the next timestamp.
    """
    data = Path(path).read_bytes()
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    i, n = 0, len(data)
    while i + 8 + 8 <= n:
        (t_us,) = _TS.unpack_from(data, i)
        j = i + 8
        magic = data[j]
        if magic == 0xFD:
            plen = data[j + 1]
            total = 10 + plen + 2 + (13 if data[j + 2] & 0x01 else 0)
        elif magic == 0xFE:
            plen = data[j + 1]
            total = 6 + plen + 2
        else:
            i += 1  # lost sync: scan forward
            continue
        if j + total > n:
            break  # torn last record (crash while writing)
        pkt = data[j:j + total]
        try:
            msgs = mav.parse_buffer(pkt) or []
        except mavlink2.MAVError:
            msgs = []
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                yield t_us, m
        i = j + total
