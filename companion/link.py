"""The MAVLink link: pymavlink's generated codec over an asyncio byte transport.

``pymavlink.dialects.v20.ardupilotmega.MAVLink`` is used as an I/O-free codec:
``parse_buffer`` on received bytes, ``*_encode`` + ``pack`` to send. Nothing polls.

    async with MavlinkLink("udpin://0.0.0.0:14540") as link:
        link.send(link.mav.heartbeat_encode(...))
        async for msg in link.messages():
            ...

Every packet in both directions goes to the optional .tlog (after the transport write: a
failing log never delays or stops a packet). Received packets can be forwarded to a ground
station (``forward_url``) and the ground station's packets back to the autopilot. MAVLink 2
signing: :func:`load_signing_key` and ``signing_key=``.

Received bytes go through :class:`~companion.codec.FrameParser`: one parser per stream
(reset when a connection or device re-opens), each UDP datagram on its own. Everything
refused is counted by reason in ``stats`` (:class:`~companion.rejections.Rejections`).
``peer_gate(msg)`` tells which frames come from the autopilot: only a datagram holding
such a frame binds the udpin reply address.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import re
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.codec import FrameParser, SigningCodec
from companion.errors import ConfigError, LinkError
from companion.lockstep import Lockstep
from companion.rejections import Rejections
from companion.tlog import TlogWriter
from companion.transport import Endpoint, Transport, make_transport, parse_url

log = logging.getLogger(__name__)

# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
_SIGNING_EPOCH_S = 1420070400


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key from a file.

    Accepted contents: 64 hex digits, exactly 32 raw bytes, or a passphrase (the key is
    then SHA-256 of the passphrase, as MAVProxy's ``signing setup`` does).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"link.signing_key_file {str(p)!r} cannot be read: {exc.strerror}") from exc
    text = raw.strip()
    if re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text.decode())
    if len(raw) == 32:
        return raw
    if not text:
        raise ConfigError(f"link.signing_key_file {str(p)!r} is empty")
    return hashlib.sha256(text).digest()


class _Sink:
    """File-like object for ``MAVLink.send``: bytes go to the link."""

    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link._write(buf)


class MavlinkLink:
    """One MAVLink connection (async context manager).

    url: link URL (see :mod:`companion.transport`); system_id/component_id: our identity;
    tlog: optional :class:`TlogWriter`; signing_key: 32 bytes to sign outgoing packets
    and reject unsigned incoming ones (except RADIO_STATUS); forward_url: raw forward.
    """

    def __init__(self, url: str | Endpoint, *, system_id: int = 1, component_id: int = 191,
                 tlog: TlogWriter | None = None, signing_key: bytes | None = None,
                 signing_link_id: int = 0, forward_url: str = "",
                 backoff_s: tuple[float, float] = (0.5, 8.0), queue_size: int = 4096) -> None:
        self.endpoint = url if isinstance(url, Endpoint) else parse_url(url)
        self.mav = SigningCodec(_Sink(self), srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.stats = Rejections("MAVLink input", log)
        self._parser = FrameParser(self.mav, self.stats.reject)
        self._stream_parsers: dict[Any, FrameParser] = {}  # TCP: one per connection (tcpin has several)
        self._refused_before = 0  # refused clients of transports closed by a re-open
        self.peer_gate: Callable[[Any], bool] | None = None
        self.tlog = tlog
        self._backoff = backoff_s
        self._transport: Transport | None = None
        self._forward_ep = parse_url(forward_url) if forward_url else None
        self._forward: Transport | None = None
        # Ground-station frames are checked for framing only (the autopilot checks signatures).
        self.gcs_stats = Rejections("ground-station input", log, level=logging.DEBUG)
        self._gcs_parser = FrameParser(SigningCodec(None), self.gcs_stats.reject)
        self._listeners: list[Callable[[Any], None]] = []
        self._queues: list[asyncio.Queue[Any]] = []
        self._queue_size = queue_size
        self.rx_packets = 0
        self.tx_packets = 0
        self.rx_dropped = 0
        self.last_rx_monotonic = 0.0
        self._closed = False
        self.lockstep: Lockstep | None = None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ConfigError(f"MAVLink signing key must be 32 bytes, got {len(signing_key)}")
            s = self.mav.signing
            s.secret_key = signing_key
            s.link_id = signing_link_id
            s.sign_outgoing = True
            s.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100_000)
            # Unsigned packets are rejected, except radio status from a local modem.
            s.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink2.MAVLINK_MSG_ID_RADIO_STATUS

    # --- lifecycle -------------------------------------------------------------------
    def _make_transport(self) -> Transport:
        t = make_transport(self.endpoint, self._on_bytes, self._backoff)
        t.on_reset = self._parser.reset
        if hasattr(t, "on_client_gone"):
            t.on_client_gone = lambda source: self._stream_parsers.pop(source, None)
        return t

    async def open(self) -> None:
        self._transport = self._make_transport()
        await self._transport.open()
        if self._forward_ep is not None:
            self._forward = make_transport(self._forward_ep, self._on_gcs_bytes, self._backoff)
            self._forward.on_reset = self._gcs_parser.reset
            await self._forward.open()
        log.info("MAVLink link open on %s", self.endpoint)

    async def reopen(self) -> None:
        """Close and re-open the transport (after a link loss); raises LinkError on failure.

        Partial input is dropped. The signing streams keep their timestamps: only verified
        frames ever set them (:class:`~companion.codec.SigningCodec`), and keeping them
        refuses replays of frames captured before the loss."""
        if self._transport is not None:
            self._refused_before += int(getattr(self._transport, "refused_clients", 0))
            self._transport.close()
            await asyncio.sleep(0)  # asyncio closes the socket on the next turn: free the port
        self._parser.reset()
        self._stream_parsers.clear()
        self._transport = self._make_transport()
        await self._transport.open()

    def close(self) -> None:
        self._closed = True
        if self.lockstep is not None:
            self.lockstep.detach()
        for t in (self._transport, self._forward):
            if t is not None:
                t.close()
        for q in self._queues:
            with contextlib.suppress(asyncio.QueueFull):
                q.put_nowait(None)

    async def __aenter__(self) -> MavlinkLink:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    @property
    def transport(self) -> Transport | None:
        return self._transport

    @property
    def rx_errors(self) -> int:
        """Received bytes or frames refused, all reasons (``stats`` has them by reason)."""
        return self.stats.total

    # --- receive ---------------------------------------------------------------------
    def add_listener(self, fn: Callable[[Any], None]) -> None:
        """Call ``fn(msg)`` synchronously for every decoded message (keep it cheap)."""
        self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[Any], None]) -> None:
        with contextlib.suppress(ValueError):
            self._listeners.remove(fn)

    async def messages(self) -> AsyncIterator[Any]:
        """Iterate over received messages (each call gets its own bounded queue)."""
        q: asyncio.Queue[Any] = asyncio.Queue(self._queue_size)
        self._queues.append(q)
        try:
            while True:
                m = await q.get()
                if m is None:
                    return
                yield m
        finally:
            self._queues.remove(q)

    @property
    def refused_clients(self) -> int:
        """tcpin: clients not used as the link (refused while the autopilot's connection was
        alive, or closed once another one turned out to be the autopilot), over the whole
        run: re-opening the link (after a link loss) keeps the count."""
        return self._refused_before + int(getattr(self._transport, "refused_clients", 0))

    def _on_bytes(self, data: bytes, source: Any = None) -> None:
        t = self._transport
        if t is not None and t.datagram:
            msgs = self._parser.feed_datagram(data)
        elif source is not None:  # a TCP connection: its own parser (tcpin reads several)
            p = self._stream_parsers.get(source)
            if p is None:
                p = self._stream_parsers[source] = FrameParser(self.mav, self.stats.reject)
            msgs = p.feed(data)
        else:
            msgs = self._parser.feed(data)
        if not msgs:
            return
        if self.lockstep is not None:
            self.lockstep.gate(msgs)  # held until the simulator's step answer (lock-step mode)
        else:
            self._dispatch(msgs)
        if source is not None and t is not None and (
                self.peer_gate is None or any(self.peer_gate(m) for m in msgs)):
            t.bind_peer(source)

    def _dispatch(self, msgs: list[Any]) -> None:
        for m in msgs:
            self.rx_packets += 1
            self.last_rx_monotonic = time.monotonic()
            buf = m.get_msgbuf()
            if self._forward is not None:
                self._forward.write(buf)
            if self.tlog is not None:
                self.tlog.write(buf)
            for fn in self._listeners:
                try:
                    fn(m)
                except Exception as exc:  # a listener bug must not kill the link
                    self.stats.reject("listener_error", f"{m.get_type()}: {type(exc).__name__}: {exc}")
            for q in self._queues:
                try:
                    q.put_nowait(m)
                except asyncio.QueueFull:
                    self.rx_dropped += 1

    def start_lockstep(self, expect: Callable[[], tuple[int, int] | None] | None = None,
                       on_end: Callable[[str], None] | None = None) -> Lockstep:
        """Lock-step mission time with the simulator at the other end (``sitl_mock --lockstep``):
        see :mod:`companion.lockstep`. Needs the :class:`~companion.lockstep.LockstepLoop`.
        ``expect()``: the autopilot's (system, component) once known (only its answers count);
        ``on_end(reason)``: lock-step has ended (refused, wrong answers, silence)."""
        ls = Lockstep(asyncio.get_running_loop(),
                      send=lambda t_ns: self.send(self.mav.timesync_encode(0, t_ns)),
                      dispatch=self._dispatch, expect=expect, on_end=on_end)
        self.lockstep = ls
        ls.attach()
        return ls

    def _on_gcs_bytes(self, data: bytes, source: Any = None) -> None:
        """Ground-station frames: passed on to the autopilot and logged (junk is dropped)."""
        fwd = self._forward
        msgs = (self._gcs_parser.feed_datagram(data) if fwd is not None and fwd.datagram
                else self._gcs_parser.feed(data))
        for m in msgs:
            buf = m.get_msgbuf()
            if self._transport is not None:
                self._transport.write(buf)
            if self.tlog is not None:
                self.tlog.write(buf)
        if msgs and source is not None and fwd is not None:
            fwd.bind_peer(source)  # a udpin forward answers the ground station that spoke

    # --- send ------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Pack (and sign) one message and write it; never blocks."""
        self.mav.send(msg)

    def _write(self, buf: bytes) -> None:
        self.tx_packets += 1
        if self._transport is not None:
            self._transport.write(buf)
        elif not self._closed:
            raise LinkError("MAVLink link is not open")
        if self.tlog is not None:
            self.tlog.write(buf)  # never raises: a failing log is reported by the writer
