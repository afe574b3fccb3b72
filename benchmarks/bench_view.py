"""CPU of ``uav-vlc view`` serving one live client at 5 updates/s.

A demo flight (PX4 mock, default 5x speed-up: five times the records per wall second of a
real flight, the view's worst case) is recorded once. Each run then replays that folder's
writing in real time into a fresh folder (journal lines at their own wall times, the tlog
in the 0.5 s chunks the companion's writer flushes, every wall stamp shifted to now), with
``uav-vlc view`` tailing it as its own process and one client reading the SSE stream. The
view's CPU time is read from the kernel's accounting of that process (the sum over its
threads of ``/proc/PID/task/*/schedstat``, ns) over a fixed wall window while the flight
is live; the figure is its median over the runs. The replaying writer and the client run
in this process and are not counted; nothing is added to a flight process (there is none).

    python benchmarks/bench_view.py [--runs 5] [--window 8] [--rate 5]

Writes docs/bench_view.md (between the benchmark markers).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import os
import platform
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bench_view.md"
GOAL_PCT = 5.0


def cpu_ns(pid: int) -> int:
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, ValueError, IndexError):  # a thread that just ended
            total += int((task / "schedstat").read_text().split()[0])
    return total


def record(folder: Path) -> None:
    subprocess.run([sys.executable, "-m", "companion", "demo", "--out", str(folder), "--quiet", "--no-plots"],
                   check=True, capture_output=True, timeout=300)


def items(folder: Path) -> list[tuple[float, str, bytes]]:
    """(wall time, file, bytes) of everything the flight wrote, in time order."""
    out: list[tuple[float, str, bytes]] = []
    for name in ("events.jsonl", "slots.jsonl"):
        for line in (folder / name).read_text().splitlines():
            rec = json.loads(line)
            out.append((rec["wall_unix_s"], name, line.encode()))
    data = (folder / "flight.tlog").read_bytes()
    i = 0
    while i + 8 < len(data):
        t_us = int.from_bytes(data[i:i + 8], "big")
        j = i + 8
        n = (12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)) if data[j] == 0xFD else 8 + data[j + 1]
        out.append((t_us / 1e6, "flight.tlog", data[i:j + n]))
        i = j + n
    out.sort(key=lambda x: x[0])
    return out


def replay(recorded: list[tuple[float, str, bytes]], folder: Path, summary: bytes, stop: threading.Event) -> None:
    """Write the recorded flight into ``folder`` at its own pace, stamps shifted to now."""
    t0 = recorded[0][0]
    shift = time.time() + 0.5 - t0
    files = {n: open(folder / n, "ab") for n in ("events.jsonl", "slots.jsonl", "flight.tlog")}  # noqa: SIM115
    last_flush = time.monotonic()
    try:
        for t, name, data in recorded:
            if stop.is_set():
                return
            delay = t + shift - time.time()
            if delay > 0:
                time.sleep(delay)
            f = files[name]
            if name == "flight.tlog":
                f.write(int((t + shift) * 1e6).to_bytes(8, "big") + data[8:])
                if time.monotonic() - last_flush >= 0.5:  # as companion.tlog.TlogWriter
                    f.flush()
                    last_flush = time.monotonic()
            else:
                rec = json.loads(data)
                rec["wall_unix_s"] += shift
                f.write(json.dumps(rec, separators=(",", ":")).encode() + b"\n")
                f.flush()
    finally:
        for f in files.values():
            f.close()
    (folder / "summary.json").write_bytes(summary)


class SseClient(threading.Thread):
    """Reads the stream like a page does; counts the state events."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.sendall(f"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
        self.times: list[float] = []

    def run(self) -> None:
        buf = b""
        while True:
            try:
                chunk = self.sock.recv(65536)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while b"\n\n" in buf:
                block, buf = buf.split(b"\n\n", 1)
                if block.startswith(b"event: state"):
                    self.times.append(time.monotonic())


def one_run(recorded, summary: bytes, rate: float, window_s: float, warmup_s: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "flight"
        folder.mkdir()
        view = subprocess.Popen([sys.executable, "-m", "companion", "view", str(folder), "--listen",
                                 "127.0.0.1:0", "--rate", str(rate)], stdout=subprocess.PIPE, text=True)
        try:
            url = view.stdout.readline().split()[1]
            port = int(url.rsplit(":", 1)[1].strip("/"))
            client = SseClient(port)
            client.start()
            stop = threading.Event()
            writer = threading.Thread(target=replay, args=(recorded, folder, summary, stop), daemon=True)
            writer.start()
            time.sleep(warmup_s)  # take-off: the flight is live from here on
            c0, w0, n0 = cpu_ns(view.pid), time.monotonic(), len(client.times)
            time.sleep(window_s)
            c1, w1, n1 = cpu_ns(view.pid), time.monotonic(), len(client.times)
            stop.set()
            writer.join(10)
        finally:
            view.terminate()
            view.wait(10)
        return {"cpu_pct": 100.0 * (c1 - c0) / 1e9 / (w1 - w0), "updates_per_s": (n1 - n0) / (w1 - w0)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--window", type=float, default=8.0, help="measured wall seconds per run")
    ap.add_argument("--warmup", type=float, default=4.0, help="wall seconds of the replay before the window")
    ap.add_argument("--rate", type=float, default=5.0, help="the view's updates per second")
    ap.add_argument("--no-doc", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-view-"))
    try:
        rec = work / "recorded"
        record(rec)
        recorded = items(rec)
        span = recorded[-1][0] - recorded[0][0]
        if args.warmup + args.window > span:
            raise SystemExit(f"the recorded flight lasts {span:.1f} s wall: warm-up + window too long")
        summary = (rec / "summary.json").read_bytes()
        runs = [one_run(recorded, summary, args.rate, args.window, args.warmup) for _ in range(args.runs)]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    cpu = [r["cpu_pct"] for r in runs]
    ups = [r["updates_per_s"] for r in runs]
    res = {"cpu_pct_median": statistics.median(cpu), "cpu_pct_runs": cpu, "updates_median": statistics.median(ups),
           "span_s": span, "tlog_records": sum(1 for x in recorded if x[1] == "flight.tlog")}
    line = (f"view CPU {res['cpu_pct_median']:.2f} % of one core (median of {len(cpu)} runs: "
            f"{', '.join(f'{c:.2f}' for c in cpu)}), {res['updates_median']:.2f} updates/s to the client")
    print(line)
    if not args.no_doc:
        write_doc(args, res)
    return 0


def write_doc(args: argparse.Namespace, res: dict) -> None:
    cmd = "python benchmarks/bench_view.py" + (f" --runs {args.runs}" if args.runs != 5 else "")
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    block = (f"<!-- bench:start -->\nCommand: `{cmd}`  \n"
             f"Date: {now}; machine: {os.cpu_count()} cores ({platform.machine()}) Linux; Python "
             f"{platform.python_version()}.  \n"
             f"Flight: a `uav-vlc demo` (PX4 mock, 5x speed-up) replayed at its own pace, "
             f"{res['span_s']:.1f} s wall, {res['tlog_records']} tlog records; the view at `--rate {args.rate:g}`, "
             f"one SSE client; window {args.window:g} s after {args.warmup:g} s, {args.runs} runs.\n\n"
             "| figure | value | goal |\n| --- | --- | --- |\n"
             f"| view CPU (its process, all threads, kernel accounting / wall), median | "
             f"{res['cpu_pct_median']:.2f} % of one core | < {GOAL_PCT:g} % |\n"
             f"| view CPU, each run | {', '.join(f'{c:.2f}' for c in res['cpu_pct_runs'])} % | |\n"
             f"| state updates received by the client, median | {res['updates_median']:.2f} /s | >= 5 /s |\n"
             "| CPU added to the flight process | none: the view is its own process and reads the files "
             "the flight writes anyway | none |\n"
             "<!-- bench:end -->")
    text = DOC.read_text() if DOC.exists() else "# The view's CPU\n\n<!-- bench:start -->\n<!-- bench:end -->\n"
    DOC.write_text(re.sub(r"<!-- bench:start -->.*<!-- bench:end -->", lambda m: block, text, flags=re.S))


if __name__ == "__main__":
    sys.exit(main())
