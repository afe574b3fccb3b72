"""TCP for MAVLink: tcpout (a client that reconnects) and tcpin (a server that keeps every
client until one turns out to be the autopilot). See :class:`TcpTransport` and
:mod:`companion.transport` for the URLs and the other transports."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from companion.errors import LinkError
from companion.transport import Endpoint, OnData, Transport

log = logging.getLogger("companion.transport")

# tcpin: clients kept at once before one is the autopilot (the oldest is dropped for a newer)
MAX_TCP_CLIENTS = 4


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, owner: TcpTransport) -> None:
        self.owner = owner
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        self.owner._attach(self)

    def data_received(self, data: bytes) -> None:
        if self.owner.accepts(self):  # never bytes of a replaced or refused connection
            self.owner._received(data, self)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._detach(self)


def _peername(p: _StreamProtocol | None) -> Any:
    return p.transport.get_extra_info("peername") if p is not None and p.transport is not None else None


class TcpTransport(Transport):
    """tcpout (client, reconnects with back-off) or tcpin (server).

    tcpin keeps every client connected (up to :data:`MAX_TCP_CLIENTS`, the oldest dropped
    first), reads each on its own (``source`` = its connection) and writes to all of them,
    until one has carried the autopilot's frames (:meth:`bind_peer`): that one is the link
    until it closes, the others are closed, and newer clients are refused while it lives. A
    client that never sends the autopilot's frames (silent, or claiming to be another
    system) so never holds the link. Every client not used is counted (``refused_clients``)."""

    def __init__(self, endpoint: Endpoint, on_data: OnData,
                 backoff_s: tuple[float, float] = (0.5, 8.0)) -> None:
        super().__init__(endpoint, on_data)
        self._proto: _StreamProtocol | None = None  # tcpout: the connection; tcpin: the bound one
        self._clients: list[_StreamProtocol] = []  # tcpin: connected, not yet bound
        self._server: asyncio.Server | None = None
        self._reconnect: asyncio.Task[None] | None = None
        self._closed = False
        self._backoff = backoff_s
        self._bound: _StreamProtocol | None = None  # tcpin: the autopilot's connection
        self.refused_clients = 0
        self.on_client_gone: Callable[[Any], None] | None = None

    def _alive(self, p: _StreamProtocol | None) -> bool:
        return p is not None and p.transport is not None and not p.transport.is_closing()

    def _refuse(self, p: _StreamProtocol, why: str) -> None:
        self.refused_clients += 1
        log.warning("%s: client %s refused: %s", self.endpoint, _peername(p), why)
        if p.transport is not None:
            p.transport.close()

    def _attach(self, p: _StreamProtocol) -> None:
        if self.endpoint.kind != "tcpin":
            self._proto = p
            self._new_stream()
            return
        if self._alive(self._bound):
            # the autopilot's connection is alive; a newer client does not take over
            self._refuse(p, f"the autopilot is connected from {_peername(self._bound)}")
            return
        self._clients = [q for q in self._clients if self._alive(q)]
        if len(self._clients) >= MAX_TCP_CLIENTS:
            self._refuse(self._clients.pop(0), "too many clients, none of them the autopilot yet")
        self._clients.append(p)
        self._proto = self._proto if self._alive(self._proto) else p
        self._new_stream()

    def accepts(self, p: _StreamProtocol) -> bool:
        """Bytes of this connection are read (never those of a replaced or refused one)."""
        if self.endpoint.kind != "tcpin":
            return p is self._proto
        return p is self._bound if self._bound is not None else p in self._clients

    def bind_peer(self, source: Any) -> None:
        """tcpin: the connection that carried the autopilot's frames stays the link until it
        closes; the other clients are closed."""
        if self.endpoint.kind != "tcpin" or source is self._bound or source not in self._clients:
            return
        self._bound = self._proto = source
        log.info("%s: the autopilot is the client %s", self.endpoint, _peername(source))
        for q in self._clients:
            if q is not source:
                self._refuse(q, "it is not the autopilot")
        self._clients = []

    def _detach(self, p: _StreamProtocol) -> None:
        if self.on_client_gone is not None:
            self.on_client_gone(p)
        if self.endpoint.kind == "tcpin":
            if p in self._clients:
                self._clients.remove(p)
            if p is self._bound:
                self._bound = None
            if self._proto is p:
                self._proto = self._clients[-1] if self._clients else None
            return
        if self._proto is p:
            self._proto = None
            if not self._closed:
                self._reconnect = asyncio.get_running_loop().create_task(self._reconnect_loop())

    async def _connect_once(self) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_connection(lambda: _StreamProtocol(self), self.endpoint.host, self.endpoint.port)

    async def _reconnect_loop(self) -> None:
        delay = self._backoff[0]
        while not self._closed and self._proto is None:
            await asyncio.sleep(delay)
            try:
                await self._connect_once()
                log.info("reconnected to %s", self.endpoint)
            except OSError:
                delay = min(delay * 2, self._backoff[1])

    async def open(self) -> None:
        ep = self.endpoint
        try:
            if ep.kind == "tcpin":
                self._server = await asyncio.get_running_loop().create_server(
                    lambda: _StreamProtocol(self), ep.host, ep.port)
            else:
                await self._connect_once()
        except OSError as exc:
            raise LinkError(f"cannot open {ep}: {exc.strerror or exc}") from exc

    def write(self, data: bytes) -> None:
        if self.endpoint.kind == "tcpin" and self._bound is None:
            targets = [q for q in self._clients if self._alive(q)]  # the autopilot is one of them
        else:
            targets = [self._proto] if self._proto is not None and self._alive(self._proto) else []
        for p in targets:
            assert p.transport is not None
            p.transport.write(data)
        if targets:
            self.bytes_out += len(data)

    def close(self) -> None:
        self._closed = True
        if self._reconnect is not None:
            self._reconnect.cancel()
        for p in {*self._clients, self._proto, self._bound} - {None}:
            if p is not None and p.transport is not None:
                p.transport.close()
        if self._server is not None:
            self._server.close()

    @property
    def connected(self) -> bool:
        return self._alive(self._proto) or any(self._alive(q) for q in self._clients)
