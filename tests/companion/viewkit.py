"""Helpers of the view's tests: a lock-step demo, the view as a process, raw HTTP."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def lockstep_demo(out: Path, slots: int, *extra: str) -> Path:
    """Fly ``uav-vlc demo --lockstep`` into ``out`` (same seed, same records every time)."""
    subprocess.run([sys.executable, "-m", "companion", "demo", "--lockstep", "--slots", str(slots),
                    "--out", str(out), "--quiet", "--no-plots", *extra], check=True, timeout=240,
                   capture_output=True)
    return out


def journal(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class ViewProc:
    """``uav-vlc view SOURCE --listen 127.0.0.1:0`` as its own process; ``url`` once serving."""

    def __init__(self, source: str, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "companion", "view", source, "--listen",
                                      "127.0.0.1:0", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        line = self.proc.stdout.readline()
        assert line.startswith("view: http://127.0.0.1:"), (line, self.proc.stderr.read() if self.proc.poll() else "")
        self.url = line.split()[1]

    def stop(self) -> str:
        self.proc.terminate()
        _, err = self.proc.communicate(timeout=10)
        return err


async def request(host: str, port: int, raw: bytes, timeout: float = 5.0) -> tuple[int, dict[str, str], bytes]:
    """Send ``raw`` (a whole request) and read the answer to its end: (status, headers, body)."""
    reader, writer = await asyncio.open_connection(host, port)
    try:
        writer.write(raw)
        await writer.drain()
        async with asyncio.timeout(timeout):
            data = await reader.read(-1)
    finally:
        writer.close()
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1]) if lines and lines[0].startswith("HTTP/1.1 ") else 0
    headers = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])}
    return status, headers, body


def get(path: str, port: int, host: str = "127.0.0.1", method: str = "GET", extra: str = "") -> bytes:
    return (f"{method} {path} HTTP/1.1\r\nHost: {host}:{port}\r\n{extra}\r\n").encode()
