"""The mock autopilot: MAVLink endpoint, personality (PX4 / ArduCopter), failsafes and clock.

:class:`MockAutopilot` owns the links, the parameter table and the point-mass vehicle. Sim
time advances either from a wall clock (``speedup`` times wall time, the default) or only by
explicit :meth:`MockAutopilot.step` / :meth:`MockAutopilot.advance` calls (``step_mode``),
which makes tests deterministic. All timeouts (COM_OF_LOSS_T, GUID_TIMEOUT, link loss) are
in sim time.

Frame: LOCAL_NED with origin at home on the ground; lat/lon are derived from it with a
local flat-earth approximation (error < 1 mm over a few hundred metres).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import random
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import transport
from sitl_mock.modes import (
    DEFAULT_HOME,
    DEFAULT_LINKS,
    PX4_OFFBOARD_LOSS_ACTIONS,
    Behaviour,
    Flavor,
    Mode,
    mode_by_custom,
    mode_by_name,
)
from sitl_mock.parameters import ParamError, ParamTable
from sitl_mock.telemetry import (
    _AP_STREAM_GROUPS,
    ARDUPILOT_DEFAULT_RATES_HZ,
    HEALTH_BITS,
    PX4_DEFAULT_RATES_HZ,
    TelemetryMixin,
)
from sitl_mock.vehicle import Battery, PointMass, Target, VehicleLimits

log = logging.getLogger(__name__)
client_log = logging.getLogger("sitl_mock.clients")  # one line when a client appears or is lost

SIGNING_EPOCH_S = 1420070400  # 2015-01-01, the MAVLink signing timestamp origin
CLIENT_LOST_WALL_S = 3.0
_SUBSTEPS_PER_YIELD = 5  # at most 0.1 s of sim between two looks at the sockets

# MAV_RESULT
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

# MAV_LANDED_STATE
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDING = mavlink.MAV_LANDED_STATE_LANDING



class MockError(ValueError):
    """A bad configuration of the mock (one line, names the bad value)."""


@dataclass
class Faults:
    """Injected faults; may be changed while the mock runs. Times are sim seconds since boot.

    link_drops: (start_s, duration_s) windows in which no byte goes in or out;
    heartbeat_silences: windows in which no HEARTBEAT is sent; deny_commands: MAV_CMD ids
    answered DENIED; packet_loss: probability of dropping each packet (both directions);
    failed_health: sensor names (see ``HEALTH_BITS``) reported unhealthy; wind_ned_m_s.
    """

    link_drops: list[tuple[float, float]] = field(default_factory=list)
    heartbeat_silences: list[tuple[float, float]] = field(default_factory=list)
    deny_commands: set[int] = field(default_factory=set)
    packet_loss: float = 0.0
    failed_health: set[str] = field(default_factory=set)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0.0 <= self.packet_loss < 1.0:
            raise MockError(f"packet_loss must be in [0, 1), got {self.packet_loss!r}")
        for name in self.failed_health:
            if name not in HEALTH_BITS:
                raise MockError(f"unknown health bit {name!r}; one of {', '.join(HEALTH_BITS)}")
        if len(self.wind_ned_m_s) != 3 or not all(math.isfinite(w) for w in self.wind_ned_m_s):
            raise MockError(f"wind must be 3 finite numbers (N, E, D m/s), got {self.wind_ned_m_s!r}")
        for t0, dur in [*self.link_drops, *self.heartbeat_silences]:
            if not (math.isfinite(t0) and math.isfinite(dur) and t0 >= 0 and dur > 0):
                raise MockError(f"fault window must be START>=0:DURATION>0, got {t0}:{dur}")

    @staticmethod
    def _inside(windows: Iterable[tuple[float, float]], t: float) -> bool:
        return any(t0 <= t < t0 + d for t0, d in windows)

    def link_dropped(self, t: float) -> bool:
        return self._inside(self.link_drops, t)

    def heartbeat_silent(self, t: float) -> bool:
        return self._inside(self.heartbeat_silences, t)


@dataclass(frozen=True)
class MockConfig:
    """Configuration of one mock vehicle (validated in ``__post_init__``).

    battery_capacity_wh: usable pack energy, default 74 Wh (4S 5000 mAh LiPo at 14.8 V, a
    typical pack for a 2 kg quad; at Zeng's 168.5 W hover plus 15 W avionics it lasts ~24 min).
    """

    flavor: Flavor | str = Flavor.PX4
    links: tuple[str, ...] = DEFAULT_LINKS
    sysid: int = 1
    compid: int = 1
    speedup: float = 1.0
    home: tuple[float, float, float] = DEFAULT_HOME
    profile: str = "physical"
    battery_capacity_wh: float = 74.0
    battery_start_pct: float = 100.0
    params: Mapping[str, float] = field(default_factory=dict)
    ready_after_s: float = 3.0
    signing_key: bytes | None = None
    seed: int = 0
    physics_dt_s: float = 0.02
    step_mode: bool = False
    limits: VehicleLimits = field(default_factory=VehicleLimits)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "flavor", Flavor(self.flavor))
        except ValueError:
            raise MockError(f"flavor must be 'px4' or 'ardupilot', got {self.flavor!r}") from None
        if not 1 <= self.sysid <= 255:
            raise MockError(f"sysid must be in 1..255, got {self.sysid!r}")
        if not 1 <= self.compid <= 255:
            raise MockError(f"compid must be in 1..255, got {self.compid!r}")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise MockError(f"speedup must be > 0, got {self.speedup!r}")
        lat, lon, alt = self.home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            raise MockError(f"home must be LAT,LON,ALT with |lat|<=90, |lon|<=180, got {self.home!r}")
        if not (math.isfinite(self.battery_capacity_wh) and self.battery_capacity_wh > 0):
            raise MockError(f"battery capacity must be > 0 Wh, got {self.battery_capacity_wh!r}")
        if not 0 <= self.battery_start_pct <= 100:
            raise MockError(f"battery start must be 0..100 %, got {self.battery_start_pct!r}")
        if not (math.isfinite(self.ready_after_s) and self.ready_after_s >= 0):
            raise MockError(f"ready_after_s must be >= 0, got {self.ready_after_s!r}")
        if not 0.001 <= self.physics_dt_s <= 0.1:
            raise MockError(f"physics_dt_s must be in [0.001, 0.1], got {self.physics_dt_s!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise MockError(f"signing key must be 32 bytes, got {len(self.signing_key)}")
        for url in self.links:
            transport.parse_url(url)  # raises LinkError (a ValueError) with the bad URL


@dataclass
class Setpoint:
    """The last external setpoint (NED), decoded from SET_POSITION_TARGET_*."""

    pos_m: tuple[float, float, float] | None
    vel_m_s: tuple[float, float, float] | None
    acc_m_s2: tuple[float, float, float] | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    t_s: float


@dataclass
class _Peer:
    parser: Any
    first_wall: float
    last_wall: float
    sysid: int = 0
    compid: int = 0
    lost: bool = False
    rejected: int = 0  # frames its parser rejected for their signature, so far


class _LinkState:
    """One link: its encoder (sequence numbers, signing), stream schedule and peers."""

    def __init__(self, link: transport.Link, index: int, mock: MockAutopilot) -> None:
        self.link = link
        self.index = index
        self.mav = mavlink.MAVLink(self, srcSystem=mock.config.sysid, srcComponent=mock.config.compid)
        self.intervals: dict[int, float] = {}
        self.next_due: dict[int, float] = {}
        self.peers: dict[Any, _Peer] = {}
        self._mock = mock

    def write(self, data: bytes) -> None:  # file interface for MAVLink.send
        self._mock._transmit(self, data)

    def set_rate(self, msg_id: int, interval_s: float | None, now: float) -> None:
        if interval_s is None or interval_s <= 0:
            self.intervals.pop(msg_id, None)
            self.next_due.pop(msg_id, None)
        else:
            self.intervals[msg_id] = interval_s
            self.next_due[msg_id] = now


class MockAutopilot(TelemetryMixin):
    """A MAVLink vehicle with a PX4 or ArduCopter personality.

    Use ``async with MockAutopilot(MockConfig(...)) as mock:`` or ``await mock.start()`` /
    ``await mock.stop()``. In step mode advance time with ``mock.step(dt_s)`` (synchronous)
    or ``await mock.advance(dt_s)`` (yields to the event loop between physics steps so
    socket traffic is handled).
    """

    def __init__(self, config: MockConfig | None = None, faults: Faults | None = None) -> None:
        from vlc.params import profile

        self.config = config or MockConfig()
        self.flavor: Flavor = Flavor(self.config.flavor)
        self.faults = faults or Faults()
        try:
            self.params = ParamTable(self.flavor, self.config.params)
        except ParamError as exc:
            raise MockError(str(exc)) from None
        if self.flavor is Flavor.ARDUPILOT and "SYSID_THISMAV" in self.params:
            self.params._values["SYSID_THISMAV"] = float(self.config.sysid)
        try:
            rotor = profile(self.config.profile).rotor
        except ValueError as exc:
            raise MockError(str(exc)) from None
        cap = self.config.battery_capacity_wh
        self.vehicle = PointMass(
            rotor=rotor, battery=Battery(cap, cap * self.config.battery_start_pct / 100.0),
            limits=self.config.limits)
        self._rng = random.Random(self.config.seed)
        self._t = 0.0
        self._links: list[_LinkState] = []
        self._clock_task: asyncio.Task[None] | None = None
        self._running = False
        self._wall_start = time.time()
        self.counters: dict[str, int] = {
            "rx_packets": 0, "rx_bad": 0, "rx_dropped_fault": 0, "rx_rejected_signature": 0,
            "tx_packets": 0, "tx_dropped_fault": 0, "bad_setpoints": 0, "handler_errors": 0,
            "commands": 0, "duplicate_commands": 0,
        }
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=200)
        self._signing_key = self.config.signing_key
        # mode / flight state
        self.mode: Mode = mode_by_name(self.flavor, "AUTO.LOITER" if self.flavor is Flavor.PX4 else "STABILIZE")
        self._hold_pos: tuple[float, float, float] | None = None
        self._takeoff_alt_m = 0.0
        self._takeoff_xy: tuple[float, float] = (0.0, 0.0)
        self._guided_takeoff = False
        self._rtl_phase = "climb"
        self._rtl_alt_m = 0.0
        self._flew_since_arm = False
        self._armed_t = 0.0
        self._landed_t: float | None = None
        self._setpoint: Setpoint | None = None
        self._sp_times: deque[float] = deque()  # setpoint arrival times of the last ~1.5 s
        self._guided_stopped = False
        self._last_gcs_hb: float | None = None
        self._gcs_failsafe = False
        self._fence_breached = False
        self._battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._was_ready = False
        self._last_cmd: dict[tuple[int, int, int], tuple[tuple[float, ...], float, int]] = {}
        self._ap_timesync_next = 0.0
        self.on_mode_change: Callable[[Mode], None] | None = None
        self._builders = self._make_builders()
        self._peers_checked_t = 0.0

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> MockAutopilot:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Open all links (LinkError on failure) and, unless in step mode, start the clock."""
        if self._running:
            return
        try:
            for url in self.config.links:
                await self._add_link(url)
        except Exception:
            await self._close_links()
            raise
        self._running = True
        if not self.config.step_mode:
            self._clock_task = asyncio.get_running_loop().create_task(self._clock())

    async def stop(self) -> None:
        """Stop the clock and close all links."""
        self._running = False
        if self._clock_task is not None:
            self._clock_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._clock_task
            self._clock_task = None
        await self._close_links()

    async def _close_links(self) -> None:
        for ls in self._links:
            try:
                await ls.link.close()
            except Exception as exc:  # closing must not mask the reason we stop
                log.debug("closing %s: %s", ls.link.url, exc)
        self._links.clear()

    async def _add_link(self, url: str) -> _LinkState:
        link = transport.make_link(url, self._on_bytes)
        await link.open()
        ls = _LinkState(link, len(self._links), self)
        rates = PX4_DEFAULT_RATES_HZ if self.flavor is Flavor.PX4 else ARDUPILOT_DEFAULT_RATES_HZ
        for msg_id, hz in rates.items():
            ls.set_rate(msg_id, 1.0 / hz, self._t)
        self._apply_signing(ls)
        self._links.append(ls)
        log.info("link open: %s", link.url)
        return ls

    async def add_link(self, url: str) -> transport.Link:
        """Open one more link while running; returns it (``MemoryLink`` for ``"memory"``)."""
        return (await self._add_link(url)).link

    @property
    def links(self) -> list[transport.Link]:
        return [ls.link for ls in self._links]

    @property
    def link_urls(self) -> list[str]:
        """Resolved URLs (actual ports, pty paths)."""
        return [ls.link.url for ls in self._links]

    # ------------------------------------------------------------------ time
    @property
    def sim_time_s(self) -> float:
        return self._t

    @property
    def time_boot_ms(self) -> int:
        return int(self._t * 1000.0) & 0xFFFFFFFF

    def step(self, dt_s: float) -> None:
        """Advance sim time by ``dt_s`` seconds (whole physics steps; step mode or not)."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be >= 0, got {dt_s!r}")
        n = round(dt_s / self.config.physics_dt_s)
        for _ in range(n):
            self._tick(self.config.physics_dt_s)

    async def advance(self, dt_s: float, until: Callable[[], bool] | None = None) -> bool:
        """Advance ``dt_s`` sim seconds, yielding to the loop between steps; stop early when
        ``until()`` becomes true. Returns whether ``until`` was met (True when none given)."""
        n = round(dt_s / self.config.physics_dt_s)
        for _ in range(n):
            if until is not None and until():
                return True
            self._tick(self.config.physics_dt_s)
            await asyncio.sleep(0)
        return until() if until is not None else True

    async def _clock(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self.config.physics_dt_s
        speed = self.config.speedup
        wall0, sim0 = loop.time(), self._t
        min_sleep = 0.002
        while True:
            target = sim0 + (loop.time() - wall0) * speed
            if target - self._t > max(2.0, 0.25 * speed):  # stalled > 0.25 s wall: re-anchor, no burst
                wall0, sim0 = loop.time(), self._t
                target = self._t
            n = 0
            while self._t + dt <= target + 1e-9 and n < _SUBSTEPS_PER_YIELD:
                self._tick(dt)
                n += 1
            if n >= _SUBSTEPS_PER_YIELD:
                # behind: let queued datagrams in between bursts of physics so that their
                # sim arrival times stay close to the truth, then continue catching up
                await asyncio.sleep(0)
                continue
            await asyncio.sleep(max(min_sleep, (self._t + dt - target) / speed))

    # ------------------------------------------------------------------ state for callers
    @property
    def armed(self) -> bool:
        return self.vehicle.armed

    @property
    def ready(self) -> bool:
        """Pre-arm checks pass (position estimate, healthy sensors, battery)."""
        return not self._prearm_failures()

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        p = self.vehicle.pos_m
        return (p[0], p[1], p[2])

    @property
    def landed_state(self) -> int:
        v = self.vehicle
        if v.on_ground:
            return ON_GROUND
        b = self.mode.behaviour
        if b is Behaviour.TAKEOFF or (self._guided_takeoff and b is Behaviour.EXTERNAL):
            return TAKEOFF
        if b is Behaviour.LAND or (b is Behaviour.RTL and self._rtl_phase == "land"):
            return LANDING
        return IN_AIR

    # ------------------------------------------------------------------ physics tick
    def _tick(self, dt: float) -> None:
        self._t += dt
        t = self._t
        try:
            self._supervise(t)
            target = self._control()
            self.vehicle.step(dt, target, self.faults.wind_ned_m_s)
            self._after_physics(t)
        except Exception:  # a flight loop never dies on a bug in one branch
            self.counters["handler_errors"] += 1
            n = self.counters["handler_errors"]
            if n <= 5 or n % 1000 == 0:  # do not flood the log at 50 Hz x speedup
                log.exception("sitl_mock tick failed (%d so far)", n)
        self._emit_streams(t)

    def _supervise(self, t: float) -> None:
        ready = self.ready
        if ready and not self._was_ready:
            self._was_ready = True
            self.statustext(6, "EKF3 IMU0 is using GPS" if self.flavor is Flavor.ARDUPILOT
                            else "home set")
            self._broadcast(self._msg_home())  # both send HOME_POSITION once the origin is set
            if self.flavor is Flavor.ARDUPILOT:
                self._broadcast(self._msg_origin())
        self._check_battery()  # also on the ground: a critical battery blocks arming
        if not self.armed:
            return
        v = self.vehicle
        # PX4 offboard loss
        if self.flavor is Flavor.PX4 and self.mode.name == "OFFBOARD":
            last = self._setpoint.t_s if self._setpoint else -1e9
            if t - last > self.params["COM_OF_LOSS_T"]:
                act = int(self.params["COM_OBL_RC_ACT"])
                self.statustext(4, "Failsafe: offboard signal lost")
                self._px4_failsafe(act)
        # ArduCopter GUIDED velocity timeout
        if (self.flavor is Flavor.ARDUPILOT and self.mode.name == "GUIDED" and self._setpoint
                and self._setpoint.pos_m is None and not self._guided_stopped
                and t - self._setpoint.t_s > self.params["GUID_TIMEOUT"]):
            self._guided_stopped = True
            self._hold_pos = self.position_ned_m
        # GCS link loss
        if self._last_gcs_hb is not None and not v.on_ground:
            if self.flavor is Flavor.PX4:
                act, timeout = int(self.params["NAV_DLL_ACT"]), self.params["COM_DL_LOSS_T"]
            else:
                act, timeout = int(self.params["FS_GCS_ENABLE"]), self.params["FS_GCS_TIMEOUT"]
            if act and not self._gcs_failsafe and t - self._last_gcs_hb > timeout:
                self._gcs_failsafe = True
                self.statustext(2, "Failsafe: data link lost" if self.flavor is Flavor.PX4 else "GCS Failsafe")
                if self.flavor is Flavor.PX4:
                    self._px4_failsafe({1: 5, 2: 3, 3: 4, 5: 6, 6: 7}.get(act, 5))
                else:
                    self._failsafe_to("LAND" if act == 5 else "RTL")
        self._check_fence()

    def _px4_failsafe(self, action: int) -> None:
        """Apply a COM_OBL_RC_ACT-style action code (6 terminate, 7 disarm)."""
        if action in (6, 7):
            self._disarm("failsafe")
            return
        self._failsafe_to(PX4_OFFBOARD_LOSS_ACTIONS.get(action, "AUTO.LOITER"))

    def _failsafe_to(self, name: str) -> None:
        """Switch mode for a failsafe, never undoing a more conservative one in progress:
        a landing stays a landing, a return only gives way to a landing."""
        target = mode_by_name(self.flavor, name)
        current = self.mode.behaviour
        if current is Behaviour.LAND and target != self.mode:
            return
        if current is Behaviour.RTL and target.behaviour is not Behaviour.LAND:
            return
        self._set_mode(target)

    def _check_battery(self) -> None:
        frac = self.vehicle.battery.fraction
        if self.flavor is Flavor.PX4:
            level = 3 if frac <= self.params["BAT_EMERGEN_THR"] else 2 if frac <= self.params["BAT_CRIT_THR"] \
                else 1 if frac <= self.params["BAT_LOW_THR"] else 0
            if level <= self._battery_level:
                return
            self._battery_level = level
            names = {1: "Low battery level", 2: "Critical battery level", 3: "Emergency battery level"}
            self.statustext(4 if level == 1 else 2, names[level])
            act = int(self.params["COM_LOW_BAT_ACT"])
            if self.vehicle.on_ground or not self.armed:
                return
            if level >= 2 and act in (1, 3) and not (act == 3 and level == 3):
                self._failsafe_to("AUTO.RTL")
            elif (level >= 2 and act == 2) or (level == 3 and act == 3):
                self._failsafe_to("AUTO.LAND")
        else:
            cap = self.params["BATT_CAPACITY"]
            remaining_mah = cap * frac
            low, crt = self.params["BATT_LOW_MAH"], self.params["BATT_CRT_MAH"]
            level = 2 if crt > 0 and remaining_mah <= crt else 1 if low > 0 and remaining_mah <= low else 0
            if level <= self._battery_level:
                return
            self._battery_level = level
            self.statustext(2, f"Battery 1 is {'critical' if level == 2 else 'low'} {self.vehicle.battery.voltage_v:.2f}V used {self.vehicle.battery.consumed_mah:.0f} mAh")
            act = int(self.params["BATT_FS_CRT_ACT" if level == 2 else "BATT_FS_LOW_ACT"])
            if self.vehicle.on_ground or not self.armed or act == 0:
                return
            self._failsafe_to("LAND" if act == 1 else "RTL")

    def _check_fence(self) -> None:
        p = self.vehicle.pos_m
        dist = math.hypot(p[0], p[1])
        alt = -p[2]
        if self.flavor is Flavor.PX4:
            hor, ver = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
            out = (hor > 0 and dist > hor) or (ver > 0 and alt > ver)
            inside = (hor <= 0 or dist < hor - 1.0) and (ver <= 0 or alt < ver - 1.0)
        else:
            if not self.params["FENCE_ENABLE"]:
                return
            ftype = int(self.params["FENCE_TYPE"])
            rad, amax = self.params["FENCE_RADIUS"], self.params["FENCE_ALT_MAX"]
            out = bool((ftype & 2 and dist > rad) or (ftype & 1 and alt > amax))
            inside = not ((ftype & 2 and dist > rad - 2.0) or (ftype & 1 and alt > amax - 1.0))
        if out and not self._fence_breached:
            self._fence_breached = True
            self.statustext(2, "Geofence violated" if self.flavor is Flavor.PX4 else "Fence Breached")
            if self.flavor is Flavor.PX4:
                act = int(self.params["GF_ACTION"])
                target = {2: "AUTO.LOITER", 3: "AUTO.RTL", 5: "AUTO.LAND"}.get(act)
                if act == 4:
                    self._disarm("geofence termination")
                elif target:
                    self._failsafe_to(target)
            else:
                act = int(self.params["FENCE_ACTION"])
                target = {1: "RTL", 2: "LAND", 3: "RTL", 4: "BRAKE", 5: "LAND"}.get(act)
                if target:
                    self._failsafe_to(target)
        elif self._fence_breached and inside:
            self._fence_breached = False

    def _speed_target(self, tgt: Target) -> Target:
        p = self.params
        if self.flavor is Flavor.PX4:
            tgt.speed_xy_m_s = p["MPC_XY_VEL_MAX"]
            tgt.climb_m_s = p["MPC_Z_VEL_MAX_UP"]
            tgt.descent_m_s = p["MPC_Z_VEL_MAX_DN"]
            tgt.accel_xy_m_s2 = p["MPC_ACC_HOR_MAX"]
            tgt.accel_z_m_s2 = p["MPC_ACC_UP_MAX"]
        else:
            tgt.speed_xy_m_s = p["WPNAV_SPEED"] / 100.0
            tgt.climb_m_s = p["WPNAV_SPEED_UP"] / 100.0
            tgt.descent_m_s = p["WPNAV_SPEED_DN"] / 100.0
            tgt.accel_xy_m_s2 = p["WPNAV_ACCEL"] / 100.0
            tgt.accel_z_m_s2 = max(p["WPNAV_ACCEL_Z"] / 100.0, 2.0)
        return tgt

    def _land_speed(self) -> float:
        if self.flavor is Flavor.PX4:
            return self.params["MPC_LAND_SPEED"]
        above = -self.vehicle.pos_m[2] > 10.0
        return (self.params["WPNAV_SPEED_DN"] if above else self.params["LAND_SPEED"]) / 100.0

    def _hold(self) -> tuple[float, float, float]:
        if self._hold_pos is None:
            self._hold_pos = self.position_ned_m
        return self._hold_pos

    def _control(self) -> Target | None:
        v = self.vehicle
        if not v.armed:
            return None
        b = self.mode.behaviour
        tgt = self._speed_target(Target())
        yaw = v.yaw_rad
        if b is Behaviour.HOLD:
            tgt.pos_m = self._hold()
            if v.on_ground:  # no sticks: a manual mode on the ground stays there
                tgt.pos_m = (tgt.pos_m[0], tgt.pos_m[1], 0.0)
            tgt.yaw_rad = yaw
        elif b is Behaviour.TAKEOFF:
            tgt.pos_m = (self._takeoff_xy[0], self._takeoff_xy[1], -self._takeoff_alt_m)
            tgt.climb_m_s = min(tgt.climb_m_s, self.params["MPC_TKO_SPEED"])
            tgt.yaw_rad = yaw
        elif b is Behaviour.EXTERNAL:
            if self._guided_takeoff:
                tgt.pos_m = (self._takeoff_xy[0], self._takeoff_xy[1], -self._takeoff_alt_m)
            elif self._setpoint is None or self._guided_stopped:
                tgt.pos_m = self._hold()
                if v.on_ground and self._setpoint is None:
                    tgt.pos_m = (tgt.pos_m[0], tgt.pos_m[1], 0.0)
            else:
                sp = self._setpoint
                tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2 = sp.pos_m, sp.vel_m_s, sp.acc_m_s2
                tgt.yaw_rad, tgt.yaw_rate_rad_s = sp.yaw_rad, sp.yaw_rate_rad_s
        elif b is Behaviour.LAND:
            hx, hy, _ = self._hold()
            tgt.pos_m = None
            tgt.vel_m_s = (0.4 * (hx - v.pos_m[0]), 0.4 * (hy - v.pos_m[1]), self._land_speed())
            tgt.descent_m_s = self._land_speed()
        elif b is Behaviour.RTL:
            self._rtl_target(tgt)
        return tgt

    def _rtl_target(self, tgt: Target) -> None:
        v = self.vehicle
        if self._rtl_phase == "climb":
            hx, hy, _ = self._hold()
            tgt.pos_m = (hx, hy, -self._rtl_alt_m)
            if abs(v.pos_m[2] + self._rtl_alt_m) < 0.3:
                self._rtl_phase = "return"
        if self._rtl_phase == "return":
            tgt.pos_m = (0.0, 0.0, -self._rtl_alt_m)
            if math.hypot(v.pos_m[0], v.pos_m[1]) < 0.5 and math.hypot(v.vel_m_s[0], v.vel_m_s[1]) < 0.3:
                self._rtl_phase = "land"
        if self._rtl_phase == "land":
            tgt.pos_m = None
            tgt.vel_m_s = (-0.4 * v.pos_m[0], -0.4 * v.pos_m[1], self._land_speed())
            tgt.descent_m_s = self._land_speed()

    def _after_physics(self, t: float) -> None:
        v = self.vehicle
        if not v.armed:
            return
        if not v.on_ground:
            self._flew_since_arm = True
            self._landed_t = None
        b = self.mode.behaviour
        top = (self._takeoff_xy[0], self._takeoff_xy[1], -self._takeoff_alt_m)
        if b is Behaviour.TAKEOFF and abs(v.pos_m[2] - top[2]) < 0.2:
            self._set_mode(mode_by_name(self.flavor, "AUTO.LOITER"))
            self._hold_pos = top
        if self._guided_takeoff and abs(v.pos_m[2] - top[2]) < 0.2:
            self._guided_takeoff = False
            self._hold_pos = top
        if v.on_ground:
            if self._flew_since_arm:
                if self._landed_t is None:
                    self._landed_t = t
                    if v.touchdown_speed_m_s > 0:
                        self.statustext(6, f"Landed at {v.touchdown_speed_m_s:.2f} m/s")
                delay = self.params["COM_DISARM_LAND"] if self.flavor is Flavor.PX4 else 2.0
                if delay >= 0 and t - self._landed_t >= delay:
                    self._disarm("landed")
            else:
                delay = self.params["COM_DISARM_PRFLT"] if self.flavor is Flavor.PX4 else self.params["DISARM_DELAY"]
                takeoff_pending = b is Behaviour.TAKEOFF or self._guided_takeoff or (
                    b is Behaviour.EXTERNAL and self._setpoint is not None)
                if delay > 0 and not takeoff_pending and t - self._armed_t >= delay:
                    self._disarm("auto disarm: no takeoff")

    # ------------------------------------------------------------------ arming and modes
    def _prearm_failures(self) -> list[str]:
        out = []
        if self._t < self.config.ready_after_s:
            out.append("Need Position Estimate" if self.flavor is Flavor.ARDUPILOT else "no valid position estimate")
        for name in sorted(self.faults.failed_health):
            out.append(f"{name} not healthy")
        lvl = self._battery_level
        if lvl >= 2 or self.vehicle.battery.fraction <= 0.0:
            out.append("Battery below minimum arming level" if self.flavor is Flavor.ARDUPILOT else "low battery")
        return out

    def _arm(self, force: bool) -> tuple[int, str | None]:
        if self.armed:
            return ACCEPTED, None
        fails = self._prearm_failures()
        if fails and not force:
            if self.flavor is Flavor.ARDUPILOT:
                return FAILED, f"PreArm: {fails[0]}"
            return TEMP_REJECTED, f"Arming denied: {fails[0]}"
        v = self.vehicle
        v.armed = True
        self._armed_t = self._t
        self._flew_since_arm = not v.on_ground
        self._landed_t = None
        self._hold_pos = self.position_ned_m
        self.statustext(6, "Arming motors" if self.flavor is Flavor.ARDUPILOT else "Armed by external command")
        log.info("armed (mode %s)", self.mode.name)
        return ACCEPTED, None

    def _disarm(self, why: str) -> None:
        if not self.vehicle.armed:
            return
        self.vehicle.armed = False
        self._guided_takeoff = False
        self._flew_since_arm = False
        self.statustext(6, "Disarming motors" if self.flavor is Flavor.ARDUPILOT else f"Disarmed: {why}")
        log.info("disarmed: %s", why)

    def _set_mode(self, mode: Mode) -> None:
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        self._hold_pos = self.position_ned_m
        self._guided_stopped = False
        if mode.behaviour is not Behaviour.EXTERNAL:
            self._guided_takeoff = False
        if mode.behaviour is Behaviour.RTL:
            v = self.vehicle
            if self.flavor is Flavor.PX4:
                self._rtl_alt_m = max(self.params["RTL_RETURN_ALT"], -v.pos_m[2])
            else:
                self._rtl_alt_m = max(self.params["RTL_ALT"] / 100.0, -v.pos_m[2])
            self._rtl_phase = "climb"
        if mode.behaviour is Behaviour.EXTERNAL and self.flavor is Flavor.ARDUPILOT:
            self._setpoint = None  # a GUIDED entry starts from position hold
        log.info("mode %s -> %s", old.name, mode.name)
        self._send_heartbeat_now()
        if self.on_mode_change is not None:
            self.on_mode_change(mode)

    def set_mode_by_name(self, name: str) -> None:
        """Switch mode from the library side (tests); no pre-conditions checked."""
        self._set_mode(mode_by_name(self.flavor, name))

    def offboard_stream_ok(self) -> bool:
        """PX4 OFFBOARD entry rule: setpoints have streamed at > 2 Hz for the last second."""
        t = self._t
        times = [s for s in self._sp_times if t - s <= 1.0 + 1e-9]
        if len(times) < 3:
            return False
        # the stream must cover the whole second: first setpoint of the window >= 0.8 s ago
        # and no gap longer than 0.5 s inside it
        if t - times[0] < 0.8 - 1e-9:
            return False
        gaps = [b - a for a, b in itertools.pairwise(times)] + [t - times[-1]]
        return max(gaps) <= 0.5

    def _request_mode(self, mode: Mode) -> tuple[int, str | None]:
        v = self.vehicle
        if self.flavor is Flavor.PX4:
            if mode.name == "OFFBOARD" and not self.offboard_stream_ok():
                recent = [round(self._t - s, 3) for s in self._sp_times if self._t - s <= 1.0]
                log.info("OFFBOARD refused: %d setpoints in the last 1 s (ages %s)", len(recent), recent[:3])
                return TEMP_REJECTED, "Switching to Offboard is currently not possible: no offboard signal"
            if mode.behaviour is Behaviour.TAKEOFF:
                if not v.armed:
                    return TEMP_REJECTED, "Takeoff denied: disarmed"
                self._start_px4_takeoff(float("nan"))
                return ACCEPTED, None
        self._set_mode(mode)
        return ACCEPTED, None

    def _start_px4_takeoff(self, amsl_alt: float) -> None:
        rel = amsl_alt - self.config.home[2] if math.isfinite(amsl_alt) else self.params["MIS_TAKEOFF_ALT"]
        self._takeoff_alt_m = max(rel, 1.0)
        self._takeoff_xy = (self.vehicle.pos_m[0], self.vehicle.pos_m[1])
        mode = mode_by_name(self.flavor, "AUTO.TAKEOFF")
        if self.mode == mode:
            return
        self._set_mode(mode)

    # ------------------------------------------------------------------ receive
    def _on_bytes(self, link: transport.Link, data: bytes, peer_key: Any) -> None:
        ls = next((x for x in self._links if x.link is link), None)
        if ls is None:
            return
        if self.faults.link_dropped(self._t) or (
                self.faults.packet_loss > 0 and self._rng.random() < self.faults.packet_loss):
            self.counters["rx_dropped_fault"] += 1
            return
        peer = ls.peers.get(peer_key)
        now_wall = time.monotonic()
        if peer is None:
            parser = mavlink.MAVLink(None, srcSystem=self.config.sysid, srcComponent=self.config.compid)
            parser.robust_parsing = True
            peer = _Peer(parser, now_wall, now_wall)
            self._apply_parser_signing(parser)
            ls.peers[peer_key] = peer
        peer.last_wall = now_wall
        try:
            msgs = peer.parser.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; never let a frame kill the mock
            self.counters["rx_bad"] += 1
            peer.parser.buf = bytearray()
            peer.parser.buf_index = 0
            return
        sig = peer.parser.signing
        rejected = sig.reject_count  # each rejected frame once (bad signature or unsigned)
        if rejected != peer.rejected:
            self.counters["rx_rejected_signature"] += rejected - peer.rejected
            peer.rejected = rejected
        for msg in msgs:
            mid = msg.get_msgId()
            if mid < 0:
                self.counters["rx_bad"] += 1
                continue
            self.counters["rx_packets"] += 1
            if peer.sysid == 0 or peer.lost:
                peer.sysid, peer.compid = msg.get_srcSystem(), msg.get_srcComponent()
                client_log.info("client %d/%d %s on %s", peer.sysid, peer.compid,
                         "back" if peer.lost else "appeared", link.url)
                peer.lost = False
            try:
                self._handle(ls, msg)
            except Exception:
                self.counters["handler_errors"] += 1
                log.debug("handling %s failed", msg.get_type(), exc_info=True)

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.sysid) and tc in (0, self.config.compid)

    def _handle(self, ls: _LinkState, msg: Any) -> None:
        mid = msg.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.config.sysid, self.config.compid):
                self._last_gcs_hb = self._t
                if self._gcs_failsafe:
                    self._gcs_failsafe = False
                    self.statustext(6, "GCS link regained")
            return
        if mid in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            if self._for_me(msg):
                self._handle_command(ls, msg)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if self._for_me(msg):
                self._handle_local_setpoint(ls, msg)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            if self._for_me(msg):
                self._handle_global_setpoint(ls, msg)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_me(msg):
                for i, name in enumerate(self.params):
                    self._send(ls, self._msg_param(name, i))
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_me(msg):
                name = _param_name(msg.param_id)
                if msg.param_index >= 0:
                    name = self.params.name_at(msg.param_index) or ""
                if name in self.params:
                    self._send(ls, self._msg_param(name, self.params.index(name)))
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_me(msg):
                self._handle_param_set(ls, msg)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                self._send(ls, mavlink.MAVLink_timesync_message(tc1=int(self._t * 1e9), ts1=msg.ts1))
        elif mid == mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            if self._for_me(msg) and self.flavor is Flavor.ARDUPILOT:
                self._handle_data_stream(ls, msg)
        elif mid in (mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_MISSION_COUNT,
                     mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL):
            if self._for_me(msg):
                self._handle_mission(ls, msg)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_MODE:
            if msg.target_system == self.config.sysid:
                self._handle_set_mode(msg)
        elif mid == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING and self._for_me(msg):
            self._handle_setup_signing(msg)

    def _handle_mission(self, ls: _LinkState, msg: Any) -> None:
        """The mock stores no mission: it reports an empty one, accepts a clear and refuses
        uploads (MAV_MISSION_UNSUPPORTED), so mission-aware clients do not time out."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = getattr(msg, "mission_type", 0)
        mid = msg.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            self._send(ls, mavlink.MAVLink_mission_count_message(src, comp, 0, mtype))
            return
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_COUNT and msg.count > 0:
            result = mavlink.MAV_MISSION_UNSUPPORTED
        else:
            result = mavlink.MAV_MISSION_ACCEPTED
        self._send(ls, mavlink.MAVLink_mission_ack_message(src, comp, result, mtype))

    def _handle_set_mode(self, msg: Any) -> None:
        """Legacy SET_MODE message: as DO_SET_MODE, but never acknowledged (ArduCopter 4.7 in
        the reference trace switches without an ACK)."""
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return
        mode = mode_by_custom(self.flavor, msg.custom_mode)
        if mode is None:
            if self.flavor is Flavor.ARDUPILOT:
                self.statustext(4, f"No such mode {msg.custom_mode}")
            return
        _, text = self._request_mode(mode)
        if text:
            self.statustext(2, text)

    # ------------------------------------------------------------------ commands
    def _handle_command(self, ls: _LinkState, msg: Any) -> None:
        self.counters["commands"] += 1
        cmd = msg.command
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
            confirmation = 0
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            confirmation = msg.confirmation
        src = (msg.get_srcSystem(), msg.get_srcComponent(), cmd)
        key = tuple(x if math.isfinite(x) else 1e30 for x in p)
        prev = self._last_cmd.get(src)
        if prev is not None and confirmation > 0 and prev[0] == key and self._t - prev[1] < 2.0:
            self.counters["duplicate_commands"] += 1  # a retry: answer again, do not act twice
            self._send(ls, self._ack(msg, prev[2]))
            return
        if cmd in self.faults.deny_commands:
            result, text = DENIED, None
        else:
            result, text = self._execute(ls, cmd, p)
        self._last_cmd[src] = (key, self._t, result)
        if text:
            sev = 2 if result != ACCEPTED else 6
            self.statustext(sev, text)
        self._send(ls, self._ack(msg, result))
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and result == ACCEPTED:
            m = self._build(int(p[0]))
            if m is not None:
                self._send(ls, m)
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and result == ACCEPTED:
            self._send(ls, self._msg_autopilot_version())

    def _ack(self, msg: Any, result: int) -> Any:
        return mavlink.MAVLink_command_ack_message(
            command=msg.command, result=result, progress=0, result_param2=0,
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent())

    def _execute(self, ls: _LinkState, cmd: int, p: list[float]) -> tuple[int, str | None]:
        ap = self.flavor is Flavor.ARDUPILOT
        v = self.vehicle
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _finite(p[1], 0.0) == 21196
            if _finite(p[0], 0.0) >= 0.5:
                return self._arm(force)
            if not v.armed:
                return ACCEPTED, None
            if not v.on_ground and not force:
                return (FAILED, "Disarm: vehicle in flight") if ap else (DENIED, "Disarming denied: not landed")
            self._disarm("external command" if not force else "forced")
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if ap:
                if self.mode.name != "GUIDED" or not v.armed or not v.on_ground:
                    return FAILED, None
                alt = _finite(p[6], 0.0)
                if alt <= 0:
                    return FAILED, None
                self._takeoff_alt_m = alt
                self._takeoff_xy = (v.pos_m[0], v.pos_m[1])
                self._guided_takeoff = True
                self._setpoint = None
                return ACCEPTED, None
            if not v.armed:
                return TEMP_REJECTED, "Takeoff denied: disarmed"
            self._start_px4_takeoff(p[6])
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode(mode_by_name(self.flavor, "LAND" if ap else "AUTO.LAND"))
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(mode_by_name(self.flavor, "RTL" if ap else "AUTO.RTL"))
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            base = int(_finite(p[0], 1.0))
            if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return (FAILED, None) if ap else (UNSUPPORTED, None)
            main = int(_finite(p[1], 0.0))
            if ap:
                m = mode_by_custom(self.flavor, main)
                if m is None:
                    return FAILED, f"No such mode {main}"
            else:
                sub = int(_finite(p[2], 0.0))
                m = mode_by_custom(self.flavor, (main & 0xFF) << 16 | (sub & 0xFF) << 24)
                if m is None:
                    return DENIED, f"Unsupported mode main {main} sub {sub}"
            return self._request_mode(m)
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(_finite(p[0], -1.0))
            interval_us = _finite(p[1], 0.0)
            if self._build_fn(msg_id) is None:
                return DENIED, (f"No ap_message for mavlink id ({msg_id})" if ap else None)
            if interval_us < 0:
                ls.set_rate(msg_id, None, self._t)
            elif interval_us == 0:
                defaults = PX4_DEFAULT_RATES_HZ if not ap else ARDUPILOT_DEFAULT_RATES_HZ
                hz = defaults.get(msg_id)
                ls.set_rate(msg_id, 1.0 / hz if hz else None, self._t)
            else:
                ls.set_rate(msg_id, max(interval_us * 1e-6, self.config.physics_dt_s), self._t)
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(_finite(p[0], -1.0))
            if self._build_fn(msg_id) is None:
                return (DENIED if ap else UNSUPPORTED), None
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ACCEPTED, None
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speed = _finite(p[1], -1.0)
            if speed > 0:
                name = "MPC_XY_VEL_MAX" if not ap else "WPNAV_SPEED"
                try:
                    self.params.set(name, speed if not ap else speed * 100.0)
                except ParamError as exc:
                    return DENIED, str(exc)
            return ACCEPTED, None
        return UNSUPPORTED, None

    # ------------------------------------------------------------------ setpoints
    def _handle_local_setpoint(self, ls: _LinkState, msg: Any) -> None:
        tm = msg.type_mask
        frame = msg.coordinate_frame
        use_pos = (tm & 0b111) != 0b111
        use_vel = (tm & 0b111000) != 0b111000
        use_acc = (tm & 0b111000000) != 0b111000000
        use_yaw = not tm & 1024
        use_rate = not tm & 2048
        vals = []
        if use_pos:
            vals += [msg.x, msg.y, msg.z]
        if use_vel:
            vals += [msg.vx, msg.vy, msg.vz]
        if use_acc:
            vals += [msg.afx, msg.afy, msg.afz]
        if use_yaw:
            vals.append(msg.yaw)
        if use_rate:
            vals.append(msg.yaw_rate)
        if not all(math.isfinite(x) and abs(x) < 1e6 for x in vals) or not (use_pos or use_vel or use_acc):
            self.counters["bad_setpoints"] += 1
            return
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                         mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                         mavlink.MAV_FRAME_BODY_FRD):
            self.counters["bad_setpoints"] += 1
            return
        v = self.vehicle
        c, s = math.cos(v.yaw_rad), math.sin(v.yaw_rad)

        def rot(x: float, y: float, z: float) -> tuple[float, float, float]:
            return (c * x - s * y, s * x + c * y, z)

        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD)
        offset = frame != mavlink.MAV_FRAME_LOCAL_NED
        pos = vel = acc = None
        if use_pos:
            pos = rot(msg.x, msg.y, msg.z) if body else (msg.x, msg.y, msg.z)
            if offset:
                pos = (pos[0] + v.pos_m[0], pos[1] + v.pos_m[1], pos[2] + v.pos_m[2])
        if use_vel:
            vel = rot(msg.vx, msg.vy, msg.vz) if body else (msg.vx, msg.vy, msg.vz)
        if use_acc:
            acc = rot(msg.afx, msg.afy, msg.afz) if body else (msg.afx, msg.afy, msg.afz)
        sp = Setpoint(pos, vel, acc, msg.yaw if use_yaw else None,
                      msg.yaw_rate if use_rate else None, self._t)
        self._accept_setpoint(ls, sp, frame, tm)

    def _handle_global_setpoint(self, ls: _LinkState, msg: Any) -> None:
        tm = msg.type_mask
        use_pos = (tm & 0b111) != 0b111
        if use_pos:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            alt = msg.alt
            if not (math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180 and abs(alt) < 1e5):
                self.counters["bad_setpoints"] += 1
                return
            n, e = self._ned_of(lat, lon)
            if msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
                d = -(alt - self.config.home[2])
            else:
                d = -alt
            fake = mavlink.MAVLink_set_position_target_local_ned_message(
                msg.time_boot_ms, msg.target_system, msg.target_component, mavlink.MAV_FRAME_LOCAL_NED,
                tm, n, e, d, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
        else:
            fake = mavlink.MAVLink_set_position_target_local_ned_message(
                msg.time_boot_ms, msg.target_system, msg.target_component, mavlink.MAV_FRAME_LOCAL_NED,
                tm, 0, 0, 0, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
        self._handle_local_setpoint(ls, fake)

    def _accept_setpoint(self, ls: _LinkState, sp: Setpoint, frame: int, type_mask: int) -> None:
        if self.flavor is Flavor.ARDUPILOT:
            if self.mode.name != "GUIDED":
                return  # ArduCopter ignores setpoints outside GUIDED
            self._guided_takeoff = False  # a target during the GUIDED takeoff takes over from it
            self._setpoint = sp
            self._guided_stopped = False
            self._send(ls, self._msg_position_target(type_mask))
            return
        self._setpoint = sp
        times = self._sp_times
        times.append(self._t)
        while times and self._t - times[0] > 1.5:
            times.popleft()

    # ------------------------------------------------------------------ params, streams, signing
    def _handle_param_set(self, ls: _LinkState, msg: Any) -> None:
        name = _param_name(msg.param_id)
        if name not in self.params:
            self.statustext(4, f"unknown parameter {name}")
            return
        if name == "SYSID_THISMAV":
            self.statustext(4, "SYSID_THISMAV is read-only in the mock")
        else:
            try:
                value = self.params.decode(name, msg.param_value, msg.param_type)
                self.params.set(name, value)
            except (ParamError, OverflowError, ValueError) as exc:
                self.statustext(4, str(exc)[:50])
        self._broadcast(self._msg_param(name, self.params.index(name)))

    def _handle_data_stream(self, ls: _LinkState, msg: Any) -> None:
        sid = msg.req_stream_id
        ids: tuple[int, ...]
        if sid == mavlink.MAV_DATA_STREAM_ALL:
            ids = tuple(i for g in _AP_STREAM_GROUPS.values() for i in g)
        else:
            ids = _AP_STREAM_GROUPS.get(sid, ())
        rate = msg.req_message_rate
        for i in ids:
            ls.set_rate(i, 1.0 / rate if (rate > 0 and msg.start_stop) else None, self._t)

    def _handle_setup_signing(self, msg: Any) -> None:
        if self.armed:
            log.info("SETUP_SIGNING ignored while armed")  # as ArduPilot: silently refused
            self.counters["signing_refused_armed"] = self.counters.get("signing_refused_armed", 0) + 1
            return
        key = bytes(msg.secret_key)
        if not any(key):
            self._signing_key = None
            log.info("signing disabled by SETUP_SIGNING")
        else:
            self._signing_key = key
            log.info("signing key installed by SETUP_SIGNING")
        for ls in self._links:
            self._apply_signing(ls)
            for peer in ls.peers.values():
                self._apply_parser_signing(peer.parser)

    @property
    def signing_enabled(self) -> bool:
        return self._signing_key is not None

    def _signing_timestamp(self) -> int:
        return int((time.time() - SIGNING_EPOCH_S) * 1e5)

    def _apply_signing(self, ls: _LinkState) -> None:
        sig = ls.mav.signing
        if self._signing_key is None:
            sig.secret_key = None
            sig.sign_outgoing = False
            return
        sig.secret_key = self._signing_key
        sig.sign_outgoing = True
        sig.link_id = ls.index & 0xFF
        sig.timestamp = max(sig.timestamp, self._signing_timestamp())

    def _apply_parser_signing(self, parser: Any) -> None:
        sig = parser.signing
        if self._signing_key is None:
            sig.secret_key = None
            sig.allow_unsigned_callback = None
            return
        sig.secret_key = self._signing_key
        sig.timestamp = 0
        sig.stream_timestamps = {}
        # ArduPilot accepts only RADIO_STATUS unsigned once a key is set
        sig.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS

    # ------------------------------------------------------------------ transmit
    def _transmit(self, ls: _LinkState, data: bytes) -> None:
        if self.faults.link_dropped(self._t) or (
                self.faults.packet_loss > 0 and self._rng.random() < self.faults.packet_loss):
            self.counters["tx_dropped_fault"] += 1
            return
        self.counters["tx_packets"] += 1
        ls.link.send(data)

    def _send(self, ls: _LinkState, msg: Any) -> None:
        ls.mav.send(msg)

    def _broadcast(self, msg: Any) -> None:
        if msg is None:
            return
        for ls in self._links:
            ls.mav.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT on every link (and keep it in :attr:`statustexts`)."""
        self.statustexts.append((self._t, severity, text))
        log.info("STATUSTEXT %d %s", severity, text)
        self._broadcast(mavlink.MAVLink_statustext_message(severity=severity, text=text[:50].encode()))

    def _send_heartbeat_now(self) -> None:
        if not self.faults.heartbeat_silent(self._t):
            self._broadcast(self._msg_heartbeat())

    def _emit_streams(self, t: float) -> None:
        cache: dict[int, Any] = {}
        silent = self.faults.heartbeat_silent(t)
        for ls in self._links:
            for msg_id, interval in ls.intervals.items():
                due = ls.next_due.get(msg_id, t)
                if t + 1e-9 < due:
                    continue
                nxt = due + interval
                ls.next_due[msg_id] = nxt if nxt > t else t + interval
                if msg_id == 0 and silent:
                    continue
                if msg_id not in cache:
                    cache[msg_id] = self._build(msg_id, streaming=True)
                m = cache[msg_id]
                if m is not None:
                    ls.mav.send(m)
        if t - self._peers_checked_t >= 1.0:
            self._peers_checked_t = t
            for ls in self._links:
                self._check_peers(ls)
        if self.flavor is Flavor.ARDUPILOT and t >= self._ap_timesync_next and self._links:
            self._ap_timesync_next = t + 10.0
            self._broadcast(mavlink.MAVLink_timesync_message(tc1=0, ts1=int(t * 1e9)))

    def _check_peers(self, ls: _LinkState) -> None:
        now = time.monotonic()
        for peer in ls.peers.values():
            if not peer.lost and peer.sysid and now - peer.last_wall > CLIENT_LOST_WALL_S:
                peer.lost = True
                client_log.info("client %d/%d lost on %s", peer.sysid, peer.compid, ls.link.url)



def _finite(x: float, default: float) -> float:
    """NaN/inf command parameters mean 'use the default'."""
    return x if math.isfinite(x) else default


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00").strip()
