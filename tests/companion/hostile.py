"""A hostile autopilot link: a UDP proxy between the companion and the mock autopilot.

Everything is forwarded both ways; towards the companion the proxy also injects, one
datagram each, frames of the classes below, as a broken or malicious autopilot, vehicle or
radio would send them. It counts what it injected per class, so a test can derive what the
companion must have counted (see ``EXPECTED``).

===================  ============================================================  ====================
class                what is injected                                              counted as
===================  ============================================================  ====================
garbage              random bytes, not starting with a MAVLink magic, holding no   link bad_prefix
                     frame pymavlink's decoder would accept at any offset
truncated            a real frame cut short (1 .. len-1 bytes)                     link truncated
bad_crc              a whole frame with its checksum altered                       link bad_crc
non_finite           LOCAL_POSITION_NED with a NaN/inf field, HOME_POSITION NaN    telemetry non_finite
absurd               1e30 m positions, 1e30 m/s speeds, 1e30 m home, battery       telemetry out_of_bounds
                     127 %, landed state 200
implausible          the latest real position and time with the altitude 200 m     telemetry implausible_*
                     higher, or the speed 40 m/s faster
other_system         heartbeats, positions, 5 % battery from systems 2..250        telemetry other_system
other_component      the same from components 2..250 of system 1 (a camera ...)    telemetry other_component
wrong_key            signed with another key; half of them with timestamp 2^48-2   link bad_signature
unsigned             a valid unsigned position from the autopilot's ids            link unsigned
replay               a real signed frame of the autopilot sent again later         link replay
===================  ============================================================  ====================

The last three need signing on both ends (``key``). Frames of the value classes are signed
with the right key on their own signing link id (a broken autopilot signs what it sends),
so they reach the value checks.
"""

from __future__ import annotations

import asyncio
import os
import random
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

SIGNING_EPOCH_S = 1420070400
CLASSES = ("garbage", "truncated", "bad_crc", "non_finite", "absurd", "implausible", "other_system",
           "other_component")
SIGNED_CLASSES = ("wrong_key", "unsigned", "replay")
# (counter group in summary["rejections"], reasons) each class must land in, exclusively.
EXPECTED: dict[str, tuple[str, tuple[str, ...]]] = {
    "garbage": ("link", ("bad_prefix",)),
    "truncated": ("link", ("truncated",)),
    "bad_crc": ("link", ("bad_crc",)),
    "wrong_key": ("link", ("bad_signature",)),
    "unsigned": ("link", ("unsigned",)),
    "replay": ("link", ("replay",)),
    "non_finite": ("telemetry", ("non_finite",)),
    "absurd": ("telemetry", ("out_of_bounds",)),
    "implausible": ("telemetry", ("implausible_jump", "implausible_velocity")),
    "other_system": ("telemetry", ("other_system",)),
    "other_component": ("telemetry", ("other_component",)),
}


_NOT_MAGIC = [b for b in range(256) if b not in (0xFD, 0xFE)]


def _signing_now() -> int:
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


def _codec(sysid: int = 1, compid: int = 1, key: bytes | None = None, link_id: int = 0) -> Any:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = _signing_now()
    return mav


def holds_a_frame(blob: bytes) -> bool:
    """Would pymavlink's own decoder accept a frame starting at any offset of ``blob``?"""
    for i, b in enumerate(blob):
        if b in (0xFD, 0xFE):
            p = mavlink2.MAVLink(None)
            p.robust_parsing = True
            try:
                if any(m.get_type() != "BAD_DATA" for m in p.parse_buffer(blob[i:]) or []):
                    return True
            except mavlink2.MAVError:
                pass
    return False


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on: Callable[[bytes, Any], None]) -> None:
        self.on = on

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on(data, addr)


class HostileProxy:
    """``url`` is what the companion connects to; ``start(mock_url)`` links to the mock."""

    def __init__(self, classes: tuple[str, ...], per_class: int, *, key: bytes | None = None,
                 rate_hz: float = 1500.0, seed: int = 0) -> None:
        self.classes = classes
        self.per_class = per_class
        self.key = key
        self.rate_hz = rate_hz
        self.rng = random.Random(seed)
        self.injected: Counter[str] = Counter()
        self.forwarded_up = 0
        self.forwarded_down = 0
        self.companion: Any = None
        self.drops = 0  # datagrams the kernel dropped on the companion's socket (buffer full)
        self.latest_pos: Any = None  # latest real LOCAL_POSITION_NED
        self.captured: deque[bytes] = deque(maxlen=400)  # real signed frames, for replays
        self._reader = mavlink2.MAVLink(None)
        self._reader.robust_parsing = True
        self._good = _codec(1, 1, key, link_id=7)  # "the autopilot", right key, own link id
        self._plain = _codec(1, 1)
        self.done = asyncio.Event()

    async def start(self, mock_url: str) -> str:
        loop = asyncio.get_running_loop()
        host, port = mock_url.removeprefix("udpout://").rsplit(":", 1)
        self._up, _ = await loop.create_datagram_endpoint(lambda: _Side(self._from_mock),
                                                          remote_addr=(host, int(port)))
        self._down, _ = await loop.create_datagram_endpoint(lambda: _Side(self._from_companion),
                                                            local_addr=("127.0.0.1", 0))
        return f"udpout://127.0.0.1:{self._down.get_extra_info('sockname')[1]}"

    def close(self) -> None:
        for t in (getattr(self, "_up", None), getattr(self, "_down", None)):
            if t is not None:
                t.close()

    def _from_companion(self, data: bytes, addr: Any) -> None:
        self.companion = addr
        self.forwarded_up += 1
        self._up.sendto(data)

    def _from_mock(self, data: bytes, addr: Any) -> None:
        if self.companion is None:
            return
        self._down.sendto(data, self.companion)
        self.forwarded_down += 1
        for m in self._reader.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            buf = bytes(m.get_msgbuf())
            if buf[0] == 0xFD and buf[2] & 0x01:
                self.captured.append(buf)
            if m.get_type() == "LOCAL_POSITION_NED":
                self.latest_pos = m

    # --- frames -----------------------------------------------------------------------
    def _pos(self, mav: Any, x: float, y: float, z: float, vx: float, vy: float, vz: float,
             t_ms: int | None = None) -> bytes:
        lp = self.latest_pos
        t = t_ms if t_ms is not None else (lp.time_boot_ms if lp is not None else 0)
        return mav.local_position_ned_encode(t, x, y, z, vx, vy, vz).pack(mav)

    def _real_frame(self) -> bytes:
        lp = self.latest_pos
        return self._pos(self._good if self.key else self._plain, lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz)

    def make(self, cls: str) -> bytes | None:
        r = self.rng
        if cls == "garbage":
            while True:
                blob = bytes([r.choice(_NOT_MAGIC)]) + r.randbytes(r.randint(0, 279))
                if not holds_a_frame(blob):
                    return blob
        if cls == "truncated":
            f = self._real_frame()
            return f[:r.randint(1, len(f) - 1)]
        if cls == "bad_crc":
            f = bytearray(self._real_frame())
            off = len(f) - 2 - (13 if f[0] == 0xFD and f[2] & 1 else 0)
            f[off] ^= r.randint(1, 255)
            return bytes(f)
        mav = self._good if self.key else self._plain
        lp = self.latest_pos
        if cls == "non_finite":
            if r.random() < 0.2:
                return mav.home_position_encode(0, 0, 0, float("nan"), 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0).pack(mav)
            vals = [lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz]
            vals[r.randrange(6)] = r.choice([float("nan"), float("inf"), float("-inf")])
            return self._pos(mav, *vals)
        if cls == "absurd":
            k = r.randrange(5)
            if k == 0:
                return self._pos(mav, 1e30, lp.y, lp.z, lp.vx, lp.vy, lp.vz)
            if k == 1:
                return self._pos(mav, lp.x, lp.y, lp.z, 1e30, lp.vy, -1e30)
            if k == 2:
                return mav.home_position_encode(0, 0, 0, 1e30, 0.0, -1e30, [1, 0, 0, 0], 0, 0, 0).pack(mav)
            if k == 3:
                return mav.sys_status_encode(0, 0, 0, 500, 16000, 1000, 127, 0, 0, 0, 0, 0, 0).pack(mav)
            return mav.extended_sys_state_encode(0, 200).pack(mav)
        if cls == "implausible":
            if r.random() < 0.5:
                return self._pos(mav, lp.x, lp.y, lp.z - 200.0, lp.vx, lp.vy, lp.vz)  # NED: up is -z
            return self._pos(mav, lp.x, lp.y, lp.z, lp.vx + 40.0, lp.vy, lp.vz)
        if cls in ("other_system", "other_component"):
            sysid, compid = (r.randint(2, 250), 1) if cls == "other_system" else (1, r.randint(2, 250))
            o = _codec(sysid, compid, self.key, link_id=7)
            k = r.randrange(3)
            if k == 0:
                return o.heartbeat_encode(2, 12, 1 | 128, 6 << 16, 4).pack(o)
            if k == 1:
                return o.sys_status_encode(0, 0, 0, 500, 14000, 1000, 5, 0, 0, 0, 0, 0, 0).pack(o)
            return self._pos(o, 1e3, -1e3, -300.0, 25.0, 0.0, 0.0)
        if cls == "wrong_key":
            o = _codec(1, 1, os.urandom(32), link_id=0)
            if r.random() < 0.5:
                o.signing.timestamp = 2**48 - 2
            return self._pos(o, lp.x, lp.y, lp.z - 100.0, lp.vx, lp.vy, lp.vz)
        if cls == "unsigned":
            return self._pos(self._plain, lp.x, lp.y, lp.z - 100.0, lp.vx, lp.vy, lp.vz)
        if cls == "replay":
            if len(self.captured) < 100:
                return None
            return self.captured[r.randrange(len(self.captured) - 50)]  # >= 50 newer frames since
        raise ValueError(cls)

    # --- injection ----------------------------------------------------------------------
    async def inject(self, ready: Callable[[], bool], stop: Callable[[], bool]) -> None:
        """Once ``ready()``, inject round-robin at ``rate_hz`` until ``per_class`` each (or ``stop()``)."""
        while not (ready() and self.companion is not None and self.latest_pos is not None):
            await asyncio.sleep(0.01)
        todo = list(self.classes)
        period = 0.005
        per_tick = max(1, round(self.rate_hz * period))
        loop = asyncio.get_running_loop()
        next_t = loop.time()  # mission time in lock-step: the rate is per mission second
        i = 0
        while todo and not stop():
            for _ in range(per_tick):
                if not todo:
                    break
                cls = todo[i % len(todo)]
                i += 1
                data = self.make(cls)
                if data is None:
                    continue
                self._down.sendto(data, self.companion)
                self.injected[cls] += 1
                if self.injected[cls] >= self.per_class:
                    todo.remove(cls)
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
        self.done.set()
        # The companion's socket is gone once the flight ends: read its kernel drop count now.
        while not stop():
            self.drops = udp_drops(self.companion[1])
            await asyncio.sleep(0.05)


def udp_drops(port: int) -> int:
    """Datagrams the kernel dropped on the local UDP socket bound to ``port`` (full buffer)."""
    total = 0
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if int(f[1].rsplit(":", 1)[1], 16) == port:
                total += int(f[-1])
    return total


class ClockProxy:
    """A UDP proxy between the companion and a lock-step mock that attacks the clock.

    ``forge_from``: while set to a (system, component), every TIMESYNC request of the
    companion is answered at once, ahead of the simulator, by that party with a well-formed
    lock-step answer (tc1 = -(ts1 + 1), its ts1): a third party trying to move mission time.
    ``rewrite_ts1``: while set (a function of ts1), the simulator's own lock-step answers
    reach the companion with that ts1 instead (a broken or tampered simulator clock).
    ``impostor``: while set to a (system, component), a PX4 autopilot heartbeat of that
    party follows each heartbeat of the mock (a second system claiming to be the autopilot).
    ``forged`` / ``rewritten`` / ``impostor_heartbeats`` count what was done."""

    def __init__(self) -> None:
        self.impostor: tuple[int, int] | None = None
        self.impostor_heartbeats = 0
        self.forge_from: tuple[int, int] | None = None
        self.rewrite_ts1: Callable[[int], int] | None = None
        self.forged = 0
        self.rewritten = 0
        self.companion: Any = None
        self._reader_up = mavlink2.MAVLink(None)
        self._reader_down = mavlink2.MAVLink(None)
        self._reader_imp = mavlink2.MAVLink(None)
        for r in (self._reader_up, self._reader_down, self._reader_imp):
            r.robust_parsing = True
        self._sim = _codec(1, 1)

    async def start(self, mock_url: str) -> str:
        loop = asyncio.get_running_loop()
        host, port = mock_url.removeprefix("udpout://").rsplit(":", 1)
        self._up, _ = await loop.create_datagram_endpoint(lambda: _Side(self._from_mock),
                                                          remote_addr=(host, int(port)))
        self._down, _ = await loop.create_datagram_endpoint(lambda: _Side(self._from_companion),
                                                            local_addr=("127.0.0.1", 0))
        return f"udpout://127.0.0.1:{self._down.get_extra_info('sockname')[1]}"

    def close(self) -> None:
        for t in (getattr(self, "_up", None), getattr(self, "_down", None)):
            if t is not None:
                t.close()

    def _from_companion(self, data: bytes, addr: Any) -> None:
        self.companion = addr
        self._up.sendto(data)
        if self.forge_from is None:
            return
        for m in self._reader_up.parse_buffer(data) or []:
            if m.get_type() == "TIMESYNC" and m.tc1 == 0 and m.ts1 >= 0:
                o = _codec(*self.forge_from)
                self._down.sendto(o.timesync_encode(-(m.ts1 + 1), m.ts1).pack(o), addr)
                self.forged += 1

    def _from_mock(self, data: bytes, addr: Any) -> None:
        if self.companion is None:
            return
        if self.rewrite_ts1 is not None:
            msgs = self._reader_down.parse_buffer(data) or []
            if any(m.get_type() == "TIMESYNC" and m.tc1 < 0 for m in msgs):
                out = b""
                for m in msgs:
                    if m.get_type() == "TIMESYNC" and m.tc1 < 0:
                        out += self._sim.timesync_encode(m.tc1, self.rewrite_ts1(m.ts1)).pack(self._sim)
                        self.rewritten += 1
                    else:
                        out += bytes(m.get_msgbuf())
                data = out
        self._down.sendto(data, self.companion)
        self._impersonate(data)

    def _impersonate(self, data: bytes) -> None:
        if self.impostor is None or data == b"":
            return
        for m in self._reader_imp.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                o = _codec(*self.impostor)
                hb = o.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                                        mavlink2.MAV_STATE_STANDBY)
                self._down.sendto(hb.pack(o), self.companion)
                self.impostor_heartbeats += 1


class ParamProxy(ClockProxy):
    """A UDP proxy that attacks the parameter read at start-up (PARAM_REQUEST_READ /
    PARAM_VALUE), under the autopilot's own ids (1/1).

    ``spoof``: {name: value}: each request for the name is answered at once by the proxy,
    ahead of the autopilot, ``copies`` times. ``rewrite``: {name: value}: the autopilot's own
    answers for the name reach the companion with that value (a corrupted or tampered
    answer). ``spoofed`` / ``rewritten`` count them."""

    def __init__(self, spoof: dict[str, float] | None = None, rewrite: dict[str, float] | None = None,
                 copies: int = 1) -> None:
        super().__init__()
        self.spoof = dict(spoof or {})
        self.rewrite = dict(rewrite or {})
        self.copies = copies
        self.spoofed = 0

    @staticmethod
    def _name(m: Any) -> str:
        raw = m.param_id
        text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        return text.split("\x00", 1)[0]

    def _from_companion(self, data: bytes, addr: Any) -> None:
        self.companion = addr
        self._up.sendto(data)
        for m in self._reader_up.parse_buffer(data) or []:
            if m.get_type() == "PARAM_REQUEST_READ" and self._name(m) in self.spoof:
                name = self._name(m)
                for _ in range(self.copies):
                    out = self._sim.param_value_encode(name.encode(), self.spoof[name],
                                                       mavlink2.MAV_PARAM_TYPE_REAL32, 100, 0)
                    self._down.sendto(out.pack(self._sim), addr)
                    self.spoofed += 1

    def _from_mock(self, data: bytes, addr: Any) -> None:
        if self.companion is None:
            return
        msgs = self._reader_down.parse_buffer(data) or []
        if any(m.get_type() == "PARAM_VALUE" and self._name(m) in self.rewrite for m in msgs):
            out = b""
            for m in msgs:
                if m.get_type() == "PARAM_VALUE" and self._name(m) in self.rewrite:
                    name = self._name(m)
                    out += self._sim.param_value_encode(name.encode(), self.rewrite[name], m.param_type,
                                                        m.param_count, m.param_index).pack(self._sim)
                    self.rewritten += 1
                else:
                    out += bytes(m.get_msgbuf())
            data = out
        self._down.sendto(data, self.companion)
