"""The mock autopilot's core: clock, vehicle, link peers; everything else is delegated.

:class:`MockAutopilot` owns the point-mass vehicle, the parameter table and the links, and
runs the physics clock. Sim time advances either from a wall clock (``speedup`` times wall
time, the default) or only by explicit :meth:`MockAutopilot.step` /
:meth:`MockAutopilot.advance` calls (``step_mode``), which makes tests deterministic. All
timeouts (COM_OF_LOSS_T, GUID_TIMEOUT, link loss) are in sim time.

The parts: :mod:`~sitl_mock.links` (transports, parsers, signing), :mod:`~sitl_mock.commands`
(the command table), :mod:`~sitl_mock.parameters`, :mod:`~sitl_mock.streams`,
:mod:`~sitl_mock.telemetry` (message builders), :mod:`~sitl_mock.flight` (mode behaviours)
and one personality per autopilot (:mod:`~sitl_mock.px4`, :mod:`~sitl_mock.ardupilot`).

Frame: LOCAL_NED with origin at home on the ground; lat/lon are derived from it with a
local flat-earth approximation (error < 1 mm over a few hundred metres).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import transport
from sitl_mock.air import Air
from sitl_mock.commands import CommandTable, MessageTable
from sitl_mock.config import Faults, MockConfig, MockError
from sitl_mock.flight import Flight
from sitl_mock.links import LinkSet, LinkState
from sitl_mock.modes import Behaviour, Flavor, Mode
from sitl_mock.parameters import ParamError, ParamProtocol, ParamTable
from sitl_mock.personality import ACCEPTED, personality_class
from sitl_mock.streams import Streams
from sitl_mock.telemetry import Telemetry
from sitl_mock.vehicle import Battery, PointMass

__all__ = ["Faults", "MockAutopilot", "MockConfig", "MockError"]

log = logging.getLogger(__name__)

LOCKSTEP_RELEASE_S = 5.0  # wall seconds of silence from the time master before the wall clock takes over
PAYLOAD_POWER_HOLD_S = 2.0  # a payload power report (NAMED_VALUE_FLOAT "LED_W") counts this long
PAYLOAD_POWER_MAX_W = 2000.0  # larger reports are refused (counters["bad_payload_power"])
_SUBSTEPS_PER_YIELD = 5  # at most 0.1 s of sim between two looks at the sockets

# MAV_LANDED_STATE
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDING = mavlink.MAV_LANDED_STATE_LANDING


def build_vehicle(config: MockConfig, conditions: Any) -> PointMass:
    """The simulated airframe: the profile's rotor (with a field task's all-up weight and
    drag area) and the configured battery; MockError naming a bad profile."""
    from vlc.params import profile

    try:
        rotor = profile(config.profile).rotor
    except ValueError as exc:
        raise MockError(str(exc)) from None
    if conditions is not None:
        rotor = conditions.rotor(rotor)  # the task's all-up weight and drag area
    cap = config.battery_capacity_wh
    return PointMass(rotor=rotor, battery=Battery(cap, cap * config.battery_start_pct / 100.0),
                     limits=config.limits)


class MockAutopilot:
    """A MAVLink vehicle with a PX4 or ArduCopter personality.

    Use ``async with MockAutopilot(MockConfig(...)) as mock:`` or ``await mock.start()`` /
    ``await mock.stop()``. In step mode advance time with ``mock.step(dt_s)`` (synchronous)
    or ``await mock.advance(dt_s)`` (yields to the event loop between physics steps so
    socket traffic is handled).
    """

    def __init__(self, config: MockConfig | None = None, faults: Faults | None = None) -> None:
        self.config = config or MockConfig()
        self.flavor: Flavor | str = self.config.flavor
        self.faults = faults or Faults()
        cls = personality_class(self.flavor)
        try:
            self.params = ParamTable(cls, self.config.params)
        except ParamError as exc:
            raise MockError(str(exc)) from None
        self.conditions = self.config.conditions()  # vlc.field.FieldConditions or None
        self.air = Air(self.conditions, lambda: self.faults, self.config.physics_dt_s)
        self.payload_power: tuple[float, float] | None = None  # (sim time, W) of the last report
        self.vehicle = build_vehicle(self.config, self.conditions)
        self.rng = random.Random(self.config.seed)
        self._t = 0.0
        self._clock_task: asyncio.Task[None] | None = None
        self._running = False
        self.time_master: LinkState | None = None  # lock-step: the link whose TIMESYNC requests step time
        self.time_master_ids: tuple[int, int] = (0, 0)  # ... and the client's system/component on it
        self.time_master_wall: float | None = None  # wall time of its last request
        self.lockstep_released = False  # the time master fell silent: the wall clock runs sim time
        self.wall_start = time.time()
        self.counters: dict[str, int] = {
            "rx_packets": 0, "rx_bad": 0, "rx_dropped_fault": 0, "rx_rejected_signature": 0,
            "tx_packets": 0, "tx_dropped_fault": 0, "bad_setpoints": 0, "handler_errors": 0,
            "commands": 0, "duplicate_commands": 0, "bad_payload_power": 0,
        }
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=200)
        # failsafe state shared by the personalities
        self.last_gcs_hb: float | None = None
        self.gcs_failsafe = False
        self.fence_breached = False
        self.battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self.was_ready = False
        self.on_mode_change: Callable[[Mode], None] | None = None
        self.flight = Flight(self)
        self.personality = cls(self)
        self.mode: Mode = self.personality.mode(self.personality.initial_mode)
        self.telemetry = Telemetry(self)
        self.streams = Streams(self)
        self.linkset = LinkSet(self)
        self.commands = CommandTable(self)
        self.param_protocol = ParamProtocol(self)
        self.messages = MessageTable(self)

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
                await self.linkset.add(url)
        except Exception:
            await self.linkset.close()
            raise
        self._running = True
        if self.config.lockstep:
            self._clock_task = asyncio.get_running_loop().create_task(_lockstep_watch(self))
        elif not self.config.step_mode:
            self._clock_task = asyncio.get_running_loop().create_task(self._clock())

    async def stop(self) -> None:
        """Stop the clock and close all links."""
        self._running = False
        if self._clock_task is not None:
            self._clock_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._clock_task
            self._clock_task = None
        await self.linkset.close()

    async def add_link(self, url: str) -> transport.Link:
        """Open one more link while running; returns it (``MemoryLink`` for ``"memory"``)."""
        return (await self.linkset.add(url)).link

    @property
    def link_states(self) -> list[LinkState]:
        return self.linkset.states

    @property
    def links(self) -> list[transport.Link]:
        return [ls.link for ls in self.linkset.states]

    @property
    def link_urls(self) -> list[str]:
        """Resolved URLs (actual ports, pty paths)."""
        return [ls.link.url for ls in self.linkset.states]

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

    def step_until(self, t_s: float) -> None:
        """Advance sim time by whole physics steps to at most ``t_s`` (lock-step mode)."""
        dt = self.config.physics_dt_s
        while self._t + dt <= t_s + 1e-9:
            self._tick(dt)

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

    def _tick(self, dt: float) -> None:
        self._t += dt
        t = self._t
        try:
            self._supervise(t)
            target = self.flight.control()
            pp = self.payload_power
            self.vehicle.payload_power_w = pp[1] if pp is not None and t - pp[0] <= PAYLOAD_POWER_HOLD_S else 0.0
            self.vehicle.step(dt, target, self.air.wind_ned(t))
            self.flight.after_physics(t)
        except Exception:  # a flight loop never dies on a bug in one branch
            self.counters["handler_errors"] += 1
            n = self.counters["handler_errors"]
            if n <= 5 or n % 1000 == 0:  # do not flood the log at 50 Hz x speedup
                log.exception("sitl_mock tick failed (%d so far)", n)
        self.streams.emit(t)

    def _supervise(self, t: float) -> None:
        if not self.was_ready and self.ready:
            self.was_ready = True
            self.statustext(6, self.personality.ready_text)
            self.broadcast(self.telemetry.home())  # both send HOME_POSITION once the origin is set
            self.personality.on_ready()
        self.personality.check_battery()  # also on the ground: a critical battery blocks arming
        self.personality.supervise(t)

    # ------------------------------------------------------------------ state for callers
    @property
    def armed(self) -> bool:
        return self.vehicle.armed

    @property
    def ready(self) -> bool:
        """Pre-arm checks pass (position estimate, healthy sensors, battery)."""
        return not self.prearm_failures()

    @property
    def signing_enabled(self) -> bool:
        return self.linkset.signing_key is not None

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        p = self.vehicle.pos_m
        return (p[0], p[1], p[2])

    @property
    def landed_state(self) -> int:
        if self.vehicle.on_ground:
            return ON_GROUND
        b = self.mode.behaviour
        if b is Behaviour.TAKEOFF or (self.personality.taking_off() and b is Behaviour.EXTERNAL):
            return TAKEOFF
        if b is Behaviour.LAND or (b is Behaviour.RTL and self.flight.rtl_phase == "land"):
            return LANDING
        return IN_AIR

    # ------------------------------------------------------------------ arming, modes, failsafes
    def prearm_failures(self) -> list[str]:
        """Why the vehicle may not arm now (empty: it may)."""
        out = []
        if self._t < self.config.ready_after_s:
            out.append(self.personality.no_estimate_text)
        for name in sorted(self.faults.failed_health):
            out.append(f"{name} not healthy")
        if self.battery_level >= 2 or self.vehicle.battery.fraction <= 0.0:
            out.append(self.personality.battery_prearm_text)
        out.extend(self.personality.extra_prearm_failures())
        return out

    def arm(self, force: bool) -> tuple[int, str | None]:
        if self.armed:
            return ACCEPTED, None
        fails = self.prearm_failures()
        if fails and not force:
            return self.personality.arm_refused(fails[0])
        self.vehicle.armed = True
        self.flight.on_armed()
        self.statustext(6, self.personality.armed_text())
        log.info("armed (mode %s)", self.mode.name)
        return ACCEPTED, None

    def disarm(self, why: str) -> None:
        if not self.vehicle.armed:
            return
        self.vehicle.armed = False
        self.flight.flew_since_arm = False
        self.personality.on_disarmed()
        self.statustext(6, self.personality.disarmed_text(why))
        log.info("disarmed: %s", why)

    def set_mode(self, mode: Mode) -> None:
        """Switch mode now (no entry rules: those are the personality's ``request_mode``)."""
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        self.flight.on_mode_set()
        self.personality.on_mode_set(mode)
        log.info("mode %s -> %s", old.name, mode.name)
        if not self.faults.heartbeat_silent(self._t):
            self.broadcast(self.telemetry.heartbeat())
        if self.on_mode_change is not None:
            self.on_mode_change(mode)

    def set_mode_by_name(self, name: str) -> None:
        """Switch mode from the library side (tests); no pre-conditions checked."""
        self.set_mode(self.personality.mode(name))

    def handle(self, ls: LinkState, msg: Any) -> None:
        """One received message (framed, verified, not dropped by a fault)."""
        self.messages.handle(ls, msg)

    # ------------------------------------------------------------------ send
    def send(self, ls: LinkState, msg: Any) -> None:
        ls.mav.send(msg)

    def broadcast(self, msg: Any) -> None:
        self.linkset.broadcast(msg)

    def release_lockstep(self, why: str) -> None:
        """Lock-step ends for good: the wall clock (``speedup``) runs sim time from now on."""
        if not self.config.lockstep or self.lockstep_released:
            return
        log.warning("lock-step: %s; sim time follows the wall clock (%gx) from %.2f s", why,
                    self.config.speedup, self.sim_time_s)
        self.statustext(4, "Lockstep released")
        self.lockstep_released = True

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT on every link (and keep it in :attr:`statustexts`)."""
        self.statustexts.append((self._t, severity, text))
        log.info("STATUSTEXT %d %s", severity, text)
        self.broadcast(mavlink.MAVLink_statustext_message(severity=severity, text=text[:50].encode()))


async def _lockstep_watch(ap: MockAutopilot) -> None:
    """Lock-step: once the time master has asked, a silence of LOCKSTEP_RELEASE_S wall
    seconds (it died or was killed) hands sim time to the wall clock for good, so the
    vehicle flies on as it would without its companion; so does the master's release."""
    while not ap.lockstep_released:
        await asyncio.sleep(0.1)
        last = ap.time_master_wall
        if last is not None and time.monotonic() - last > LOCKSTEP_RELEASE_S:
            ap.release_lockstep(f"no TIMESYNC request for {LOCKSTEP_RELEASE_S:.1f} s")
    await ap._clock()
