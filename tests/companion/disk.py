"""A disk that fills up, for the companion's own writers: ENOSPC injected at ``os.write``.

The companion's journals, tlog, reserve and atomic writes go through ``os.write``,
``os.ftruncate`` and ``os.unlink`` (companion/tlog.py, records.py, outputs.py), so a model
of the free space there is a deterministic full disk: until ``trigger(path)`` says so the
disk has room; from then on it has ``free`` bytes (0 by default), a write takes what is
left (a short write, as a real file system makes) and the next one fails with ENOSPC,
deleting or truncating a file gives its bytes back. Only files under ``root`` are
affected. (pyarrow and matplotlib write through their own I/O, outside this model: the
real small file system of test_disk.py covers them.)
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path

_write, _ftruncate, _unlink = os.write, os.ftruncate, os.unlink


class FullDisk:
    def __init__(self, root: Path, trigger: Callable[[str, int], bool], free: int = 0) -> None:
        self.root = str(Path(root).resolve())
        self.trigger = trigger  # (path, writes so far to that path) -> the disk is full from now on
        self.full = False
        self.free = free
        self.writes: dict[str, int] = {}
        self.refused = 0

    def install(self, monkeypatch) -> FullDisk:
        monkeypatch.setattr(os, "write", self._os_write)
        monkeypatch.setattr(os, "ftruncate", self._os_ftruncate)
        monkeypatch.setattr(os, "unlink", self._os_unlink)
        return self

    def _path(self, fd: int) -> str:
        try:
            return os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            return ""

    def _ours(self, path: str) -> bool:
        return path.startswith(self.root + os.sep)

    def _os_write(self, fd, data):
        path = self._path(fd)
        if not self._ours(path):
            return _write(fd, data)
        n_before = self.writes.get(path, 0)
        if not self.full and self.trigger(path, n_before):
            self.full = True
        self.writes[path] = n_before + 1
        if not self.full:
            return _write(fd, data)
        if self.free <= 0:
            self.refused += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = _write(fd, bytes(memoryview(data)[: self.free]))
        self.free -= n
        return n

    def _os_ftruncate(self, fd, length):
        path = self._path(fd)
        size = os.fstat(fd).st_size
        _ftruncate(fd, length)
        if self.full and self._ours(path) and length < size:
            self.free += size - length

    def _os_unlink(self, path, *args, **kwargs):
        p = os.path.realpath(path)
        size = os.stat(p).st_size if self.full and self._ours(p) and os.path.exists(p) else 0
        _unlink(path, *args, **kwargs)
        self.free += size


def after_writes(name: str, n: int) -> Callable[[str, int], bool]:
    """Full once the file called ``name`` has had ``n`` writes (its record n + 1 fails)."""
    return lambda path, count: os.path.basename(path) == name and count >= n


def on_first_write_to(prefix: str) -> Callable[[str, int], bool]:
    """Full from the first write to a file whose name starts with ``prefix``."""
    return lambda path, count: os.path.basename(path).startswith(prefix)
