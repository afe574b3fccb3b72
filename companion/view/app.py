"""``uav-vlc view SOURCE [--listen HOST:PORT]``: the operator's page for one flight.

SOURCE is a flight folder (``fly`` / ``demo`` writing it now, or a finished one: replay
with the time slider) or an MQTT broker URL (``mqtt://HOST[:PORT][/PREFIX[/SYSID]]``, the
topics ``fly`` publishes). The view is its own process: it reads files or subscribes, and
adds nothing to the flight process. :class:`Hub` is its heartbeat: every tick
(``--rate``, 5 Hz by default) it polls the source, computes the state to show once,
and wakes the SSE streams of :mod:`~companion.view.server`.

Prints one line when it serves: ``view: http://127.0.0.1:8765/ ...`` (with ``?token=...``
when it listens on anything but 127.0.0.1 / ::1). SIGINT / SIGTERM end it (status 0).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import secrets
import signal
import sys
from pathlib import Path
from typing import Any

from companion.view.model import FlightModel
from companion.view.server import Limits, ViewServer, dumps, needs_token

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "127.0.0.1:8765"
DEFAULT_RATE_HZ = 5.0


def listen_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6; port 0 = any free port)."""
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. {DEFAULT_LISTEN}), got {text!r}")
    return host, int(port)


def rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of updates per second, got {text!r}") from None
    if not (math.isfinite(v) and 1.0 <= v <= 30.0):
        raise argparse.ArgumentTypeError(f"must be in 1..30 updates per second, got {text!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="flight folder, or mqtt://HOST[:PORT][/PREFIX[/SYSID]] (mqtts:// for TLS)")
    p.add_argument("--listen", type=listen_address, default=listen_address(DEFAULT_LISTEN), metavar="HOST:PORT",
                   help=f"where to serve the page (default {DEFAULT_LISTEN}; anything but 127.0.0.1 / ::1 "
                        "needs the token printed at start)")
    p.add_argument("--rate", type=rate, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"updates per second while live (default {DEFAULT_RATE_HZ:g})")
    p.add_argument("--delay", type=float, default=0.8, metavar="S",
                   help="a live flight folder is shown this many wall seconds behind (default 0.8: "
                        "the tlog is flushed every 0.5 s)")
    p.add_argument("--mqtt-username", default="", metavar="NAME")
    p.add_argument("--mqtt-password-file", default="", metavar="FILE", help="the broker password (first line)")
    p.add_argument("--mqtt-ca-file", default="", metavar="FILE", help="CA certificates for mqtts:// (default: the system's)")


class Hub:
    """The tick: poll the source, compute the state once, wake the streams."""

    def __init__(self, model: FlightModel, source: Any, rate_hz: float = DEFAULT_RATE_HZ) -> None:
        self.model, self.source, self.rate_hz = model, source, rate_hz
        self.server: ViewServer | None = None
        self.seq = 0
        self.t: float | None = None
        self._tick = asyncio.Event()
        self._state = b"{}"
        self._history: tuple[Any, bytes] | None = None

    def tick(self) -> None:
        try:
            self.source.poll()
        except Exception as exc:  # a source bug must not end the view
            log.warning("view: reading %s failed (%s: %s)", self.source.name, type(exc).__name__, exc)
        self.t = self.source.display_time()
        self._state = dumps(self.state_at(self.t))
        self.seq += 1
        ev, self._tick = self._tick, asyncio.Event()
        ev.set()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.rate_hz
        next_t = loop.time()
        while True:
            self.tick()
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # more than a tick late (a slow poll): skip, do not burst
                next_t, delay = loop.time(), 0.0
            await asyncio.sleep(delay)

    async def wait(self, seq: int, timeout_s: float) -> int:
        """The next tick after ``seq`` (or ``timeout_s`` without one)."""
        if self.seq == seq:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._tick.wait(), timeout_s)
        return self.seq

    def state_at(self, t: float | None) -> dict[str, Any]:
        st = self.model.state_at(t)
        src = self.source
        st["source"] = {"kind": src.kind, "name": src.name, "status": src.status, "detail": src.detail,
                        "live": src.live, "delay_s": src.delay_s, "skipped": dict(self.model.skipped)}
        st["view"] = {"rate_hz": self.rate_hz, **(self.server.public_stats() if self.server else {})}
        return st

    def state_json(self) -> bytes:
        return self._state

    def history_json(self, with_cursor: bool = False) -> Any:
        key = self.model.cursor()
        if self._history is None or self._history[0] != key:
            self._history = (key, dumps(self.model.history()))
        return (self._history[1], key) if with_cursor else self._history[1]


def make_source(args: argparse.Namespace, model: FlightModel) -> Any:
    """The source named on the command line; ValueError with a one-line reason."""
    text = args.source
    if text.startswith(("mqtt://", "mqtts://")):
        from companion.view.broker import BrokerSource

        password = ""
        if args.mqtt_password_file:
            try:
                password = Path(args.mqtt_password_file).read_text().splitlines()[0]
            except (OSError, IndexError) as exc:
                raise ValueError(f"--mqtt-password-file {args.mqtt_password_file!r}: cannot read a first line "
                                 f"({exc})") from None
        return BrokerSource(text, model, username=args.mqtt_username, password=password, ca_file=args.mqtt_ca_file)
    if "://" in text:
        raise ValueError(f"{text!r}: a flight folder or mqtt://HOST[:PORT][/PREFIX[/SYSID]]")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{text!r} is not a folder (give the flight folder, not one of its files)")
    from companion.view.folder import FolderSource

    if not (args.delay >= 0 and math.isfinite(args.delay)):
        raise ValueError(f"--delay must be >= 0 s, got {args.delay!r}")
    return FolderSource(p, model, delay_s=args.delay)


async def serve(args: argparse.Namespace, limits: Limits | None = None) -> int:
    model = FlightModel()
    try:
        source = make_source(args, model)
    except ValueError as exc:
        print(f"uav-vlc view: {exc}", file=sys.stderr)
        return 2
    host, port = args.listen
    token = secrets.token_urlsafe(24) if needs_token(host) else None
    hub = Hub(model, source, args.rate)
    server = ViewServer(hub, host, port, token=token, limits=limits)
    hub.server = server
    try:
        await server.start()
    except OSError as exc:
        print(f"uav-vlc view: cannot listen on {host}:{port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    what = f"MQTT {source.name}" if source.kind == "mqtt" else f"flight folder {source.name}"
    if token is None:
        print(f"view: {server.url()} ({what}; Ctrl-C to stop)", flush=True)
    else:  # the only place the token is ever shown
        print(f"view: {server.url()}?token={token} ({what}; token required: {host} is not 127.0.0.1 "
              f"or ::1; Ctrl-C to stop)", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    tasks = [asyncio.create_task(hub.run())]
    if hasattr(source, "run"):
        tasks.append(asyncio.create_task(source.run()))
    try:
        await stop.wait()
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await server.close()
    return 0


def run(args: argparse.Namespace) -> int:
    # the tlog's frames go through the companion's telemetry checks, which log what they
    # refuse: the flight logged that already
    logging.getLogger("companion.vehicle").setLevel(logging.ERROR)
    return asyncio.run(serve(args))
