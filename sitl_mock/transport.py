"""Byte transports of the mock on asyncio: UDP (out/in), TCP server, serial, pseudo-terminal, memory.

A link delivers raw bytes with a peer key to a callback and sends bytes to its peers; MAVLink
framing is the caller's business. URLs name the mock's own end:

``udpout://HOST:PORT``  send to HOST:PORT (from an ephemeral port); accept whatever comes back
``udpin://HOST:PORT``   listen on HOST:PORT; send to every address heard from
``tcpin://HOST:PORT``   listen for TCP clients; send to every connected client
``serial:///dev/X:BAUD`` a serial device, raw 8N1
``pty``                 a new pseudo-terminal; its slave path is :attr:`Link.url` (``pty:/dev/pts/N``)
``memory``              in-process (tests): :meth:`MemoryLink.feed` in, :attr:`MemoryLink.outbox` out
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import termios
import tty
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

#: callback(link, data, peer_key)
OnBytes = Callable[["Link", bytes, Any], None]

_BAUD = {
    9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400, 57600: termios.B57600,
    115200: termios.B115200, 230400: termios.B230400, 460800: getattr(termios, "B460800", termios.B230400),
    921600: getattr(termios, "B921600", termios.B230400),
}


class LinkError(ValueError):
    """A link URL that cannot be parsed or opened."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link URL."""

    scheme: str  # udpout | udpin | tcpin | serial | pty | memory
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_url(url: str) -> LinkUrl:
    """Parse a link URL; a bad one is a one-line :class:`LinkError`."""
    if url in ("pty", "pty://"):
        return LinkUrl("pty")
    if url in ("memory", "memory://"):
        return LinkUrl("memory")
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise LinkError(f"bad link URL {url!r}: expected SCHEME://..., e.g. udpout://127.0.0.1:14540")
    if scheme in ("udpout", "udpin", "tcpin"):
        host, colon, port_s = rest.rpartition(":")
        if not colon or not host:
            raise LinkError(f"bad link URL {url!r}: expected {scheme}://HOST:PORT")
        try:
            port = int(port_s)
        except ValueError:
            raise LinkError(f"bad link URL {url!r}: port {port_s!r} is not a number") from None
        if not 0 <= port <= 65535 or (scheme == "udpout" and port == 0):
            raise LinkError(f"bad link URL {url!r}: port {port} out of range")
        return LinkUrl(scheme, host=host.strip("[]"), port=port)
    if scheme == "serial":
        dev, colon, baud_s = rest.rpartition(":")
        if not colon or not dev:
            dev, baud_s = rest, "57600"
        try:
            baud = int(baud_s)
        except ValueError:
            raise LinkError(f"bad link URL {url!r}: baud {baud_s!r} is not a number") from None
        if baud not in _BAUD:
            raise LinkError(f"bad link URL {url!r}: unsupported baud {baud} (one of {sorted(_BAUD)})")
        return LinkUrl("serial", device=dev, baud=baud)
    raise LinkError(f"bad link URL {url!r}: unknown scheme {scheme!r} (udpout, udpin, tcpin, serial, pty)")


class Link(ABC):
    """Base class: one transport with zero or more peers."""

    def __init__(self, spec: LinkUrl, on_bytes: OnBytes) -> None:
        self.spec = spec
        self._on_bytes = on_bytes
        self.url = ""
        self.tx_bytes = 0
        self.rx_bytes = 0
        self.tx_dropped = 0

    @abstractmethod
    async def open(self) -> None:
        """Implemented by each transport."""

    @abstractmethod
    def send(self, data: bytes) -> None:
        """Implemented by each transport."""

    @abstractmethod
    async def close(self) -> None:
        """Implemented by each transport."""

    def _deliver(self, data: bytes, peer: Any) -> None:
        self.rx_bytes += len(data)
        self._on_bytes(self, data, peer)


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, link: _UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when no client listens yet: normal for udpout
        log.debug("udp %s: %s", self.link.url, exc)


class _UdpLink(Link):
    def __init__(self, spec: LinkUrl, on_bytes: OnBytes) -> None:
        super().__init__(spec, on_bytes)
        self._transport: asyncio.DatagramTransport | None = None
        self._peers: dict[Any, None] = {}

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        s = self.spec
        try:
            if s.scheme == "udpin":
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self), local_addr=(s.host, s.port))
                port = transport.get_extra_info("sockname")[1]
                self.url = f"udpin://{s.host}:{port}"
            else:
                # resolve once (a host name in every sendto would be a blocking lookup)
                infos = await loop.getaddrinfo(s.host, s.port, type=socket.SOCK_DGRAM)
                family, _, _, _, addr = infos[0]
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagram(self),
                    local_addr=("::" if family == socket.AF_INET6 else "0.0.0.0", 0), family=family)
                self._peers[addr] = None
                self.url = f"udpout://{s.host}:{s.port}"
        except OSError as exc:
            raise LinkError(f"cannot open {s.scheme}://{s.host}:{s.port}: {exc}") from exc
        self._transport = transport

    def _received(self, data: bytes, addr: Any) -> None:
        if self.spec.scheme == "udpin" and addr not in self._peers:
            self._peers[addr] = None
        self._deliver(data, addr)

    def send(self, data: bytes) -> None:
        if self._transport is None or self._transport.is_closing():
            return
        for addr in self._peers:
            try:
                self._transport.sendto(data, addr)
                self.tx_bytes += len(data)
            except OSError:
                self.tx_dropped += 1

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class _TcpLink(Link):
    def __init__(self, spec: LinkUrl, on_bytes: OnBytes) -> None:
        super().__init__(spec, on_bytes)
        self._server: asyncio.base_events.Server | None = None
        self._writers: dict[int, asyncio.StreamWriter] = {}
        self._next_id = 0

    async def open(self) -> None:
        try:
            self._server = await asyncio.start_server(self._client, self.spec.host, self.spec.port)
        except OSError as exc:
            raise LinkError(f"cannot listen on tcpin://{self.spec.host}:{self.spec.port}: {exc}") from exc
        port = self._server.sockets[0].getsockname()[1]
        self.url = f"tcpin://{self.spec.host}:{port}"

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        cid = self._next_id
        self._next_id += 1
        self._writers[cid] = writer
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                self._deliver(data, ("tcp", cid))
        except (ConnectionError, OSError):
            pass
        finally:
            self._writers.pop(cid, None)
            writer.close()

    def send(self, data: bytes) -> None:
        for cid, w in list(self._writers.items()):
            if w.is_closing():
                self._writers.pop(cid, None)
                continue
            if w.transport.get_write_buffer_size() > 1 << 20:
                self.tx_dropped += 1  # a client that does not read: drop rather than grow
                continue
            w.write(data)
            self.tx_bytes += len(data)

    async def close(self) -> None:
        for w in list(self._writers.values()):
            w.close()
        self._writers.clear()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
            self._server = None


class _FdLink(Link):
    """Serial device or pseudo-terminal: a non-blocking file descriptor on the event loop."""

    def __init__(self, spec: LinkUrl, on_bytes: OnBytes) -> None:
        super().__init__(spec, on_bytes)
        self._fd: int | None = None
        self._slave_fd: int | None = None
        self.pty_path = ""

    async def open(self) -> None:
        if self.spec.scheme == "pty":
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line discipline: a clean byte pipe
            self.pty_path = os.ttyname(slave)
            self._slave_fd = slave  # kept open so the master never reads EIO between clients
            fd = master
            self.url = f"pty:{self.pty_path}"
        else:
            try:
                fd = os.open(self.spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError as exc:
                raise LinkError(f"cannot open serial device {self.spec.device}: {exc}") from exc
            try:
                tty.setraw(fd)
                attrs = termios.tcgetattr(fd)
                attrs[4] = attrs[5] = _BAUD[self.spec.baud]
                termios.tcsetattr(fd, termios.TCSANOW, attrs)
            except termios.error as exc:
                os.close(fd)
                raise LinkError(f"{self.spec.device} is not a serial port: {exc}") from exc
            self.url = f"serial://{self.spec.device}:{self.spec.baud}"
        os.set_blocking(fd, False)
        self._fd = fd
        asyncio.get_running_loop().add_reader(fd, self._readable)

    def _readable(self) -> None:
        if self._fd is None:
            return
        try:
            data = os.read(self._fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO on a pty without a client: nothing to read
        if data:
            self._deliver(data, "fd")

    def send(self, data: bytes) -> None:
        if self._fd is None:
            return
        try:
            n = os.write(self._fd, data)
            self.tx_bytes += n
            if n < len(data):
                self.tx_dropped += 1
        except (BlockingIOError, InterruptedError):
            self.tx_dropped += 1  # nobody reads the other end: drop like a radio would
        except OSError:
            self.tx_dropped += 1

    async def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None
        if self._slave_fd is not None:
            os.close(self._slave_fd)
            self._slave_fd = None


class MemoryLink(Link):
    """In-process link for deterministic tests: :meth:`feed` delivers at once, sends go to :attr:`outbox`."""

    def __init__(self, spec: LinkUrl, on_bytes: OnBytes) -> None:
        super().__init__(spec, on_bytes)
        self.outbox: list[bytes] = []
        self.url = "memory"

    async def open(self) -> None:
        return None

    def feed(self, data: bytes) -> None:
        """Hand ``data`` to the mock as if received from the single peer."""
        self._deliver(bytes(data), "memory")

    def send(self, data: bytes) -> None:
        self.outbox.append(bytes(data))
        self.tx_bytes += len(data)

    def drain(self) -> bytes:
        """All bytes sent since the last call."""
        out = b"".join(self.outbox)
        self.outbox.clear()
        return out

    async def close(self) -> None:
        return None


def make_link(url: str, on_bytes: OnBytes) -> Link:
    """Build (not open) the link for ``url``."""
    spec = parse_url(url)
    if spec.scheme in ("udpout", "udpin"):
        return _UdpLink(spec, on_bytes)
    if spec.scheme == "tcpin":
        return _TcpLink(spec, on_bytes)
    if spec.scheme in ("serial", "pty"):
        return _FdLink(spec, on_bytes)
    return MemoryLink(spec, on_bytes)
