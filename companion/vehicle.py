"""What the companion knows about the vehicle, from the autopilot's own telemetry.

:class:`VehicleState` is a listener on the link: every message updates it synchronously,
and events (`heartbeat`, `position`, `home`) wake whoever waits. :class:`Flavor` holds the
autopilot-specific numbers (PX4 vs ArduCopter modes). Positions are kept in ENU (x east,
y north, z up, metres, origin at home) via :mod:`companion.frames`.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.frames import ned_to_enu

log = logging.getLogger(__name__)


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


@dataclass
class TelemetrySample:
    """One LOCAL_POSITION_NED sample in ENU: t_s (vehicle boot time), pos_m [3], vel_m_s [3]."""

    t_s: float
    pos_m: np.ndarray
    vel_m_s: np.ndarray


@dataclass
class VehicleState:
    """Latest telemetry; updated by :meth:`on_message` (a link listener)."""

    target_system: int = 0  # 0 = lock onto the first autopilot heard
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
    last_heartbeat_monotonic: float = 0.0
    last_position_monotonic: float = 0.0
    heartbeats: int = 0
    mode_changes: int = 0
    statustext: deque[str] = field(default_factory=lambda: deque(maxlen=50))
    history: deque[TelemetrySample] = field(default_factory=lambda: deque(maxlen=200_000))

    def __post_init__(self) -> None:
        self.heartbeat_event = asyncio.Event()
        self.position_event = asyncio.Event()
        self.home_event = asyncio.Event()
        self.mode_event = asyncio.Event()
        self._ack_waiters: dict[int, list[asyncio.Future[Any]]] = {}
        self._msg_waiters: dict[str, list[asyncio.Future[Any]]] = {}

    # --- listener --------------------------------------------------------------------
    def on_message(self, m: Any) -> None:
        t = m.get_type()
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        if t == "HEARTBEAT":
            if m.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or m.type in (
                    mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER):
                return
            if self.target_system == 0:
                self.target_system = src_sys
                self.target_component = src_comp
            if src_sys != self.target_system or src_comp != self.target_component:
                return
            if self.flavor is None:
                try:
                    self.flavor = flavor_of(m.autopilot)
                except ValueError as exc:
                    log.warning("%s", exc)
                    return
            if self.custom_mode != -1 and self.flavor.mode_key(m.custom_mode) != self.flavor.mode_key(self.custom_mode):
                self.mode_changes += 1
                log.info("mode %s -> %s", self.flavor.mode_name(self.custom_mode),
                         self.flavor.mode_name(m.custom_mode))
                self.mode_event.set()
            self.custom_mode = m.custom_mode
            self.base_mode = m.base_mode
            self.system_status = m.system_status
            self.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            self.last_heartbeat_monotonic = time.monotonic()
            self.heartbeats += 1
            self.heartbeat_event.set()
        elif self.target_system and src_sys != self.target_system:
            return
        elif t == "LOCAL_POSITION_NED":
            self.pos_m = ned_to_enu([m.x, m.y, m.z])
            self.vel_m_s = ned_to_enu([m.vx, m.vy, m.vz])
            self.pos_time_s = m.time_boot_ms / 1000.0
            self.last_position_monotonic = time.monotonic()
            self.history.append(TelemetrySample(self.pos_time_s, self.pos_m, self.vel_m_s))
            self.position_event.set()
        elif t == "HOME_POSITION":
            self.home_enu_m = ned_to_enu([m.x, m.y, m.z])
            self.home_set = True
            self.home_event.set()
        elif t == "SYS_STATUS" or t == "BATTERY_STATUS":
            if m.battery_remaining >= 0:
                self.battery_pct = float(m.battery_remaining)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self.statustext.append(text)
            log.info("autopilot: %s", text.rstrip("\x00"))
        elif t == "COMMAND_ACK":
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
        """Wall seconds since the last LOCAL_POSITION_NED (inf before the first)."""
        if self.last_position_monotonic == 0.0:
            return float("inf")
        return time.monotonic() - self.last_position_monotonic

    def heartbeat_age_s(self) -> float:
        """Wall seconds since the last autopilot heartbeat (inf before the first)."""
        if self.heartbeats == 0:
            return float("inf")
        return time.monotonic() - self.last_heartbeat_monotonic
