"""A flight folder as a source for the view: the journals and the tlog, tailed.

``fly`` and ``demo`` write ``events.jsonl`` and ``slots.jsonl`` line by line (flushed every
record) and ``flight.tlog`` as they fly (flushed every 0.5 s wall). :class:`FolderSource`
reads what was added since its last poll, opening each file read-only and never writing
into the folder, so a view costs the flight process nothing:

- ``events.jsonl``: phases, failsafes; the ``start`` event's ``mission`` (sizes, R_min, box);
- ``slots.jsonl``: one record per slot (rates, LEDs, power, plan);
- ``flight.tlog``: the autopilot's LOCAL_POSITION_NED (the track, at the telemetry rate),
  HEARTBEAT (mode, armed, heartbeat age), SYS_STATUS / BATTERY_STATUS (battery) and our
  SET_POSITION_TARGET_LOCAL_NED (setpoint rate). Only these message ids are decoded; the
  frames go through the companion's own telemetry checks (:class:`~companion.vehicle.VehicleState`,
  as ``uav-vlc analyze`` does), so a position it refused never reaches the track;
- ``summary.json``: the flight is over.

Times: journals carry mission time (``t_s``) and wall time (``wall_unix_s``); the tlog only
wall time. Each journal record is an anchor of :class:`TimeMap`, which maps a tlog stamp to
mission time (interpolated between anchors, extrapolated at the flight's speed-up). Live,
the view shows the flight ``delay_s`` behind the wall clock, so that the tlog, flushed in
half-second chunks, is read before it is shown and the track moves at the telemetry rate.

A torn or corrupt line is skipped and counted, a line over 1 MiB too; a file that shrinks
or is replaced (a new flight into the same folder: ``demo`` removes the old files first) or
a second ``start`` event (``fly`` appends) starts a new flight in the model; a folder that
disappears is reported (``gone``) and its last data kept on the page.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import os
import statistics
import time
from collections import deque
from pathlib import Path
from typing import Any

from companion.view.model import FlightModel, num

log = logging.getLogger(__name__)

MAX_LINE = 1 << 20  # a journal line longer than this is skipped (counted)
READ_CHUNK = 4 << 20  # bytes read from one file per poll at most
MAX_SUMMARY = 4 << 20
#: the folder is live while a file grew within this many wall seconds
LIVE_WINDOW_S = 10.0
# MAVLink message ids decoded from the tlog (the rest is skipped on its header)
_HEARTBEAT, _SYS_STATUS, _LOCAL_POSITION_NED, _SET_POSITION_TARGET_LOCAL_NED = 0, 1, 32, 84
_BATTERY_STATUS, _HOME_POSITION, _EXTENDED_SYS_STATE = 147, 242, 245
WANTED = frozenset({_HEARTBEAT, _SYS_STATUS, _LOCAL_POSITION_NED, _SET_POSITION_TARGET_LOCAL_NED,
                    _BATTERY_STATUS, _HOME_POSITION, _EXTENDED_SYS_STATE})
_ONBOARD_CONTROLLER = 18  # MAV_TYPE_ONBOARD_CONTROLLER: the companion's own heartbeat


class Tail:
    """New bytes of one file since the last read; notices a replaced or truncated file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.ident: tuple[int, int] | None = None  # (device, inode) of the file being read
        self.buf = b""
        self.mtime = 0.0

    def read(self) -> tuple[bytes | None, bool]:
        """(new bytes or None when the file is absent, replaced: start again from 0)."""
        try:
            st = os.stat(self.path)
        except OSError:
            return None, False
        ident = (st.st_dev, st.st_ino)
        replaced = (self.ident is not None and ident != self.ident) or st.st_size < self.offset
        if replaced:
            self.offset, self.buf = 0, b""
        self.ident = ident
        self.mtime = st.st_mtime
        if st.st_size == self.offset:
            return b"", replaced
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read(READ_CHUNK)
        except OSError:
            return None, replaced
        self.offset += len(data)
        return data, replaced

    @property
    def behind(self) -> bool:
        """More bytes wait than one chunk took."""
        try:
            return os.stat(self.path).st_size > self.offset
        except OSError:
            return False


class JsonlTail(Tail):
    """Complete JSON-object lines of a journal; torn, corrupt or huge lines counted."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._drop = False  # inside a line already counted as too long

    def lines(self, skip: Any) -> tuple[list[dict[str, Any]] | None, bool]:
        data, replaced = self.read()
        if replaced:
            self._drop = False
        if data is None:
            return None, replaced
        *complete, tail = (self.buf + data).split(b"\n")
        out: list[dict[str, Any]] = []
        for raw in complete:
            if self._drop:  # the end of a line counted as too long
                self._drop = False
                continue
            if not raw.strip():
                continue
            if len(raw) > MAX_LINE:
                skip("line over 1 MiB")
                continue
            try:
                rec = json.loads(raw)
            except (ValueError, RecursionError):  # JSONDecodeError, UnicodeDecodeError
                skip("not JSON")
                continue
            if not isinstance(rec, dict):
                skip("not an object")
                continue
            out.append(rec)
        if len(tail) > MAX_LINE:
            if not self._drop:
                skip("line over 1 MiB")
            self._drop, tail = True, b""
        self.buf = tail
        return out, replaced


class TlogTail(Tail):
    """(wall time [s], message) of the tlog records added, only the :data:`WANTED` ids
    decoded (the id is read from the MAVLink header; the rest is skipped unparsed)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self._mavlink = mavlink2
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self.undecodable = 0

    def records(self, own: tuple[int, int] | None = None,
                setpoint: Any = None) -> tuple[list[tuple[float, Any]] | None, bool]:
        """``own``'s SET_POSITION_TARGET_LOCAL_NED (the companion's, written by itself) go
        to ``setpoint(time_boot_ms)`` without being decoded: half the frames of a flight."""
        data, replaced = self.read()
        if data is None:
            return None, replaced
        buf = self.buf + data
        out: list[tuple[float, Any]] = []
        i, n = 0, len(buf)
        while i + 8 + 8 <= n:
            j = i + 8
            magic = buf[j]
            if magic == 0xFD:
                total = 12 + buf[j + 1] + (13 if buf[j + 2] & 0x01 else 0)
                msgid = buf[j + 7] | buf[j + 8] << 8 | buf[j + 9] << 16
            elif magic == 0xFE:
                total = 8 + buf[j + 1]
                msgid = buf[j + 5]
            else:
                i += 1  # lost sync: scan forward (as companion.tlog.read_tlog)
                continue
            if j + total > n:
                break  # the rest of this record comes with the next flush
            if (msgid == _SET_POSITION_TARGET_LOCAL_NED and setpoint is not None and magic == 0xFD
                    and (buf[j + 5], buf[j + 6]) == own and buf[j + 1] >= 4):
                t_us = int.from_bytes(buf[i:j], "big")
                setpoint(t_us / 1e6, int.from_bytes(buf[j + 10:j + 14], "little"))  # time_boot_ms leads
            elif msgid in WANTED:
                try:
                    msgs = self.mav.parse_buffer(buf[j:j + total]) or []
                except self._mavlink.MAVError:
                    msgs = []
                    self.undecodable += 1
                t_us = int.from_bytes(buf[i:j], "big")
                out.extend((t_us / 1e6, m) for m in msgs if m.get_type() != "BAD_DATA")
            i = j + total
        self.buf = buf[i:]
        if len(self.buf) > MAX_LINE:  # no record is that long: garbage
            self.buf = b""
        return out, replaced


class TimeMap:
    """Wall time -> mission time, from (wall, mission) anchors of the journals."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.mission: list[float] = []
        self.speedup = 1.0
        self.lockstep = False

    def add(self, wall: Any, mission: Any) -> None:
        w, m = num(wall), num(mission)
        if w is None or m is None:
            return
        if self.wall and (w < self.wall[-1] or m < self.mission[-1]):
            return  # keep it monotone (a clock restart at link open, a late record)
        self.wall.append(w)
        self.mission.append(m)

    def slope(self) -> float:
        if self.lockstep and len(self.wall) >= 2 and self.wall[-1] > self.wall[-2]:
            return min(100.0, max(0.01, (self.mission[-1] - self.mission[-2]) / (self.wall[-1] - self.wall[-2])))
        return self.speedup

    def __call__(self, wall: float) -> float | None:
        if not self.wall:
            return None
        i = bisect.bisect_right(self.wall, wall)
        if i == 0:
            return self.mission[0] - (self.wall[0] - wall) * self.speedup
        if i == len(self.wall):
            return self.mission[-1] + (wall - self.wall[-1]) * self.slope()
        w0, w1, m0, m1 = self.wall[i - 1], self.wall[i], self.mission[i - 1], self.mission[i]
        return m0 + (m1 - m0) * (wall - w0) / (w1 - w0) if w1 > w0 else m1


class FolderSource:
    """Tails one flight folder into a :class:`FlightModel` (:meth:`poll`, from the view's tick)."""

    kind = "folder"

    def __init__(self, folder: str | Path, model: FlightModel, delay_s: float = 0.8) -> None:
        self.folder = Path(folder)
        self.model = model
        self.delay_s = delay_s
        self.status = "waiting"
        self.detail = ""
        self.last_growth = 0.0  # wall time a file last grew
        self._new_flight()

    @property
    def name(self) -> str:
        return str(self.folder)

    def _new_flight(self) -> None:
        self.events = JsonlTail(self.folder / "events.jsonl")
        self.slots = JsonlTail(self.folder / "slots.jsonl")
        self.tlog = TlogTail(self.folder / "flight.tlog")
        self.summary_mtime = 0.0
        self.time = TimeMap()
        self.start_wall = -math.inf
        self._vehicle: Any = None
        self._own: tuple[int, int] | None = None
        self._now_m = 0.0
        # mission - vehicle time [s] estimates: from the setpoint just before (exact to a
        # setpoint period), else (no setpoints yet) from the wall-time map
        self._offsets_sp: deque[float] = deque(maxlen=101)
        self._offsets_wall: deque[float] = deque(maxlen=101)
        self._since_sp = 10**9  # decoded frames since our last setpoint
        self._last_boot: float | None = None
        self._rx_t: float | None = None  # mission time of the newest accepted position
        self._sp_t: float | None = None  # mission time of our newest setpoint in the tlog
        self._hb = 0
        self._started = False

    def _reset(self, why: str) -> None:
        log.info("%s: %s, a new flight", self.folder, why)
        self.model.reset()
        ident = (self.events.ident, self.slots.ident, self.tlog.ident)
        self._new_flight()
        self.events.ident, self.slots.ident, self.tlog.ident = ident

    # --- one poll ------------------------------------------------------------------------
    def poll(self, now_wall: float | None = None) -> None:
        """Read what was added (a bounded amount per file), then update the status."""
        now_wall = time.time() if now_wall is None else now_wall
        if not self.folder.is_dir():
            if self._started or math.isfinite(self.model.t_last):
                self.status, self.detail = "gone", "the flight folder is gone; showing its last data"
            else:
                self.status, self.detail = "waiting", "waiting for the flight folder to appear"
            return
        if self.status == "gone":  # back: whatever is there now is another flight (inodes may repeat)
            self.model.reset()
            self._new_flight()
            self.status = "waiting"
        grew = False
        events, replaced = self.events.lines(lambda r: self.model.skip("events.jsonl", r))
        if replaced:
            self._reset("events.jsonl replaced")
            events, _ = self.events.lines(lambda r: self.model.skip("events.jsonl", r))
        for rec in events or []:
            self._event(rec)
        grew |= bool(events)
        slots, replaced = self.slots.lines(lambda r: self.model.skip("slots.jsonl", r))
        if replaced:
            self._reset("slots.jsonl replaced")
            return
        for rec in slots or []:
            self._slot(rec)
        grew |= bool(slots)
        frames, replaced = self.tlog.records(self._own, self._setpoint)
        if replaced:
            self._reset("flight.tlog replaced")
            return
        for wall, msg in frames or []:
            self._frame(wall, msg)
        grew |= bool(frames)
        if grew:
            self.last_growth = now_wall
        self._summary()
        self._update_status(now_wall)

    def _update_status(self, now_wall: float) -> None:
        if self.model.ended_t is not None:
            self.status, self.detail = "ended", "the flight is over (summary.json written)"
        elif not self._started and self.model.t_last == -math.inf:
            self.status, self.detail = "waiting", "waiting for a flight to write into the folder"
        elif self.last_growth and now_wall - self.last_growth < LIVE_WINDOW_S:
            self.status, self.detail = "live", ""
        else:
            newest = max(self.events.mtime, self.slots.mtime, self.tlog.mtime)
            age = now_wall - max(newest, self.last_growth)
            self.status = "stalled" if self.last_growth else "replay"
            self.detail = (f"no new data for {age:.0f} s (no summary.json: the flight may have crashed)"
                           if self.last_growth else "a flight that ended without summary.json")

    @property
    def live(self) -> bool:
        return self.status == "live"

    @property
    def catching_up(self) -> bool:
        return self.events.behind or self.slots.behind or self.tlog.behind

    def display_time(self, now_wall: float | None = None) -> float | None:
        """Mission time to show now: ``delay_s`` behind the wall clock while live, else the
        newest data."""
        m = self.model
        if not math.isfinite(m.t_last):
            return None
        if self.status != "live":
            return m.t_last
        t = self.time((time.time() if now_wall is None else now_wall) - self.delay_s)
        return m.t_last if t is None else min(t, m.t_last + 1.0)

    # --- records -------------------------------------------------------------------------
    def _event(self, rec: dict[str, Any]) -> None:
        if rec.get("event") == "start":
            if self._started:
                self._reset("a second start event")
            self._started = True
            self.start_wall = num(rec.get("wall_unix_s")) or -math.inf
            self.time.speedup = num(rec.get("speedup")) or 1.0
            self.time.lockstep = rec.get("lockstep") is True
        elif (w := num(rec.get("wall_unix_s"))) is not None and w < self.start_wall:
            return
        self.time.add(rec.get("wall_unix_s"), rec.get("t_s"))
        self.model.on_event(rec, "events.jsonl")

    def _slot(self, rec: dict[str, Any]) -> None:
        w = num(rec.get("wall_unix_s"))
        if w is not None and w < self.start_wall:
            return  # an earlier flight appended into the same journal
        if self.model.on_slot(rec, "slots.jsonl"):
            self.time.add(w, rec.get("t_s"))

    def _frame(self, wall: float, msg: Any) -> None:
        """One tlog frame. Our setpoints carry mission time (``time_boot_ms`` is the
        companion's clock); the autopilot's positions its own boot time, put on mission time
        with the median offset to the newest setpoint before them in the tlog (the tlog
        keeps the order of sending and receiving; without setpoints, to the journals'
        wall-time map): exact spacing, within a setpoint period (0.05 s) in time; a frame
        without a time (heartbeat, status) takes the time of the newest position before it."""
        if wall < self.start_wall - 1.0:
            return
        t_wall = self.time(wall)
        if t_wall is None:
            return  # no journal anchor yet (the start event comes first)
        typ = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if typ == "HEARTBEAT" and msg.type == _ONBOARD_CONTROLLER and src[1] != 1 and self._own is None:
            self._own = src
        if src == self._own:
            if typ == "SET_POSITION_TARGET_LOCAL_NED":
                self._setpoint(wall, msg.time_boot_ms)
            return
        st = self._vehicle_state()
        self._since_sp += 1
        self._now_m = t_wall  # the clock of the plausibility checks (as uav-vlc analyze)
        n_hist = len(st.history)
        st.on_message(msg)
        if len(st.history) > n_hist:
            s = st.history.pop()
            if self._last_boot is not None and s.t_s < self._last_boot - 1.0:
                self._offsets_sp.clear()  # the autopilot's clock started again
                self._offsets_wall.clear()
            self._last_boot = s.t_s
            if self._sp_t is not None and self._since_sp <= 10:
                self._offsets_sp.append(self._sp_t - s.t_s)
            else:
                self._offsets_wall.append(t_wall - s.t_s)
            self._rx_t = s.t_s + statistics.median(self._offsets_sp or self._offsets_wall)
            self.model.on_position(self._rx_t, s.pos_m, s.vel_m_s)
        t = self._rx_t if self._rx_t is not None and abs(self._rx_t - t_wall) < 2.0 else t_wall
        if st.heartbeats > self._hb:
            self._hb = st.heartbeats
            self.model.on_heartbeat(t)
        if typ in ("HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS") and st.heartbeats:
            self.model.on_vehicle(t, st.mode_name, st.armed, st.battery_pct)

    def _setpoint(self, wall: float, time_boot_ms: int) -> None:
        if wall < self.start_wall - 1.0:
            return  # an earlier flight's
        self._sp_t = time_boot_ms / 1000.0
        self._since_sp = 0
        self.model.on_setpoint(self._sp_t)

    def _vehicle_state(self) -> Any:
        if self._vehicle is None:
            from companion.vehicle import VehicleState

            # the companion's own checks, on mission time (companion.analyze does the same)
            self._vehicle = VehicleState(target_system=0, clock=lambda: self._now_m)
        return self._vehicle

    def _summary(self) -> None:
        p = self.folder / "summary.json"
        try:
            st = p.stat()
        except OSError:
            return
        if st.st_mtime == self.summary_mtime or st.st_size > MAX_SUMMARY:
            return
        if st.st_mtime < self.start_wall - 1.0:
            return  # an earlier flight's (fly writes into an existing folder)
        if self.catching_up:
            return  # the flight is over only once everything before the summary is read
        try:
            s = json.loads(p.read_bytes())
        except (OSError, ValueError, RecursionError):
            return  # being written: the next poll
        self.summary_mtime = st.st_mtime
        if isinstance(s, dict):
            self.model.end(s)
