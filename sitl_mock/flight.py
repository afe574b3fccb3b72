"""What the vehicle does in each mode behaviour: the controller target of every physics step,
take-off, return and landing phases, and the landed / auto-disarm timers.

The behaviours (:class:`~sitl_mock.modes.Behaviour`) are common to both autopilots; their
speeds and limits come from the personality's parameters, and the external-setpoint
behaviour (OFFBOARD, GUIDED) is the personality's own (:meth:`Personality.external_target`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl_mock.modes import Behaviour
from sitl_mock.vehicle import Target

if TYPE_CHECKING:
    from sitl_mock.autopilot import MockAutopilot
    from sitl_mock.setpoints import Setpoint

Vec3 = tuple[float, float, float]


class Flight:
    """Flight state of one mock vehicle: hold point, take-off, return, landing timers."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self.hold_pos: Vec3 | None = None
        self.takeoff_alt_m = 0.0
        self.takeoff_xy: tuple[float, float] = (0.0, 0.0)
        self.rtl_phase = "climb"
        self.rtl_alt_m = 0.0
        self.flew_since_arm = False
        self.armed_t = 0.0
        self.landed_t: float | None = None
        self.setpoint: Setpoint | None = None

    def hold(self) -> Vec3:
        """The hold point (the position when first asked for after a mode change)."""
        if self.hold_pos is None:
            self.hold_pos = self.ap.position_ned_m
        return self.hold_pos

    def takeoff_point(self) -> Vec3:
        return (self.takeoff_xy[0], self.takeoff_xy[1], -self.takeoff_alt_m)

    def start_takeoff(self, alt_m: float) -> None:
        """Take off from here to ``alt_m`` above home."""
        self.takeoff_alt_m = alt_m
        p = self.ap.vehicle.pos_m
        self.takeoff_xy = (p[0], p[1])

    def on_mode_set(self) -> None:
        """A new mode starts from a hold at the current position; a return climbs first.

        LAND's point: PX4 the vehicle's position when it starts (``MissionBlock::set_land_item``:
        "use current position"); ArduCopter keeps a running position controller and lands at
        its desired position (``ModeLand::init``: ``NE_init_controller()`` only when
        ``!pos_control->NE_is_active()``), e.g. where GUIDED was told to be."""
        ap = self.ap
        v = ap.vehicle
        keep = (ap.mode.behaviour is Behaviour.LAND and ap.personality.land_keeps_position_controller
                and v.cmd.active and not v.on_ground)
        if keep:
            self.hold_pos = (v.cmd.pos[0], v.cmd.pos[1], v.pos_m[2])
            return
        self.hold_pos = ap.position_ned_m
        self.restart_controller()
        if ap.mode.behaviour is Behaviour.RTL:
            self.rtl_alt_m = max(ap.personality.rtl_altitude_m(), -ap.vehicle.pos_m[2])
            self.rtl_phase = "climb"

    def restart_controller(self) -> None:
        """The command model starts again from the vehicle's state (a mode's or sub-mode's
        ``init_NE_controller`` / ``init_U_controller``)."""
        self.ap.vehicle.restart_control(self.ap.personality.gains())

    def on_armed(self) -> None:
        ap = self.ap
        self.armed_t = ap.sim_time_s
        self.flew_since_arm = not ap.vehicle.on_ground
        self.landed_t = None
        self.hold_pos = ap.position_ned_m

    # ------------------------------------------------------------------ control
    def control(self) -> Target | None:
        """The controller target of this step (None: disarmed)."""
        ap = self.ap
        v = ap.vehicle
        if not v.armed:
            return None
        b = ap.mode.behaviour
        tgt = Target()
        ap.personality.speed_limits(tgt)
        if b is Behaviour.HOLD:
            tgt.pos_m = self.hold()
            if v.on_ground:  # no sticks: a manual mode on the ground stays there
                tgt.pos_m = (tgt.pos_m[0], tgt.pos_m[1], 0.0)
            tgt.yaw_rad = v.yaw_rad
        elif b is Behaviour.TAKEOFF:
            tgt.pos_m = self.takeoff_point()
            climb = ap.personality.takeoff_speed_m_s()
            if climb is not None:
                tgt.climb_m_s = min(tgt.climb_m_s, climb)
            tgt.yaw_rad = v.yaw_rad
        elif b is Behaviour.EXTERNAL:
            ap.personality.external_target(tgt)
        elif b is Behaviour.LAND:
            hx, hy, _ = self.hold()
            self._land_target(tgt, hx, hy)
        elif b is Behaviour.RTL:
            self._rtl_target(tgt)
        return tgt

    def hold_target(self, tgt: Target) -> None:
        """Hold here (on the ground: stay on the ground)."""
        tgt.pos_m = self.hold()
        if self.ap.vehicle.on_ground and self.setpoint is None:
            tgt.pos_m = (tgt.pos_m[0], tgt.pos_m[1], 0.0)

    def setpoint_target(self, tgt: Target, sp: Setpoint) -> None:
        """Track an external setpoint as it is."""
        tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2 = sp.pos_m, sp.vel_m_s, sp.acc_m_s2
        tgt.yaw_rad, tgt.yaw_rate_rad_s = sp.yaw_rad, sp.yaw_rate_rad_s

    def _rtl_target(self, tgt: Target) -> None:
        v = self.ap.vehicle
        if self.rtl_phase == "climb":
            hx, hy, _ = self.hold()
            tgt.pos_m = (hx, hy, -self.rtl_alt_m)
            if abs(v.pos_m[2] + self.rtl_alt_m) < 0.3:
                self.rtl_phase = "return"
        if self.rtl_phase == "return":
            tgt.pos_m = (0.0, 0.0, -self.rtl_alt_m)
            if math.hypot(v.pos_m[0], v.pos_m[1]) < 0.5 and math.hypot(v.vel_m_s[0], v.vel_m_s[1]) < 0.3:
                self.rtl_phase = "land"
        if self.rtl_phase == "land":
            self._land_target(tgt, 0.0, 0.0)

    def _land_target(self, tgt: Target, north_m: float, east_m: float) -> None:
        """Descend at the landing speed holding the landing point with the whole position
        controller: position P, velocity PI whose integrator holds the wind. ArduCopter
        ``Mode::land_run_horizontal_control`` (mode.cpp): ``input_vel_accel_NE(0, 0)`` (the
        desired position stays put once its velocity is shaped to zero) then
        ``update_NE_controller()``; RTL's land phase the same (``ModeRTL::land_run``). PX4
        ``FlightTaskAuto::_prepareLandSetpoints``: ``_position_setpoint = _land_position``
        (x, y, NAN), ``_velocity_setpoint(2)`` the landing speed, into PositionControl; RTL
        lands at home the same way."""
        speed = self.ap.personality.land_speed()
        tgt.pos_m = (north_m, east_m, math.nan)
        tgt.vel_m_s = (0.0, 0.0, speed)
        tgt.descent_m_s = speed

    # ------------------------------------------------------------------ after physics
    def after_physics(self, t: float) -> None:
        """Landing detection and the auto-disarm timers of an armed vehicle."""
        ap = self.ap
        v = ap.vehicle
        if not v.armed:
            return
        if not v.on_ground:
            self.flew_since_arm = True
            self.landed_t = None
        ap.personality.after_physics(t)
        if not v.on_ground:
            return
        landed_delay, preflight_delay = ap.personality.disarm_delays()
        if self.flew_since_arm:
            if self.landed_t is None:
                self.landed_t = t
                if v.touchdown_speed_m_s > 0:
                    ap.statustext(6, f"Landed at {v.touchdown_speed_m_s:.2f} m/s")
            if landed_delay >= 0 and t - self.landed_t >= landed_delay:
                ap.disarm("landed")
        else:
            b = ap.mode.behaviour
            takeoff_pending = b is Behaviour.TAKEOFF or ap.personality.taking_off() or (
                b is Behaviour.EXTERNAL and self.setpoint is not None)
            if preflight_delay > 0 and not takeoff_pending and t - self.armed_t >= preflight_delay:
                ap.disarm("auto disarm: no takeoff")
