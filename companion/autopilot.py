"""Talking to the autopilot: heartbeat, commands with acknowledgement, modes, setpoints.

:class:`Autopilot` combines the link, the :class:`~companion.vehicle.VehicleState` and
the mission :class:`~companion.clock.Clock`. Commands are COMMAND_LONG with retries (the
``confirmation`` field counts them); a refusal raises
:class:`~companion.errors.CommandError` with the result, the command and its parameters.
Only a COMMAND_ACK from the autopilot's own system and component, addressed to us (or to
everyone), answers a command (checked in :class:`~companion.vehicle.VehicleState`).

Setpoints pass a last line of defence where they are encoded (:class:`SetpointLimits`):
whatever the targets computed, a non-finite setpoint is refused, the position is clamped
to the flight envelope and the velocity and acceleration to V_max and a_max; each case is
counted in ``setpoint_rejections``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.clock import Clock
from companion.errors import CommandError, LinkTimeout
from companion.frames import enu_to_ned
from companion.link import MavlinkLink
from companion.rejections import Rejections
from companion.vehicle import Flavor, VehicleState

log = logging.getLogger(__name__)

# MAVLink POSITION_TARGET_TYPEMASK: position + velocity (+ acceleration feed-forward when
# given); yaw and yaw rate ignored.
TYPE_MASK_POS_VEL_ACC = (mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                         | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
TYPE_MASK_POS_VEL = (TYPE_MASK_POS_VEL_ACC | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                     | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                     | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE)


@dataclass(frozen=True)
class SetpointLimits:
    """Flight envelope of every setpoint (ENU, home origin): the mission box horizontally and
    up to its top; below the box's floor down to ``floor_m`` (take-off and landing pass
    there: the box starts at the hover height). Speeds <= V_max, accelerations <= a_max."""

    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]
    v_max_m_s: float
    a_max_m_s2: float

    @classmethod
    def from_flight(cls, f: Any, floor_m: float = -5.0) -> SetpointLimits:
        lo = (float(f.box_min_m[0]), float(f.box_min_m[1]), min(float(f.box_min_m[2]), floor_m))
        hi = tuple(float(x) for x in f.box_max_m)
        return cls(lo, hi, float(f.v_max_m_s), float(f.a_max_m_s2))  # type: ignore[arg-type]


def _clamp_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    n = float(np.linalg.norm(v))
    return (v * (limit / n), True) if n > limit else (v, False)


def _result_name(r: int) -> str:
    e = mavlink2.enums["MAV_RESULT"].get(r)
    return e.name.removeprefix("MAV_RESULT_") if e else str(r)


def _cmd_name(c: int) -> str:
    e = mavlink2.enums["MAV_CMD"].get(c)
    return e.name if e else str(c)


class Autopilot:
    """Commands and setpoints towards one autopilot over one link."""

    def __init__(self, link: MavlinkLink, state: VehicleState, clock: Clock, *,
                 command_timeout_s: float = 1.5, command_retries: int = 3) -> None:
        self.link = link
        self.state = state
        self.clock = clock
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.setpoints_sent = 0
        self.limits: SetpointLimits | None = None
        self.setpoint_rejections = Rejections("setpoint", log, level=logging.ERROR)
        state.own_id = lambda: (link.mav.srcSystem, link.mav.srcComponent)

    @property
    def flavor(self) -> Flavor:
        if self.state.flavor is None:
            raise LinkTimeout("no autopilot heartbeat yet")
        return self.state.flavor

    @property
    def mav(self) -> Any:
        return self.link.mav

    def _boot_ms(self) -> int:
        return int(self.clock.now() * 1000) & 0xFFFFFFFF

    # --- heartbeat -------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        self.link.send(self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE))

    def send_payload_power(self, power_w: float) -> None:
        """NAMED_VALUE_FLOAT "LED_W": what the simulated LED array draws [W], for a simulator's
        battery (sitl_mock; a real autopilot logs it and measures the load itself)."""
        self.link.send(self.mav.named_value_float_encode(self._boot_ms(), b"LED_W", float(power_w)))

    async def heartbeat_loop(self, period_s: float = 1.0) -> None:
        """Our heartbeat at 1 Hz (mission time) from the first second, forever."""
        while True:
            self.send_heartbeat()
            await self.clock.sleep(period_s)

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Wait (mission seconds) for the first autopilot heartbeat."""
        try:
            async with self.clock.timeout(timeout_s):
                while self.state.flavor is None:
                    self.state.heartbeat_event.clear()
                    await self.state.heartbeat_event.wait()
        except TimeoutError:
            raise LinkTimeout(f"no autopilot heartbeat within {timeout_s:g} s on {self.link.endpoint}") from None

    # --- commands --------------------------------------------------------------------
    async def command(self, command: int, *params: float, timeout_s: float | None = None,
                      retries: int | None = None, accept_in_progress: bool = True) -> int:
        """COMMAND_LONG with retries; returns MAV_RESULT_ACCEPTED or raises CommandError."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        tmo = self.command_timeout_s if timeout_s is None else timeout_s
        n = self.command_retries if retries is None else retries
        for attempt in range(n):
            fut = self.state.expect_ack(command)
            self.link.send(self.mav.command_long_encode(
                self.state.target_system, self.state.target_component, command, attempt, *p))
            try:
                ack = await self.clock.wait_for(fut, tmo)
            except TimeoutError:
                continue
            if ack.result == mavlink2.MAV_RESULT_ACCEPTED:
                return ack.result
            if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS and accept_in_progress:
                return ack.result
            raise CommandError(_result_name(ack.result), _cmd_name(command), tuple(p))
        raise CommandError("TIMEOUT", _cmd_name(command), tuple(p))

    async def set_message_interval(self, msg_id: int, rate_hz: float) -> bool:
        """Ask for a message at ``rate_hz`` (mission time); False if refused."""
        try:
            await self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
            return True
        except CommandError as exc:
            log.warning("rate of message %d not set: %s", msg_id, exc.result)
            return False

    async def request_message(self, msg_id: int) -> bool:
        try:
            await self.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, msg_id)
            return True
        except CommandError as exc:
            log.warning("message %d not sent on request: %s", msg_id, exc.result)
            return False

    async def set_mode(self, custom_mode: int) -> None:
        await self.command(mavlink2.MAV_CMD_DO_SET_MODE, *self.flavor.set_mode_params(custom_mode))

    async def arm(self, arm: bool = True) -> None:
        await self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    async def takeoff(self, altitude_m: float) -> None:
        """NAV_TAKEOFF to ``altitude_m`` above home (ArduPilot semantics: p7 relative)."""
        await self.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, altitude_m)

    async def land(self) -> None:
        """Land where we are: LAND mode (ArduPilot) / AUTO.LAND (PX4)."""
        try:
            await self.set_mode(self.flavor.land_mode)
        except CommandError:
            await self.command(mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    async def return_to_launch(self) -> None:
        try:
            await self.set_mode(self.flavor.rtl_mode)
        except CommandError:
            await self.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    # --- setpoints -------------------------------------------------------------------
    def send_setpoint(self, pos_enu_m: Any, vel_enu_m_s: Any, acc_enu_m_s2: Any = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: position, velocity and (optional) acceleration
        feed-forward, ENU in, NED on the wire; within ``limits`` whatever comes in."""
        try:
            p = np.asarray(pos_enu_m, float).reshape(3)
            ve = np.asarray(vel_enu_m_s, float).reshape(3)
            ae = np.asarray(acc_enu_m_s2, float).reshape(3) if acc_enu_m_s2 is not None else np.zeros(3)
        except (TypeError, ValueError) as exc:
            self.setpoint_rejections.reject("malformed", str(exc))
            return
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(ve)) and np.all(np.isfinite(ae))):
            self.setpoint_rejections.reject("non_finite", f"{p} {ve} {ae} not sent")
            return
        lim = self.limits
        if lim is not None:
            q = np.clip(p, lim.lo_m, lim.hi_m)
            if not np.array_equal(q, p):
                self.setpoint_rejections.reject("position_clamped", f"{p.tolist()} -> {q.tolist()}")
                p = q
            ve, clamped = _clamp_norm(ve, lim.v_max_m_s)
            if clamped:
                self.setpoint_rejections.reject("velocity_clamped", f"to {lim.v_max_m_s:g} m/s")
            ae, clamped = _clamp_norm(ae, lim.a_max_m_s2)
            if clamped:
                self.setpoint_rejections.reject("acceleration_clamped", f"to {lim.a_max_m_s2:g} m/s^2")
        n, v, a = enu_to_ned(p), enu_to_ned(ve), enu_to_ned(ae)
        mask = TYPE_MASK_POS_VEL if acc_enu_m_s2 is None else TYPE_MASK_POS_VEL_ACC
        self.link.send(self.mav.set_position_target_local_ned_encode(
            self._boot_ms(), self.state.target_system, self.state.target_component,
            mavlink2.MAV_FRAME_LOCAL_NED, mask,
            float(n[0]), float(n[1]), float(n[2]), float(v[0]), float(v[1]), float(v[2]),
            float(a[0]), float(a[1]), float(a[2]), 0.0, 0.0))
        self.setpoints_sent += 1


async def wait_for_condition(state: VehicleState, clock: Clock, cond: Any, timeout_s: float,
                             what: str) -> None:
    """Wait until ``cond()`` holds, re-checking on every position or heartbeat update."""
    try:
        async with clock.timeout(timeout_s):
            while not cond():
                state.position_event.clear()
                state.heartbeat_event.clear()
                waiters = [asyncio.ensure_future(state.position_event.wait()),
                           asyncio.ensure_future(state.heartbeat_event.wait())]
                try:
                    await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    for w in waiters:
                        w.cancel()
                        with contextlib.suppress(asyncio.CancelledError):
                            await w
    except TimeoutError:
        raise LinkTimeout(f"timed out after {timeout_s:g} s waiting for {what}") from None
