"""The mock autopilot as a TCP client of the companion's ``tcpin`` link (as ArduPilot's SITL
with ``--serial0 tcpclient:HOST:PORT``), and other TCP clients a hostile or unlucky network
brings: a relay between the companion's TCP port and the mock's UDP link, which reconnects
when the companion closes it and can leave its connection half open to reconnect."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .flights import wall_sleep  # retries on wall time: a lock-step loop's own time may stand still


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, owner: TcpAutopilot) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.owner._from_mock(data)


class _Tcp(asyncio.Protocol):
    def __init__(self, owner: TcpAutopilot) -> None:
        self.owner = owner
        self.transport: asyncio.Transport | None = None
        self.abandoned = False

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def data_received(self, data: bytes) -> None:
        if not self.abandoned and self.owner.conn is self:
            self.owner._udp.sendto(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if self.owner.conn is self:
            self.owner.conn = None
            self.owner.closed_by_companion += 1
            self.owner._schedule_reconnect()


class TcpAutopilot:
    """Relays the mock (``udpout://`` URL of its udpin link) to ``tcp://127.0.0.1:port``."""

    def __init__(self, mock_url: str, port: int, reconnect_s: float = 0.2) -> None:
        host, p = mock_url.removeprefix("udpout://").rsplit(":", 1)
        self.mock_addr = (host, int(p))
        self.port = port
        self.reconnect_s = reconnect_s
        self.conn: _Tcp | None = None
        self.connections = 0
        self.closed_by_companion = 0
        self._old: list[_Tcp] = []
        self._closing = False
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._udp, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), remote_addr=self.mock_addr)
        self._udp.sendto(b"")  # the mock's udpin answers whoever spoke
        await self._connect()

    async def _connect(self) -> None:
        loop = asyncio.get_running_loop()
        while not self._closing:
            try:
                _t, proto = await loop.create_connection(lambda: _Tcp(self), "127.0.0.1", self.port)
            except OSError:
                await wall_sleep(self.reconnect_s)
                continue
            self.conn = proto
            self.connections += 1
            # say something at once (as an autopilot's first heartbeat would), so the mock's
            # udpin link knows where to send
            m = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            self._udp.sendto(m.request_data_stream_encode(1, 1, 0, 1, 1).pack(m))
            return

    def _schedule_reconnect(self) -> None:
        if not self._closing and (self._task is None or self._task.done()):
            self._task = asyncio.get_running_loop().create_task(self._reconnect())

    async def _reconnect(self) -> None:
        await wall_sleep(self.reconnect_s)
        await self._connect()

    def _from_mock(self, data: bytes) -> None:
        c = self.conn
        if c is not None and c.transport is not None and not c.transport.is_closing():
            c.transport.write(data)

    async def reconnect_leaving_half_open(self) -> None:
        """As an autopilot that rebooted: its old connection is never closed (the companion's
        end stays open and hears nothing), a new one is made."""
        old = self.conn
        if old is not None:
            old.abandoned = True
            self._old.append(old)
        self.conn = None
        await self._connect()

    def close(self) -> None:
        self._closing = True
        if self._task is not None:
            self._task.cancel()
        for c in [self.conn, *self._old]:
            if c is not None and c.transport is not None:
                with contextlib.suppress(Exception):
                    c.transport.close()
        with contextlib.suppress(Exception):
            self._udp.close()


class FakeClient:
    """Another TCP client of the companion's port: silent, or claiming to be an autopilot
    (``heartbeat_from`` = (system, component), a PX4 heartbeat at ``rate_hz``)."""

    def __init__(self, port: int, heartbeat_from: tuple[int, int] | None = None, rate_hz: float = 1.0) -> None:
        self.port = port
        self.heartbeat_from = heartbeat_from
        self.rate_hz = rate_hz
        self.closed = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self.transport: asyncio.Transport | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        owner = self

        class _P(asyncio.Protocol):
            def connection_lost(self, exc: Exception | None) -> None:
                owner.closed.set()

        self.transport, _ = await loop.create_connection(_P, "127.0.0.1", self.port)
        if self.heartbeat_from is not None:
            self._task = loop.create_task(self._beat())

    async def _beat(self) -> None:
        mav = mavlink2.MAVLink(None, srcSystem=self.heartbeat_from[0], srcComponent=self.heartbeat_from[1])
        while not self.closed.is_set():
            assert self.transport is not None
            self.transport.write(mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                      0, 0, mavlink2.MAV_STATE_STANDBY).pack(mav))
            await asyncio.sleep(1.0 / self.rate_hz)

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self.transport is not None:
            self.transport.close()
