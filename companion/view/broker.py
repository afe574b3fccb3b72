"""The companion's MQTT topics as a source for the view (subscribe only).

``uav-vlc view mqtt://HOST[:PORT][/PREFIX[/SYSID]]`` (``mqtts://`` for TLS) subscribes to
``<prefix>/<sysid>/+`` and reads what ``fly`` publishes (:mod:`companion.mqtt`): ``state``
(vehicle and link health, ``mqtt.state_rate_hz``), ``slot`` (one per slot), ``event``,
``status`` (retained ``online`` / ``offline``, the last will) and ``mission`` (retained: sizes,
R_min, the box). Without a system id it locks onto the first vehicle heard (others are
counted, not shown). The client never publishes: no will, no message.

Every payload is checked: not JSON, not an object, over :data:`MAX_PAYLOAD` bytes (dropped on
arrival), without a usable time, from another vehicle: skipped and counted by reason, never an
error; the messages not yet read hold at most :data:`MAX_QUEUED_BYTES` (the oldest dropped). A
broker that goes away (restart, network) is retried with back-off; the page says so.
Messages carry mission time (``t_s``); a time more than :data:`NEW_FLIGHT_S` behind the
newest, or a ``start`` event, begins a new flight in the model.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import ssl
import time
from typing import Any, cast
from urllib.parse import urlsplit

from companion.view.model import FlightModel, num

log = logging.getLogger(__name__)

MAX_PAYLOAD = 256 * 1024
#: what the messages waiting to be read may hold together [bytes]: beyond it the oldest go
#: (a flood cannot grow the view's memory; 10 000 queued 256 KiB payloads would be 2.5 GB)
MAX_QUEUED_BYTES = 16 * 1024 * 1024
NEW_FLIGHT_S = 5.0
SUBTOPICS = frozenset({"state", "slot", "event", "status", "mission"})
#: connected but nothing heard for this long [wall s]: "waiting for the companion"
QUIET_S = 5.0


def parse_url(url: str) -> tuple[str, int, bool, str, int | None]:
    """(host, port, tls, prefix, sysid or None) of ``mqtt[s]://host[:port][/prefix[/sysid]]``;
    ValueError naming what is wrong."""
    u = urlsplit(url)
    if u.fragment or u.query or "#" in url or "+" in u.path:
        raise ValueError(f"{url!r}: no MQTT wildcards, query or fragment in the URL")
    if u.scheme not in ("mqtt", "mqtts"):
        raise ValueError(f"{url!r}: expected mqtt://HOST[:PORT][/PREFIX[/SYSID]] or mqtts://...")
    if not u.hostname:
        raise ValueError(f"{url!r}: no broker host")
    try:
        port = u.port or (8883 if u.scheme == "mqtts" else 1883)
    except ValueError:
        raise ValueError(f"{url!r}: the port must be a number in 1..65535") from None
    parts = [p for p in u.path.split("/") if p]
    if len(parts) > 2:
        raise ValueError(f"{url!r}: expected at most /PREFIX/SYSID after the host")
    prefix = parts[0] if parts else "uavvlc"
    if any(c in prefix for c in "+#"):
        raise ValueError(f"{url!r}: the topic prefix {prefix!r} may not hold MQTT wildcards")
    sysid = None
    if len(parts) == 2:
        if not parts[1].isdigit() or not 0 < int(parts[1]) < 256:
            raise ValueError(f"{url!r}: the system id must be a number in 1..255, got {parts[1]!r}")
        sysid = int(parts[1])
    return u.hostname, port, u.scheme == "mqtts", prefix, sysid


class _Inbox(asyncio.Queue):  # type: ignore[type-arg]
    """aiomqtt's incoming queue: a payload over :data:`MAX_PAYLOAD` is dropped on arrival,
    and the queue holds at most ``max_bytes`` of payloads (the oldest dropped beyond); both
    are counted in the model's skipped messages."""

    def __init__(self, model: FlightModel, max_bytes: int = MAX_QUEUED_BYTES) -> None:
        super().__init__(0)
        self.model, self.max_bytes, self.bytes = model, max_bytes, 0

    @staticmethod
    def _size(item: Any) -> int:
        payload = getattr(item, "payload", None)
        return len(payload) if isinstance(payload, bytes | bytearray | str) else 0

    def put_nowait(self, item: Any) -> None:
        n = self._size(item)
        if n > MAX_PAYLOAD:
            self.model.skip("mqtt", "over 256 KiB (dropped on arrival)")
            return
        while self.bytes + n > self.max_bytes and not self.empty():
            self.get_nowait()
            self.model.skip("mqtt", "dropped: the view fell behind")
        self.bytes += n
        super().put_nowait(item)

    def get_nowait(self) -> Any:
        item = super().get_nowait()
        self.bytes -= self._size(item)
        return item


class BrokerSource:
    """Subscribes to one vehicle's topics and feeds a :class:`FlightModel` (:meth:`run`)."""

    kind = "mqtt"
    delay_s = 0.0

    def __init__(self, url: str, model: FlightModel, *, username: str = "", password: str = "",
                 ca_file: str = "", backoff_s: tuple[float, float] = (0.5, 5.0)) -> None:
        self.host, self.port, self.tls, self.prefix, self.sysid = parse_url(url)
        self.model = model
        self.username, self.password, self.ca_file = username, password, ca_file
        self.backoff_s = backoff_s
        self.status, self.detail = "connecting", f"connecting to the broker {self.host}:{self.port}"
        self.connects = 0
        self.failures = 0
        self.received = 0
        self.last_message = 0.0  # wall
        self.down_since: float | None = None

    @property
    def name(self) -> str:
        return (f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}/{self.prefix}/"
                f"{self.sysid if self.sysid is not None else '+'}")

    @property
    def live(self) -> bool:
        return self.status == "live"

    def poll(self, now_wall: float | None = None) -> None:
        """Status from the traffic (messages come in by themselves)."""
        now = time.time() if now_wall is None else now_wall
        if self.status in ("live", "quiet") and self.connects:
            if self.model.companion_status == "offline":
                self.status, self.detail = "ended", "the companion is offline (its last message, or its last will)"
            elif now - self.last_message > QUIET_S:
                self.status = "quiet"
                self.detail = f"connected; nothing from the companion for {now - self.last_message:.0f} s"
            else:
                self.status, self.detail = "live", ""
        elif self.status == "ended" and self.model.companion_status == "online":
            self.status, self.detail = "live", ""

    def display_time(self, now_wall: float | None = None) -> float | None:
        t = self.model.t_last
        return t if t > float("-inf") else None

    # --- connection ------------------------------------------------------------------
    def _client(self) -> Any:
        import aiomqtt

        tls = None
        if self.tls:
            tls = ssl.create_default_context(cafile=self.ca_file or None)
        inbox = _Inbox(self.model)  # one per connection, as aiomqtt's own
        return aiomqtt.Client(self.host, self.port, identifier=f"uavvlc-view-{secrets.token_hex(4)}",
                              username=self.username or None, password=self.password or None,
                              tls_context=tls, keepalive=10, timeout=5.0, clean_session=True,
                              queue_type=cast(Any, lambda maxsize=0: inbox))

    async def run(self) -> None:
        """Connect, subscribe, read; on any failure retry with back-off, for ever."""
        import aiomqtt

        delay = self.backoff_s[0]
        topic = f"{self.prefix}/{self.sysid if self.sysid is not None else '+'}/+"
        while True:
            try:
                async with self._client() as client:
                    await client.subscribe(topic, qos=0)
                    self.connects += 1
                    self.down_since = None
                    delay = self.backoff_s[0]
                    self.last_message = time.time()
                    self.status, self.detail = "live", ""
                    log.info("view: subscribed to %s on %s:%d", topic, self.host, self.port)
                    async for msg in client.messages:
                        self.on_message(str(msg.topic), msg.payload)
            except (aiomqtt.MqttError, OSError, ValueError) as exc:
                self.failures += 1
                self.down_since = self.down_since or time.time()
                self.status = "reconnecting"
                self.detail = (f"broker {self.host}:{self.port} unreachable for "
                               f"{time.time() - self.down_since:.0f} s ({type(exc).__name__}: {exc}); "
                               f"retrying every {delay:g} s")
                log.warning("view: %s", self.detail)
            await asyncio.sleep(delay)
            delay = min(delay * 2, self.backoff_s[1])

    # --- messages --------------------------------------------------------------------
    def on_message(self, topic: str, payload: Any) -> None:
        """One message of ``<prefix>/<sysid>/<sub>``; anything wrong is skipped and counted."""
        m = self.model
        self.received += 1
        self.last_message = time.time()
        parts = topic.split("/")
        if len(parts) < 3 or parts[-1] not in SUBTOPICS:
            return  # e.g. the users' reports: not ours to show
        sub, sid = parts[-1], parts[-2]
        if not sid.isdigit():
            return m.skip("mqtt", "no system id in the topic")
        if self.sysid is None:
            self.sysid = int(sid)
        elif int(sid) != self.sysid:
            return m.skip("mqtt", f"another vehicle (system {sid[:4]})")
        data = bytes(payload) if isinstance(payload, bytes | bytearray) else str(payload).encode()
        if len(data) > MAX_PAYLOAD:
            return m.skip(f"mqtt {sub}", "over 256 KiB")
        if sub == "status":
            status = data.decode(errors="replace").strip()
            if status not in ("online", "offline"):
                return m.skip("mqtt status", "neither online nor offline")
            m.companion_status = status
            if status == "offline":
                m.end(None)
            else:
                m.ended_t = None
            return None
        try:
            rec = json.loads(data)
        except (ValueError, RecursionError):
            return m.skip(f"mqtt {sub}", "not JSON")
        if not isinstance(rec, dict):
            return m.skip(f"mqtt {sub}", "not an object")
        if sub == "mission":
            return m.on_mission(rec)
        t = num(rec.get("t_s"))
        if t is None:
            return m.skip(f"mqtt {sub}", "no t_s")
        if (t < m.t_last - NEW_FLIGHT_S or (sub == "event" and rec.get("event") == "start")) \
                and m.t_last > float("-inf"):
            mission = dict(m.mission)
            m.reset()  # a new flight (the companion's clock started again)
            if sub != "event":
                m.mission.update(mission)
        if sub == "slot":
            m.on_slot(rec, "mqtt slot")
        elif sub == "event":
            m.on_event(rec, "mqtt event")
        else:
            self._state(t, rec)
        return None

    def _state(self, t: float, rec: dict[str, Any]) -> None:
        m = self.model
        if isinstance(rec.get("phase"), str):
            m.on_phase(t, rec["phase"][:40])
        m.on_vehicle(t, rec.get("mode"), rec.get("armed"), rec.get("battery_pct"))
        pos, vel = rec.get("pos_enu_m"), rec.get("vel_enu_m_s")
        if isinstance(pos, list):
            m.on_position(t, pos, vel if isinstance(vel, list) else [0.0, 0.0, 0.0])
        m.on_link(t, rec.get("heartbeat_age_s"), rec.get("setpoint_rate_hz"), rec.get("rejected_frames"),
                  rec.get("link_ok"))
