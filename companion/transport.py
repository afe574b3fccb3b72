"""Byte transports for MAVLink over asyncio: UDP, TCP and serial (also pseudo-terminals).

URLs are accepted as MAVSDK writes them and in pymavlink's forms:

=========================================  ==================================================
``udpin://0.0.0.0:14540``, ``udp://:14540``  listen on a UDP port, answer the autopilot
``udpin:0.0.0.0:14540``, ``udp:0.0.0.0:14540``  (pymavlink forms of the same)
``udpout://127.0.0.1:14580``, ``udpout:h:p``  send to a UDP address
``tcpout://h:p``, ``tcp://h:p``, ``tcp:h:p``   connect to a TCP server (reconnects)
``tcpin://0.0.0.0:5760``, ``tcpin:h:p``        accept TCP clients (all of them, until one has
                                                sent the autopilot's frames: then that one
                                                until it closes, the others refused)
``serial:///dev/ttyAMA0:921600``               serial port at 921600 baud (default 57600)
``/dev/ttyUSB0``, ``/dev/ttyUSB0,115200``      pymavlink's serial forms
=========================================  ==================================================

No blocking call runs in the event loop: sockets go through asyncio transports, serial
ports are opened non-blocking and read with ``loop.add_reader``.

``on_data(data, source)`` gets each UDP datagram with its sender address (a datagram is a
unit: the link parses it on its own) and stream bytes with ``source`` None; ``on_reset()``
is called when a new stream connection or device opens (partial input is then stale).
A udpin link answers the address that :meth:`Transport.bind_peer` names, which the link
calls only for a datagram that held a valid frame from the autopilot: an arbitrary
sender cannot divert the companion's packets. A udpout destination never changes.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import re
import socket
import termios
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.errors import LinkError

log = logging.getLogger(__name__)

DEFAULT_SERIAL_BAUD = 57600
# Receive buffer of a UDP link (the kernel caps it at net.core.rmem_max): ~1 s of a busy
# MAVLink stream even if this process stalls.
UDP_RCVBUF_BYTES = 1 << 20

_BAUDS = {b: getattr(termios, f"B{b}") for b in (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
    1500000, 2000000, 3000000) if hasattr(termios, f"B{b}")}


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URL. kind: udpin | udpout | tcpout | tcpin | serial."""

    kind: str
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = DEFAULT_SERIAL_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.path}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def _hostport(rest: str, url: str) -> tuple[str, int]:
    m = re.fullmatch(r"\[?([^\]]*?)\]?:(\d+)", rest)
    if not m:
        raise LinkError(f"bad MAVLink URL {url!r}: expected HOST:PORT")
    port = int(m.group(2))
    if not 0 < port < 65536:
        raise LinkError(f"bad MAVLink URL {url!r}: port {port} out of range")
    return m.group(1), port


def parse_url(url: str) -> Endpoint:
    """Parse a MAVSDK-style or pymavlink-style link URL into an :class:`Endpoint`."""
    u = url.strip()
    if not u:
        raise LinkError("empty MAVLink URL")
    m = re.fullmatch(r"(udpin|udpout|udp|tcpin|tcpout|tcp|serial)(://|:)(.*)", u)
    if m is None:
        if u.startswith("/") or re.fullmatch(r"COM\d+.*", u):
            path, _, baud = u.partition(",")
            return Endpoint("serial", path=path, baud=_baud(baud, url) if baud else DEFAULT_SERIAL_BAUD)
        raise LinkError(f"bad MAVLink URL {url!r}: unknown scheme (use udpin://, udpout://, "
                        "tcpout://, tcpin://, serial:// or a device path)")
    scheme, sep, rest = m.groups()
    if scheme == "serial":
        rest = rest.removeprefix("//") if sep == ":" else rest
        mm = re.fullmatch(r"(.+?)(?:[:,](\d+))?", rest)
        if not mm or not mm.group(1):
            raise LinkError(f"bad MAVLink URL {url!r}: expected serial:///dev/NAME[:BAUD]")
        return Endpoint("serial", path=mm.group(1),
                        baud=_baud(mm.group(2), url) if mm.group(2) else DEFAULT_SERIAL_BAUD)
    host, port = _hostport(rest, url)
    if scheme == "udp":
        # MAVSDK udp://:14540 and pymavlink udp:host:port both listen.
        return Endpoint("udpin", host=host or "0.0.0.0", port=port)
    if scheme == "tcp":
        return Endpoint("tcpout", host=host or "127.0.0.1", port=port)
    if scheme in ("udpin", "tcpin"):
        return Endpoint(scheme, host=host or "0.0.0.0", port=port)
    if not host:
        raise LinkError(f"bad MAVLink URL {url!r}: {scheme} needs a host")
    return Endpoint(scheme, host=host, port=port)


def _baud(text: str, url: str) -> int:
    b = int(text)
    if b not in _BAUDS:
        raise LinkError(f"bad MAVLink URL {url!r}: unsupported baud rate {b} "
                        f"(supported: {', '.join(map(str, sorted(_BAUDS)))})")
    return b


OnData = Callable[[bytes, Any], None]


class Transport(ABC):
    """A byte pipe. ``on_data(bytes, source)`` is called for every chunk received."""

    #: True when every chunk is a datagram (parsed on its own), False for byte streams.
    datagram = False

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.on_reset: Callable[[], None] | None = None
        self.bytes_in = 0
        self.bytes_out = 0
        self.write_errors = 0

    @abstractmethod
    async def open(self) -> None:
        """Implemented by each transport."""

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Implemented by each transport."""

    @abstractmethod
    def close(self) -> None:
        """Implemented by each transport."""

    @property
    def connected(self) -> bool:
        return True

    def bind_peer(self, source: Any) -> None:
        """Answer ``source`` from now on (udpin only; a no-op for the other transports)."""
        return

    def _received(self, data: bytes, source: Any = None) -> None:
        self.bytes_in += len(data)
        self.on_data(data, source)

    def _new_stream(self) -> None:
        if self.on_reset is not None:
            self.on_reset()


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:  # type: ignore[override]
        self.owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the other side is not up yet: not an error for us.
        self.owner.write_errors += 1


class UdpTransport(Transport):
    """udpin (listen, answer the bound peer) or udpout (fixed destination)."""

    datagram = True

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        super().__init__(endpoint, on_data)
        self.peer: tuple[str, int] | None = None
        self._t: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        try:
            if ep.kind == "udpin":
                t, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=(ep.host, ep.port))
            else:
                self.peer = (ep.host, ep.port)
                t, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=("0.0.0.0", 0))
        except OSError as exc:
            raise LinkError(f"cannot open {ep}: {exc.strerror or exc}") from exc
        sock = t.get_extra_info("socket")
        if sock is not None:  # keep a burst (a stall of this process) rather than drop it
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
        self._t = t

    def bind_peer(self, source: Any) -> None:
        if self.endpoint.kind != "udpin" or source == self.peer:
            return
        if self.peer is None:
            log.info("%s: answering the autopilot at %s", self.endpoint, source)
        else:
            log.warning("%s: the autopilot now speaks from %s (was %s)", self.endpoint, source, self.peer)
        self.peer = source

    def write(self, data: bytes) -> None:
        if self._t is None or self.peer is None:
            return  # udpin before the autopilot spoke: nowhere to send yet
        try:
            self._t.sendto(data, self.peer)
            self.bytes_out += len(data)
        except OSError:
            self.write_errors += 1

    def close(self) -> None:
        if self._t is not None:
            self._t.close()
            self._t = None

    @property
    def connected(self) -> bool:
        return self._t is not None and self.peer is not None


class SerialTransport(Transport):
    """A serial port or pseudo-terminal, raw 8N1, non-blocking, read via add_reader.

    A device that disappears (USB unplugged, pty closed) is re-opened with back-off.
    """

    def __init__(self, endpoint: Endpoint, on_data: OnData,
                 backoff_s: tuple[float, float] = (0.5, 8.0)) -> None:
        super().__init__(endpoint, on_data)
        self._fd: int | None = None
        self._out = bytearray()
        self._closed = False
        self._backoff = backoff_s
        self._reopen: asyncio.Task[None] | None = None

    def _open_fd(self) -> int:
        fd = os.open(self.endpoint.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            iflag, oflag, cflag, lflag, _ispeed, _ospeed, cc = attrs
            iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                       | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF)
            oflag &= ~termios.OPOST
            lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            speed = _BAUDS.get(self.endpoint.baud, termios.B57600)
            cc[termios.VMIN] = 0
            cc[termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
        except termios.error:
            pass  # not a tty (e.g. a FIFO in tests): raw bytes anyway
        return fd

    async def open(self) -> None:
        try:
            self._fd = self._open_fd()
        except OSError as exc:
            raise LinkError(f"cannot open {self.endpoint}: {exc.strerror or exc}") from exc
        self._new_stream()
        asyncio.get_running_loop().add_reader(self._fd, self._on_readable)

    def _on_readable(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # pty other end closed, or device gone
                self._lost()
                return
            raise
        if not data:
            self._lost()
            return
        self._received(data)

    def _lost(self) -> None:
        log.warning("serial device %s lost; re-opening with back-off", self.endpoint.path)
        self._drop_fd()
        if not self._closed and self._reopen is None:
            self._reopen = asyncio.get_running_loop().create_task(self._reopen_loop())

    async def _reopen_loop(self) -> None:
        delay = self._backoff[0]
        try:
            while not self._closed:
                await asyncio.sleep(delay)
                try:
                    await self.open()
                    log.info("re-opened %s", self.endpoint)
                    return
                except LinkError:
                    delay = min(delay * 2, self._backoff[1])
        finally:
            self._reopen = None

    def _drop_fd(self) -> None:
        if self._fd is not None:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self._fd)
            loop.remove_writer(self._fd)
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
            self._out.clear()

    def write(self, data: bytes) -> None:
        if self._fd is None:
            return
        if self._out:
            self._out += data
            return
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            n = 0
        except OSError:
            self.write_errors += 1
            return
        self.bytes_out += n
        if n < len(data):
            self._out += data[n:]
            asyncio.get_running_loop().add_writer(self._fd, self._flush)

    def _flush(self) -> None:
        if self._fd is None:
            return
        try:
            n = os.write(self._fd, bytes(self._out[:4096]))
        except BlockingIOError:
            return
        except OSError:
            self.write_errors += 1
            self._out.clear()
            n = 0
        self.bytes_out += n
        del self._out[:n]
        if not self._out:
            asyncio.get_running_loop().remove_writer(self._fd)
        if len(self._out) > 1 << 20:  # the other end does not read: drop, never grow forever
            self._out.clear()
            self.write_errors += 1

    def close(self) -> None:
        self._closed = True
        if self._reopen is not None:
            self._reopen.cancel()
        self._drop_fd()

    @property
    def connected(self) -> bool:
        return self._fd is not None


def make_transport(endpoint: Endpoint, on_data: OnData,
                   backoff_s: tuple[float, float] = (0.5, 8.0)) -> Transport:
    if endpoint.kind in ("udpin", "udpout"):
        return UdpTransport(endpoint, on_data)
    if endpoint.kind in ("tcpin", "tcpout"):
        from companion.tcp import TcpTransport

        return TcpTransport(endpoint, on_data, backoff_s)
    if endpoint.kind == "serial":
        return SerialTransport(endpoint, on_data, backoff_s)
    raise LinkError(f"unsupported endpoint kind {endpoint.kind!r}")
