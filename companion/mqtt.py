"""MQTT telemetry out and user reports in (aiomqtt).

Topics (``<prefix>`` = ``mqtt.topic_prefix``, default ``uavvlc``; ``<sysid>`` = the
vehicle's MAVLink system id):

- ``<prefix>/<sysid>/state``  vehicle state at ``mqtt.state_rate_hz`` (QoS ``mqtt.qos``)
- ``<prefix>/<sysid>/slot``   one message per slot (allocation summary and metrics)
- ``<prefix>/<sysid>/status`` ``online`` / ``offline``, retained, QoS 1; ``offline`` is
  also the last will, so a crashed companion shows as offline
- ``<prefix>/<sysid>/reports`` (subscribed) user reports, see :mod:`companion.users`

The flight loop only calls :meth:`MqttTelemetry.publish` which never blocks: messages go
to a bounded queue; when it is full the oldest is dropped (counted). The connection task
reconnects with exponential back-off, so a broker outage never stalls the flight.

Nothing the broker can keep is lost to an outage (MQTT 3.1.1 sessions, section 3.1.2.4):

- state, slot and event messages are published with QoS 1 (``mqtt.qos``) and leave the
  queue only when the broker has acknowledged them (PUBACK), so one written into a
  connection that then dies is sent again on the next one (at least once: a duplicate is
  possible, a loss is not); while disconnected they wait in the bounded queue;
- the companion connects with a persistent session (``clean_session = false``,
  ``mqtt.persistent_session``) under a stable client id (``uavvlc-<sysid>``): the broker
  keeps its subscription to the reports and queues the QoS 1 reports that arrive while it
  is away [MQTT-3.1.2-4, -5], delivering them on reconnection (they are then judged like
  any report: too old ones are dropped as ``stale``);
- reports received but not yet handled when a connection ends are kept (one inbox for all
  connections, bounded, oldest dropped and counted).

A retained report is refused (``reports_retained``): the broker sends a retained message
to a new subscriber from its store, not live [MQTT-3.3.1-8, -9], so it is another flight's (or
anyone's) old message, not a user's current measurement.

TLS (``mqtt.tls``): the broker's certificate is verified against ``tls_ca_file`` (or the
system's CAs) and its host name; ``tls_cert_file``/``tls_key_file`` give a client
certificate. ``username`` with ``password`` or ``password_file`` log in; the password is
never logged or printed. A report the handler refuses is counted by reason by the handler
(:class:`~companion.users.ReportStore`); one it fails on is counted here as
``reports_failed``, logged in one line at most once a second.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections import deque
from collections.abc import Callable
from typing import Any, cast

from companion.config import MqttConfig
from companion.errors import CompanionError
from companion.records import _jsonable
from companion.rejections import Rejections

log = logging.getLogger(__name__)


#: reports received and not yet handled, kept across reconnections (oldest dropped beyond)
INBOX_SIZE = 1000
#: a message larger than this is dropped on arrival (a report is at most 4 KiB,
#: companion.users): 1000 queued hostile 20 MB payloads would be 20 GB
INBOX_MAX_PAYLOAD = 64 * 1024


class _Inbox(asyncio.Queue):  # type: ignore[type-arg]
    """aiomqtt's incoming queue, one for every connection: full, it drops the oldest; a
    message too large to be a report is dropped at once (both counted)."""

    def __init__(self, maxsize: int = INBOX_SIZE) -> None:
        super().__init__(maxsize)
        self.dropped = 0
        self.oversize = 0

    def put_nowait(self, item: Any) -> None:
        payload = getattr(item, "payload", None)
        if isinstance(payload, bytes | bytearray | str) and len(payload) > INBOX_MAX_PAYLOAD:
            self.oversize += 1
            return
        if self.full():
            self.get_nowait()
            self.dropped += 1
        super().put_nowait(item)


class _ClientLog(logging.Handler):
    """What paho-mqtt logs about a failing connection (a TLS alert, a reset), kept to be
    said in the companion's own one line per failed attempt instead of a second line."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.last = ""
        # outside the logging tree: nothing reaches the root logger's handlers
        self.logger = logging.Logger(f"{__name__}.client", logging.WARNING)
        self.logger.addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        self.last = record.getMessage().splitlines()[0][:200] if record.getMessage() else ""

    def take(self) -> str:
        text, self.last = self.last, ""
        return f"; {text}" if text else ""


class MqttTelemetry:
    """Publisher (+ optional report subscriber) with a bounded queue and reconnects."""

    def __init__(self, cfg: MqttConfig, sysid: int,
                 on_report: Callable[[bytes], None] | None = None) -> None:
        self.cfg = cfg
        self.sysid = sysid
        self.base = f"{cfg.topic_prefix}/{sysid}"
        self.reports_topic = cfg.reports_topic or f"{self.base}/reports"
        self.on_report = on_report
        self._queue: deque[tuple[str, bytes, int, bool]] = deque(maxlen=cfg.queue_size)
        self._wake = asyncio.Event()
        self.published = 0
        self.dropped = 0
        self.connects = 0
        self.connect_failures = 0
        self.reports_received = 0
        self.reports_retained = 0
        self.report_failures = Rejections("user report", log)
        self.connected = False
        self._inbox = _Inbox()
        self._client_log = _ClientLog()
        self._dropping = False  # the queue is full (logged once until it drains)
        self._stopping = False

    def publish(self, sub_topic: str, payload: Any, *, qos: int | None = None,
                retain: bool = False) -> None:
        """Queue one message (dict -> JSON); never blocks, drops the oldest when full."""
        data = payload if isinstance(payload, bytes) else json.dumps(
            _jsonable(payload), separators=(",", ":")).encode()
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
            if not self._dropping:
                self._dropping = True
                log.warning("MQTT: %d messages waiting for the broker: the oldest are dropped (counted "
                            "in mqtt.dropped)", len(self._queue))
        self._queue.append((f"{self.base}/{sub_topic}", data,
                            self.cfg.qos if qos is None else qos, retain))
        self._wake.set()

    def stats(self) -> dict[str, int]:
        return {"published": self.published, "dropped": self.dropped, "connects": self.connects,
                "connect_failures": self.connect_failures, "reports_received": self.reports_received,
                "reports_failed": self.report_failures.total, "reports_retained": self.reports_retained,
                "reports_dropped": self._inbox.dropped, "reports_oversize": self._inbox.oversize,
                "queued": len(self._queue)}

    def _client_args(self) -> dict[str, Any]:
        import ssl

        import aiomqtt

        cfg = self.cfg
        args: dict[str, Any] = {"username": cfg.username or None, "password": cfg.secret() or None}
        if cfg.tls:
            ctx = ssl.create_default_context(cafile=cfg.tls_ca_file or None)
            if cfg.tls_cert_file:
                ctx.load_cert_chain(cfg.tls_cert_file, cfg.tls_key_file or None)
            args["tls_context"] = ctx
        args["will"] = aiomqtt.Will(f"{self.base}/status", b"offline", qos=1, retain=True)
        # MQTT 3.1.1 with clean_session false: the broker keeps the subscription and queues
        # QoS 1 reports while we are away (v5 would also need a Session Expiry Interval)
        args["protocol"] = aiomqtt.ProtocolVersion.V311
        args["clean_session"] = not cfg.persistent_session
        # one inbox for every connection: what arrived and was acknowledged is not lost with it
        args["queue_type"] = cast(Any, lambda maxsize=0: self._inbox)
        args["logger"] = self._client_log.logger
        return args

    async def run(self) -> None:
        """Connect, publish, receive; reconnect with back-off forever (until cancelled)."""
        import aiomqtt

        delay = self.cfg.reconnect_backoff_min_s
        while not self._stopping:
            try:
                client = aiomqtt.Client(
                    self.cfg.host, self.cfg.port, identifier=self.cfg.client_id or f"uavvlc-{self.sysid}",
                    keepalive=self.cfg.keepalive_s, timeout=5.0, **self._client_args())
            except (OSError, ValueError, CompanionError) as exc:  # e.g. a key file gone since start-up
                self.connect_failures += 1
                log.warning("MQTT client cannot be set up (%s); retry in %.1f s", exc, delay)
                await asyncio.sleep(delay)
                delay = min(delay * 2, self.cfg.reconnect_backoff_max_s)
                continue
            try:
                async with client:
                    self.connected = True
                    self.connects += 1
                    delay = self.cfg.reconnect_backoff_min_s
                    log.info("MQTT connected to %s:%d", self.cfg.host, self.cfg.port)
                    await client.publish(f"{self.base}/status", b"online", qos=1, retain=True)
                    if self.on_report is not None:
                        await client.subscribe(self.reports_topic, qos=1)
                    async with asyncio.TaskGroup() as tg:
                        tg.create_task(self._pump(client))
                        # also notices a lost connection while there is nothing to publish
                        tg.create_task(self._receive(client))
            except* aiomqtt.MqttError as eg:  # refused login, time-out, lost connection
                self.connect_failures += 1
                log.warning("MQTT broker %s:%d unavailable or lost (%s%s); retry in %.1f s",
                            self.cfg.host, self.cfg.port, eg.exceptions[0], self._client_log.take(), delay)
            except* (OSError, ValueError) as eg:  # TLS handshake, refused connection ...
                self.connect_failures += 1
                log.warning("MQTT connection to %s:%d failed (%s: %s%s); retry in %.1f s", self.cfg.host,
                            self.cfg.port, type(eg.exceptions[0]).__name__, eg.exceptions[0],
                            self._client_log.take(), delay)
            except* Exception:  # never let telemetry take the flight down
                self.connect_failures += 1
                log.exception("MQTT task failed; retry in %.1f s", delay)
            finally:
                self.connected = False
            await asyncio.sleep(delay)
            delay = min(delay * 2, self.cfg.reconnect_backoff_max_s)

    async def _pump(self, client: Any) -> None:
        while True:
            while self._queue:
                topic, data, qos, retain = self._queue[0]
                await client.publish(topic, data, qos=qos, retain=retain)
                self._queue.popleft()  # acknowledged (QoS 1): only now out of the queue
                self.published += 1
                self._dropping = False
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    # cancelled, but aiomqtt's publish (asyncio.wait_for) returned instead of
                    # raising: Python 3.11 loses such a cancellation (CPython gh-86296)
                    raise asyncio.CancelledError
            self._wake.clear()
            await self._wake.wait()

    async def _receive(self, client: Any) -> None:
        async for message in client.messages:
            if self.on_report is None:
                continue
            self.reports_received += 1
            if message.retain:  # from the broker's store, not live: someone's old report
                self.reports_retained += 1
                continue
            p = message.payload
            payload = bytes(p) if isinstance(p, bytes | bytearray) else str(p).encode()
            try:
                self.on_report(payload)
            except Exception as exc:  # a report handler bug must not end telemetry
                self.report_failures.reject(type(exc).__name__, str(exc)[:120])

    async def close(self, timeout_s: float = 2.0) -> None:
        """Best effort: queue a retained ``offline`` and wait (bounded) until it is sent."""
        self.publish("status", b"offline", qos=1, retain=True)
        self._stopping = True
        if not self.connected:
            return
        try:
            async with asyncio.timeout(timeout_s):
                while self._queue and self.connected:
                    await asyncio.sleep(0.02)
        except TimeoutError:
            log.warning("MQTT: %d messages not sent at shutdown", len(self._queue))
