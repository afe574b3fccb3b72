"""What the companion knows about the vehicle, from the autopilot's own telemetry.

:class:`VehicleState` is a listener on the link: every message updates it synchronously,
and events (`heartbeat`, `position`, `home`) wake whoever waits. :class:`Flavor` holds the
autopilot-specific numbers (PX4 vs ArduCopter modes). Positions are kept in ENU (x east,
y north, z up, metres, origin at home) via :mod:`companion.frames`.

Nothing from the link is used unchecked. A message counts only when it comes from the
autopilot: its system *and* component (configured, or chosen at start-up among the
heartbeats that claim to be an autopilot, :meth:`VehicleState.lock`, and then fixed; a
camera or a second vehicle is counted and ignored). Its values
must be finite and within physical bounds (:class:`TelemetryLimits`), and a position must
be reachable from the last accepted one in the time elapsed on the companion's own clock
(a spoofed altitude cannot end a take-off early). Every refusal is counted by reason in
``rejections`` (one log line per reason per second).
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.frames import ned_to_enu
from companion.rejections import Rejections

log = logging.getLogger(__name__)
# outside the logging tree, disabled: what a replay of recorded telemetry would log
_REPLAY_LOG = logging.Logger(f"{__name__}.replay")
_REPLAY_LOG.disabled = True


class FlavorName(enum.StrEnum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


@dataclass(frozen=True)
class Flavor:
    """Mode numbers and command conventions of one autopilot family.

    PX4: custom_mode = main << 16 | sub << 24 (OFFBOARD main 6; AUTO main 4 with sub
    LOITER 3, RTL 5, LAND 6). ArduCopter: custom_mode is the mode number (GUIDED 4,
    RTL 6, LAND 9, BRAKE 17).
    """

    name: FlavorName
    offboard_mode: int
    land_mode: int
    rtl_mode: int
    hold_mode: int

    def is_our_mode(self, custom_mode: int) -> bool:
        return self.mode_key(custom_mode) == self.mode_key(self.offboard_mode)

    def mode_key(self, custom_mode: int) -> int:
        if self.name is FlavorName.PX4:
            main = (custom_mode >> 16) & 0xFF
            sub = (custom_mode >> 24) & 0xFF
            return main << 8 | (sub if main == 4 else 0)
        return custom_mode

    def is_mode(self, custom_mode: int, other: int) -> bool:
        return self.mode_key(custom_mode) == self.mode_key(other)

    def pilot_flies(self, custom_mode: int) -> bool:
        """A mode in which a pilot flies the vehicle with the sticks (PX4 MANUAL, ALTCTL,
        POSCTL, ACRO, STABILIZED, RATTITUDE; ArduCopter STABILIZE, ACRO, ALT_HOLD, LOITER,
        POSHOLD, SPORT, DRIFT, FLOWHOLD), not one that holds or flies by itself (AUTO.*, BRAKE,
        GUIDED, OFFBOARD, RTL, LAND)."""
        if self.name is FlavorName.PX4:
            return (custom_mode >> 16) & 0xFF in (1, 2, 3, 5, 7, 8)
        return custom_mode in (0, 1, 2, 5, 13, 16, 11, 22)

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """DO_SET_MODE params 1-3 for a custom mode."""
        base = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.name is FlavorName.PX4:
            return base, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF)
        return base, float(custom_mode), 0.0

    def mode_name(self, custom_mode: int) -> str:
        if self.name is FlavorName.PX4:
            main = (custom_mode >> 16) & 0xFF
            sub = (custom_mode >> 24) & 0xFF
            mains = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD",
                     7: "STABILIZED", 8: "RATTITUDE"}
            subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                    8: "FOLLOW", 9: "PRECLAND"}
            if main == 4:
                return f"AUTO.{subs.get(sub, str(sub))}"
            return mains.get(main, f"MODE{custom_mode:#x}")
        names = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                 6: "RTL", 7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS",
                 21: "SMART_RTL"}
        return names.get(custom_mode, f"MODE{custom_mode}")


PX4 = Flavor(FlavorName.PX4, offboard_mode=6 << 16, land_mode=4 << 16 | 6 << 24,
             rtl_mode=4 << 16 | 5 << 24, hold_mode=4 << 16 | 3 << 24)
ARDUPILOT = Flavor(FlavorName.ARDUPILOT, offboard_mode=4, land_mode=9, rtl_mode=6, hold_mode=17)


def flavor_of(autopilot: int) -> Flavor:
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    raise ValueError(f"unsupported autopilot type {autopilot} (need PX4 12 or ArduPilot 3)")


@dataclass(frozen=True)
class TelemetryLimits:
    """What telemetry a multicopter can physically report (ENU, metres, seconds).

    The absolute bounds are far beyond any mission (PX4 caps MPC_XY_VEL_MAX at 20 m/s,
    ArduCopter WPNAV_SPEED at 20 m/s, LOIT_SPEED at 35 m/s) and only catch absurd values;
    the jump test (``plausible_*``) catches a plausible value in an impossible place.
    """

    max_range_m: float = 10_000.0  # horizontal distance from the local origin
    min_alt_m: float = -1_000.0
    max_alt_m: float = 10_000.0
    max_speed_m_s: float = 50.0
    plausible_speed_m_s: float = 30.0  # fastest the vehicle can move between two samples
    plausible_accel_m_s2: float = 30.0  # fastest its velocity can change
    jump_slack_m: float = 1.0
    velocity_slack_m_s: float = 2.0
    time_slack_s: float = 2.0  # vehicle clock vs ours: how far ahead a sample may be
    reanchor_s: float = 5.0  # no position accepted this long: take the next one as it is

    def position_ok(self, p: np.ndarray) -> bool:
        return bool(math.hypot(p[0], p[1]) <= self.max_range_m and self.min_alt_m <= p[2] <= self.max_alt_m)


_LANDED_STATES = range(0, 5)  # MAV_LANDED_STATE UNDEFINED .. LANDING


@dataclass
class TelemetrySample:
    """One LOCAL_POSITION_NED sample in ENU: t_s (vehicle boot time), pos_m [3], vel_m_s [3]."""

    t_s: float
    pos_m: np.ndarray
    vel_m_s: np.ndarray


@dataclass
class VehicleState:
    """Latest telemetry; updated by :meth:`on_message` (a link listener)."""

    target_system: int = 0  # 0 = not yet known: start-up locks onto the one autopilot heard (lock)
    target_component: int = 1
    flavor: Flavor | None = None
    custom_mode: int = -1
    base_mode: int = 0
    system_status: int = 0
    armed: bool = False
    landed_state: int = 0  # MAV_LANDED_STATE
    battery_pct: float = float("nan")
    pos_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    pos_time_s: float = float("nan")
    home_set: bool = False
    home_enu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    last_heartbeat_s: float | None = None  # on ``clock`` (mission seconds)
    last_position_s: float | None = None
    heartbeats: int = 0
    mode_changes: int = 0
    statustext: deque[str] = field(default_factory=lambda: deque(maxlen=50))
    history: deque[TelemetrySample] = field(default_factory=lambda: deque(maxlen=200_000))
    limits: TelemetryLimits = field(default_factory=TelemetryLimits)
    clock: Callable[[], float] = time.monotonic  # seconds on the vehicle's time scale (mission clock)
    # Our own (system, component), for COMMAND_ACK target checks; set by the Autopilot.
    own_id: Callable[[], tuple[int, int]] | None = None
    # Re-reading a recorded flight (``uav-vlc analyze``): the same checks, no log lines (the
    # flight's mode changes and autopilot texts were logged when they happened)
    replay: bool = False
    # without a target: lock onto the first autopilot heartbeat (a watcher, the tlog analysis);
    # the companion itself chooses among the claims at start-up (lock)
    auto_lock: bool = True

    def __post_init__(self) -> None:
        # Telemetry before the first heartbeat is normal (streams start before it).
        self._log = _REPLAY_LOG if self.replay else log
        self.rejections = Rejections("telemetry", self._log, quiet=("before_autopilot",))
        self.reanchors = 0
        self._anchor: tuple[float, float, np.ndarray, np.ndarray] | None = None  # t ours, t vehicle, p, v
        self.heartbeat_event = asyncio.Event()
        self.position_event = asyncio.Event()
        self.home_event = asyncio.Event()
        self.mode_event = asyncio.Event()
        self._ack_waiters: dict[int, list[asyncio.Future[Any]]] = {}
        self._msg_waiters: dict[str, list[asyncio.Future[Any]]] = {}
        # before the lock: every (system, component) whose heartbeat claims to be an autopilot,
        # with its last heartbeat (start-up refuses more than one, companion.startup)
        self.claims: dict[tuple[int, int], Any] = {}
        self.claim_event = asyncio.Event()

    def lock(self, system: int, component: int) -> None:
        """From now on only (system, component) is the autopilot; its last heartbeat heard
        (if any) is taken at once."""
        self.target_system, self.target_component = system, component
        self._log.info("autopilot is system %d component %d", system, component)
        hb = self.claims.get((system, component))
        if hb is not None:
            self.on_message(hb)

    # --- listener --------------------------------------------------------------------
    def is_from_autopilot(self, m: Any) -> bool:
        """The frame carries the autopilot's system and component id (after the lock)."""
        return bool(self.target_system) and (m.get_srcSystem(), m.get_srcComponent()) == (
            self.target_system, self.target_component)

    def _source_ok(self, m: Any, t: str) -> bool:
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        if t == "HEARTBEAT" and self.target_system == 0:
            if m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or m.type in (
                    mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER):
                self.rejections.reject("not_an_autopilot", f"heartbeat of {src_sys}/{src_comp}")
                return False
            if (src_sys, src_comp) not in self.claims:
                self._log.info("system %d component %d claims to be an autopilot", src_sys, src_comp)
            self.claims[(src_sys, src_comp)] = m
            self.claim_event.set()
            if self.auto_lock:
                self.target_system, self.target_component = src_sys, src_comp
                self._log.info("autopilot is system %d component %d", src_sys, src_comp)
        if self.target_system == 0:
            self.rejections.reject("before_autopilot", f"{t} from {src_sys}/{src_comp}")
            return False
        if src_sys != self.target_system:
            self.rejections.reject("other_system", f"{t} from system {src_sys} (ours: {self.target_system})")
            return False
        if src_comp != self.target_component:
            self.rejections.reject("other_component", f"{t} from {src_sys}/{src_comp}")
            return False
        return True

    def _reject(self, reason: str, t: str, values: Any) -> None:
        self.rejections.reject(reason, f"{t} {values}")

    def _position(self, m: Any) -> None:
        t = "LOCAL_POSITION_NED"
        raw = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if not all(math.isfinite(x) for x in raw):
            return self._reject("non_finite", t, raw)
        p, v = ned_to_enu(raw[:3]), ned_to_enu(raw[3:])
        lim = self.limits
        if not lim.position_ok(p) or float(np.linalg.norm(v)) > lim.max_speed_m_s:
            return self._reject("out_of_bounds", t, raw)
        now, tv = self.clock(), m.time_boot_ms / 1000.0
        a = self._anchor
        if a is not None and now - a[0] < lim.reanchor_s:
            dt_ours, dt_vehicle = max(0.0, now - a[0]), tv - a[1]
            if dt_vehicle < -0.5:
                return self._reject("time_backwards", t, f"time_boot_ms {m.time_boot_ms}")
            if dt_vehicle > 2.0 * dt_ours + lim.time_slack_s:
                return self._reject("time_jump", t, f"time_boot_ms {m.time_boot_ms}")
            dt = max(0.0, min(dt_ours, dt_vehicle))
            if float(np.linalg.norm(p - a[2])) > lim.plausible_speed_m_s * dt + lim.jump_slack_m:
                return self._reject("implausible_jump", t, f"{np.round(p, 2).tolist()} from "
                                    f"{np.round(a[2], 2).tolist()} in {dt:.2f} s")
            if float(np.linalg.norm(v - a[3])) > lim.plausible_accel_m_s2 * dt + lim.velocity_slack_m_s:
                return self._reject("implausible_velocity", t, f"{np.round(v, 2).tolist()} from "
                                    f"{np.round(a[3], 2).tolist()} in {dt:.2f} s")
        elif a is not None:
            self.reanchors += 1
            self._log.warning("no position accepted for %.1f s: taking %s as it is", now - a[0],
                        np.round(p, 2).tolist())
        self._anchor = (now, tv, p, v)
        self.pos_m, self.vel_m_s, self.pos_time_s = p, v, tv
        self.last_position_s = self.clock()
        self.history.append(TelemetrySample(self.pos_time_s, self.pos_m, self.vel_m_s))
        self.position_event.set()

    def _home(self, m: Any) -> None:
        raw = (m.x, m.y, m.z)
        if not all(math.isfinite(x) for x in raw):
            return self._reject("non_finite", "HOME_POSITION", raw)
        h = ned_to_enu(raw)
        if not self.limits.position_ok(h):
            return self._reject("out_of_bounds", "HOME_POSITION", raw)
        self.home_enu_m = h
        self.home_set = True
        self.home_event.set()

    def _ack_for_us(self, m: Any) -> bool:
        own = self.own_id() if self.own_id is not None else None
        ts, tc = getattr(m, "target_system", 0), getattr(m, "target_component", 0)
        if own is not None and (ts not in (0, own[0]) or tc not in (0, own[1])):
            self.rejections.reject("not_for_us", f"COMMAND_ACK to {ts}/{tc}")
            return False
        return True

    def on_message(self, m: Any) -> None:
        t = m.get_type()
        if not self._source_ok(m, t):
            return
        if t == "HEARTBEAT":
            if self.flavor is None:
                try:
                    self.flavor = flavor_of(m.autopilot)
                except ValueError as exc:
                    self._log.warning("%s", exc)
                    return
            if self.custom_mode != -1 and self.flavor.mode_key(m.custom_mode) != self.flavor.mode_key(self.custom_mode):
                self.mode_changes += 1
                self._log.info("mode %s -> %s", self.flavor.mode_name(self.custom_mode),
                         self.flavor.mode_name(m.custom_mode))
                self.mode_event.set()
            self.custom_mode = m.custom_mode
            self.base_mode = m.base_mode
            self.system_status = m.system_status
            self.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            self.last_heartbeat_s = self.clock()
            self.heartbeats += 1
            self.heartbeat_event.set()
        elif t == "LOCAL_POSITION_NED":
            self._position(m)
        elif t == "HOME_POSITION":
            self._home(m)
        elif t == "SYS_STATUS" or t == "BATTERY_STATUS":
            if m.battery_remaining > 100 or m.battery_remaining < -1:  # int8; -1 = unknown
                return self._reject("out_of_bounds", t, f"battery_remaining {m.battery_remaining}")
            if m.battery_remaining >= 0:
                self.battery_pct = float(m.battery_remaining)
        elif t == "EXTENDED_SYS_STATE":
            if m.landed_state not in _LANDED_STATES:
                return self._reject("out_of_bounds", t, f"landed_state {m.landed_state}")
            self.landed_state = m.landed_state
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self.statustext.append(text)
            self._log.info("autopilot: %s", text.rstrip("\x00"))
        elif t == "COMMAND_ACK":
            if not self._ack_for_us(m):
                return
            for fut in self._ack_waiters.pop(m.command, []):
                if not fut.done():
                    fut.set_result(m)
        if t in self._msg_waiters:
            for fut in self._msg_waiters.pop(t):
                if not fut.done():
                    fut.set_result(m)

    # --- waiting ---------------------------------------------------------------------
    def expect_ack(self, command: int) -> asyncio.Future[Any]:
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._ack_waiters.setdefault(command, []).append(fut)
        return fut

    def expect(self, msg_type: str) -> asyncio.Future[Any]:
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._msg_waiters.setdefault(msg_type, []).append(fut)
        return fut

    # --- derived ---------------------------------------------------------------------
    @property
    def have_position(self) -> bool:
        return bool(np.all(np.isfinite(self.pos_m)))

    @property
    def in_our_mode(self) -> bool:
        return self.flavor is not None and self.custom_mode >= 0 and self.flavor.is_our_mode(self.custom_mode)

    @property
    def mode_name(self) -> str:
        if self.flavor is None or self.custom_mode < 0:
            return "?"
        return self.flavor.mode_name(self.custom_mode)

    def position_age_s(self) -> float:
        """Mission seconds since the last LOCAL_POSITION_NED (inf before the first)."""
        if self.last_position_s is None:
            return float("inf")
        return self.clock() - self.last_position_s

    def heartbeat_age_s(self) -> float:
        """Mission seconds since the last autopilot heartbeat (inf before the first)."""
        if self.last_heartbeat_s is None:
            return float("inf")
        return self.clock() - self.last_heartbeat_s
