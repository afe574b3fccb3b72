"""Point-mass multirotor with a cascaded position/velocity controller and a battery.

Everything here is pure (no clock, no I/O): :meth:`PointMass.step` advances the state by
``dt_s`` seconds for one control target in the wind of that step. Frame: LOCAL_NED, metres,
origin at home on the ground (z = 0 is the ground, z < 0 is up).

Wind: the air pushes the airframe through its drag on the air-relative velocity
u = v - w: a linear rotor drag k u (``VehicleLimits.drag_1_s``, an acceleration per m/s,
independent of the mass because rotor drag scales with thrust) and the fuselage's
quadratic drag 0.5 rho S_FP |u| u / m (S_FP = Zeng's d0 s A of the rotor in use, i.e. the
task's drag area, m its all-up mass). The airframe's own drag in still air is taken as
trimmed by the attitude loop (the commanded acceleration is reached in still air), so the
wind leaves the position controller the difference, a disturbance its velocity integrator
learns: a steady wind gives no steady error, a gust a transient one.

Battery: power drawn [W] = avionics load + the payload's load (the LED array, when told) +
propulsion. In the air the propulsion is ``vlc.power.propulsion_power_w(horizontal
airspeed, rotor)`` (Zeng et al. 2019, the rotor with the task's all-up weight and drag area)
plus the climb power W * v_up (weight times climb rate). Armed on the ground with rotors
idling it is 10 % of hover power. Voltage is a linear 4-cell LiPo curve, 3.5 V (empty) ..
4.2 V (full) a cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sitl_mock.poscontrol import (
    CommandModel,
    Gains,
    shape_pos_vel_accel_1d,
    shape_pos_vel_accel_2d,
    shape_vel_accel_1d,
    shape_vel_accel_2d,
    sqrt_controller,
)
from vlc.params import RotorParams
from vlc.power import propulsion_power_w

GRAVITY_M_S2 = 9.80665
BATTERY_CELLS = 4
CELL_EMPTY_V = 3.5
CELL_FULL_V = 4.2
IDLE_POWER_FRACTION = 0.10
_INT_Z_MAX = GRAVITY_M_S2  # vertical velocity integrator limit (PX4 PositionControl: +-1 g)
_ZERO = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class VehicleLimits:
    """Physical limits of the airframe, independent of any autopilot parameter."""

    max_speed_xy_m_s: float = 15.0
    max_climb_m_s: float = 6.0
    max_descent_m_s: float = 6.0
    max_accel_xy_m_s2: float = 10.0  # thrust/weight ~1.4: g tan(45 deg) at level thrust
    max_accel_z_m_s2: float = 6.0
    max_yaw_rate_rad_s: float = math.radians(120.0)
    attitude_tc_s: float = 0.15  # attitude response (ATC_INPUT_TC 0.15 s; PX4 MC_*_P ~6.5 1/s)
    drag_1_s: float = 0.3  # linear (rotor) drag: acceleration per m/s of air-relative velocity

    def __post_init__(self) -> None:
        for name in ("max_speed_xy_m_s", "max_climb_m_s", "max_descent_m_s", "max_accel_xy_m_s2",
                     "max_accel_z_m_s2", "max_yaw_rate_rad_s", "attitude_tc_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"VehicleLimits.{name} must be finite and > 0, got {v!r}")


@dataclass
class Target:
    """What the controller tracks this step (NED). None fields are not controlled.

    pos_m: position [3] m; vel_m_s: velocity [3] m/s (feed-forward with a position);
    a NaN down component holds the horizontal position and flies ``vel_m_s[2]`` vertically
    (PX4's convention, ``FlightTaskAuto::_prepareLandSetpoints``: "the last element of the
    land position has to stay NAN"); acc_m_s2: acceleration feed-forward [3];
    yaw_rad / yaw_rate_rad_s.
    Speed/acceleration limits of the command model and the cascade gains (``gains``) come
    from the autopilot parameters; the airframe's own limits are :class:`VehicleLimits`.
    """

    pos_m: tuple[float, float, float] | None = None
    vel_m_s: tuple[float, float, float] | None = None
    acc_m_s2: tuple[float, float, float] | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    speed_xy_m_s: float = 12.0
    climb_m_s: float = 3.0
    descent_m_s: float = 1.5
    accel_xy_m_s2: float = 5.0
    accel_z_m_s2: float = 4.0
    gains: Gains = field(default_factory=Gains)


@dataclass
class Battery:
    """Energy store: capacity [Wh], remaining [Wh]."""

    capacity_wh: float
    remaining_wh: float
    consumed_mah: float = 0.0
    current_a: float = 0.0
    power_w: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.capacity_wh) and self.capacity_wh > 0):
            raise ValueError(f"battery capacity must be > 0 Wh, got {self.capacity_wh!r}")
        if not (0.0 <= self.remaining_wh <= self.capacity_wh):
            raise ValueError(f"battery remaining {self.remaining_wh!r} Wh outside [0, {self.capacity_wh}]")

    @property
    def fraction(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, min(1.0, self.remaining_wh / self.capacity_wh))

    @property
    def voltage_v(self) -> float:
        """Pack voltage [V] (linear in state of charge)."""
        return BATTERY_CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * self.fraction)

    @property
    def cell_voltage_v(self) -> float:
        return self.voltage_v / BATTERY_CELLS

    def drain(self, power_w: float, dt_s: float) -> None:
        """Draw ``power_w`` for ``dt_s`` seconds."""
        v = self.voltage_v
        self.power_w = power_w
        self.current_a = power_w / v
        self.remaining_wh = max(0.0, self.remaining_wh - power_w * dt_s / 3600.0)
        self.consumed_mah += self.current_a * dt_s / 3.6


@dataclass
class PointMass:
    """State of the vehicle: NED position/velocity, yaw, contact with the ground."""

    rotor: RotorParams
    battery: Battery
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    pos_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_m_s: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc_m_s2: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    on_ground: bool = True
    armed: bool = False
    touchdown_speed_m_s: float = 0.0
    payload_power_w: float = 0.0  # what the payload (the LED array) draws from the battery
    cmd: CommandModel = field(default_factory=CommandModel)
    _thrust_acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _power_cache: dict[float, float] = field(default_factory=dict, repr=False)

    @property
    def altitude_m(self) -> float:
        """Height above home [m] (positive up)."""
        return -self.pos_m[2]

    def hover_power_w(self) -> float:
        return self.propulsion_w(0.0)

    def propulsion_w(self, airspeed_xy_m_s: float) -> float:
        """``vlc.power.propulsion_power_w`` [W], memoised on the speed rounded to 1 mm/s
        (the power changes by < 0.01 W over that step; a numpy call per physics step would
        cost more than the rest of the physics)."""
        key = round(airspeed_xy_m_s, 3)
        p = self._power_cache.get(key)
        if p is None:
            if len(self._power_cache) > 20000:
                self._power_cache.clear()
            p = self._power_cache[key] = float(propulsion_power_w(key, self.rotor))
        return p

    def step(self, dt_s: float, target: Target | None, wind_ned_m_s: tuple[float, float, float]) -> None:
        """Advance ``dt_s`` seconds towards ``target`` (None: motors off / idle)."""
        lim = self.limits
        flying = self.armed and target is not None
        if not flying:
            if self.on_ground:
                self.vel_m_s = [0.0, 0.0, 0.0]
                self.acc_m_s2 = [0.0, 0.0, 0.0]
                self._reset_control()
            else:  # disarmed in the air: free fall
                self._reset_control()
                self.acc_m_s2 = [0.0, 0.0, GRAVITY_M_S2]
                self.vel_m_s[2] += GRAVITY_M_S2 * dt_s
                for i in range(3):
                    self.pos_m[i] += self.vel_m_s[i] * dt_s
            self._ground_contact()
            self._drain(dt_s, wind_ned_m_s)
            return
        assert target is not None
        a_cmd = self._control(dt_s, target)
        if self.on_ground:
            if a_cmd[2] >= -1e-3 and self.cmd.vel[2] >= -0.05:
                # sitting on the ground: no lift-off requested
                self.vel_m_s = [0.0, 0.0, 0.0]
                self.acc_m_s2 = [0.0, 0.0, 0.0]
                self.cmd.reset(self.pos_m, self.vel_m_s, self.acc_m_s2)
                self._drain(dt_s, wind_ned_m_s)
                return
            self.on_ground = False
        # the airframe reaches the commanded acceleration through its attitude loop (first
        # order, time constant attitude_tc_s); the wind adds its drag disturbance
        k = min(1.0, dt_s / lim.attitude_tc_s)
        for i in range(3):
            self._thrust_acc[i] += k * (a_cmd[i] - self._thrust_acc[i])
        dist = self.wind_disturbance(wind_ned_m_s)
        acc = [self._thrust_acc[i] + dist[i] for i in range(3)]
        for i in range(3):
            self.vel_m_s[i] += acc[i] * dt_s
        # the airframe's own speed limits (not the autopilot's parameters)
        h = math.hypot(self.vel_m_s[0], self.vel_m_s[1])
        if h > lim.max_speed_xy_m_s:
            self.vel_m_s[0] *= lim.max_speed_xy_m_s / h
            self.vel_m_s[1] *= lim.max_speed_xy_m_s / h
        self.vel_m_s[2] = max(-lim.max_climb_m_s, min(lim.max_descent_m_s, self.vel_m_s[2]))
        for i in range(3):
            self.pos_m[i] += self.vel_m_s[i] * dt_s
        self.acc_m_s2 = acc
        self._yaw(dt_s, target)
        self._ground_contact()
        self._drain(dt_s, wind_ned_m_s)

    def wind_disturbance(self, wind_ned_m_s: tuple[float, float, float]) -> list[float]:
        """Acceleration [NED m/s^2] the wind adds (module docstring): the drag on the
        air-relative velocity v - w minus the still-air drag on v that the trim absorbs."""
        k = self.limits.drag_1_s
        w = wind_ned_m_s
        out = [k * w[0], k * w[1], k * w[2]]
        if w[0] or w[1]:
            r = self.rotor
            q = (0.5 * r.air_density_kg_m3 * r.fuselage_drag_ratio * r.rotor_solidity * r.rotor_disc_area_m2
                 * GRAVITY_M_S2 / r.aircraft_weight_n)  # 0.5 rho S_FP / m [1/m]
            vx, vy = self.vel_m_s[0], self.vel_m_s[1]
            ux, uy = vx - w[0], vy - w[1]
            su, sv = math.hypot(ux, uy), math.hypot(vx, vy)
            out[0] -= q * (su * ux - sv * vx)
            out[1] -= q * (su * uy - sv * vy)
        return out

    def _control(self, dt: float, target: Target) -> list[float]:
        """Commanded acceleration [NED m/s^2] for ``target`` (see :mod:`sitl_mock.poscontrol`)."""
        lim, g, cm = self.limits, target.gains, self.cmd
        p, v = self.pos_m, self.vel_m_s
        v_xy_max = min(target.speed_xy_m_s, lim.max_speed_xy_m_s)
        v_up = min(target.climb_m_s, lim.max_climb_m_s)
        v_dn = min(target.descent_m_s, lim.max_descent_m_s)
        a_xy, a_z = target.accel_xy_m_s2, target.accel_z_m_s2
        pos_t, vel_t, acc_t = target.pos_m, target.vel_m_s or _ZERO, target.acc_m_s2 or _ZERO
        if not cm.active:
            cm.reset(p, v, [0.0, 0.0, 0.0])
        cp, cv, ca = cm.pos, cm.vel, cm.acc
        hold_pos = pos_t is not None or target.vel_m_s is not None
        vel_z = pos_t is not None and math.isnan(pos_t[2])  # horizontal position, vertical velocity
        if g.shaped:
            cm.advance(dt)
            if pos_t is not None:
                ax, ay = shape_pos_vel_accel_2d(pos_t[0], pos_t[1], vel_t[0], vel_t[1], acc_t[0], acc_t[1], cp[0],
                                                cp[1], cv[0], cv[1], ca[0], ca[1], v_xy_max, a_xy, g.jerk_xy_m_s3, dt)
                if vel_z:
                    az = shape_vel_accel_1d(max(-v_up, min(v_dn, vel_t[2])), acc_t[2], cv[2], ca[2], a_z,
                                            g.jerk_z_m_s3, dt)
                    cm.pos[2] = p[2]
                else:
                    az = shape_pos_vel_accel_1d(pos_t[2], vel_t[2], acc_t[2], cp[2], cv[2], ca[2],
                                                v_up if pos_t[2] < cp[2] else v_dn, a_z, g.jerk_z_m_s3, dt)
            elif target.vel_m_s is not None:
                ax, ay = shape_vel_accel_2d(vel_t[0], vel_t[1], acc_t[0], acc_t[1], cv[0], cv[1], ca[0], ca[1],
                                            a_xy, g.jerk_xy_m_s3, dt)
                az = shape_vel_accel_1d(max(-v_up, min(v_dn, vel_t[2])), acc_t[2], cv[2], ca[2], a_z,
                                        g.jerk_z_m_s3, dt)
                cm.pos = list(p)  # velocity control: no position to hold
            else:
                ax, ay, az = acc_t
                cm.pos, cm.vel = list(p), list(v)
            cm.acc = [ax, ay, az]
            pd, vd, ad = cm.pos, cm.vel, cm.acc
        else:  # straight to the cascade (PX4 OFFBOARD)
            pd = list(pos_t) if pos_t is not None else list(p)
            if vel_z:
                pd[2] = p[2]
            vd, ad = list(vel_t), list(acc_t)
            cm.pos, cm.vel, cm.acc = pd, vd, ad
        # velocity reference: desired velocity + position correction
        rx, ry, rz = vd
        if hold_pos:
            ex, ey = pd[0] - p[0], pd[1] - p[1]
            e = math.hypot(ex, ey)
            if e > 1e-12:
                c = sqrt_controller(e, g.pos_xy_p, a_xy if g.pos_sqrt else 0.0, dt) / e
                rx, ry = rx + ex * c, ry + ey * c
            if not vel_z:
                rz += sqrt_controller(pd[2] - p[2], g.pos_z_p, a_z if g.pos_sqrt else 0.0, dt)
        if g.limit_total_vel:
            h = math.hypot(rx, ry)
            if h > v_xy_max:
                rx, ry = rx * v_xy_max / h, ry * v_xy_max / h
            rz = max(-v_up, min(v_dn, rz))
        cm.vel_ref = [rx, ry, rz]
        # acceleration: desired acceleration + PI on the velocity error
        vi = cm.vel_int
        exv, eyv, ezv = rx - v[0], ry - v[1], rz - v[2]
        cx = ad[0] + g.vel_xy_p * exv + vi[0]
        cy = ad[1] + g.vel_xy_p * eyv + vi[1]
        cz = ad[2] + g.vel_z_p * ezv + vi[2]
        # limits of the vehicle: lean angle (horizontal), thrust (vertical)
        a_tilt = min(GRAVITY_M_S2 * math.tan(g.tilt_max_rad), lim.max_accel_xy_m_s2)
        ux, uy = cx, cy  # before the limit (the anti-windup looks at the difference)
        h = math.hypot(cx, cy)
        sat_xy = h > a_tilt
        if sat_xy:
            cx, cy = cx * a_tilt / h, cy * a_tilt / h
        az_max = lim.max_accel_z_m_s2
        sat_z = abs(cz) > az_max
        cz = max(-az_max, min(az_max, cz))
        if not self.on_ground:
            self._integrate(dt, g, exv, eyv, ezv, (ux - cx, uy - cy), sat_xy, sat_z, cx, cy, cz)
        return [cx, cy, cz]

    def _integrate(self, dt: float, g: Gains, exv: float, eyv: float, ezv: float, excess: tuple[float, float],
                   sat_xy: bool, sat_z: bool, cx: float, cy: float, cz: float) -> None:
        """The velocity integrator with each autopilot's anti-windup (``Gains.antiwindup``)."""
        vi = self.cmd.vel_int
        if g.antiwindup == "px4":
            # PositionControl::_velocityControl: tracking anti-windup, "during saturation the
            # integrator is used to unsaturate the output" (Rundqwist 1990), gain 2 / P
            arw = 2.0 / g.vel_xy_p if g.vel_xy_p > 0 else 0.0
            vi[0] += g.vel_xy_i * (exv - arw * excess[0]) * dt
            vi[1] += g.vel_xy_i * (eyv - arw * excess[1]) * dt
        else:
            # AC_PID_2D::update_i: the integrator may not grow in length while its change
            # points along the limit (the saturated acceleration); its length <= IMAX
            dx, dy = g.vel_xy_i * exv * dt, g.vel_xy_i * eyv * dt
            old = math.hypot(vi[0], vi[1])
            vi[0] += dx
            vi[1] += dy
            new = math.hypot(vi[0], vi[1])
            cap = old if (sat_xy and dx * cx + dy * cy > 0.0 and new > old) else g.vel_xy_imax_m_s2
            if new > cap > 0.0:
                vi[0] *= cap / new
                vi[1] *= cap / new
            elif new > cap:
                vi[0] = vi[1] = 0.0
        # vertical: no integration into a saturated thrust (PX4 "Apply Anti-Windup in vertical
        # direction"), the integrator within +-1 g
        if not (sat_z and ezv * cz > 0.0):
            vi[2] = max(-_INT_Z_MAX, min(_INT_Z_MAX, vi[2] + g.vel_z_i * ezv * dt))

    def restart_control(self, gains: Gains) -> None:
        """A mode's (or GUIDED sub-mode's) controller init: the command model starts from the
        vehicle's state; the velocity integrator, which holds the wind, is kept in the air:
        ArduPilot sets it from the current lean angles (``AC_PosControl::init_NE_controller``:
        I = accel_target - accel_desired), PX4's PositionControl keeps its own across flight
        tasks (``resetIntegral`` only on the ground). On the ground it starts at zero."""
        held = list(self.cmd.vel_int)
        self.cmd.reset(self.pos_m, self.vel_m_s, self.acc_m_s2)
        if self.on_ground:
            return
        if gains.antiwindup == "px4":
            self.cmd.vel_int = held
        else:
            self.cmd.vel_int = [self._thrust_acc[0] - self.acc_m_s2[0], self._thrust_acc[1] - self.acc_m_s2[1],
                                held[2]]

    def _reset_control(self) -> None:
        self.cmd.active = False
        self._thrust_acc = [0.0, 0.0, 0.0]

    def _yaw(self, dt_s: float, target: Target) -> None:
        r_max = self.limits.max_yaw_rate_rad_s
        if target.yaw_rad is not None:
            err = (target.yaw_rad - self.yaw_rad + math.pi) % (2 * math.pi) - math.pi
            rate = max(-r_max, min(r_max, 2.0 * err))
        elif target.yaw_rate_rad_s is not None:
            rate = max(-r_max, min(r_max, target.yaw_rate_rad_s))
        else:
            rate = 0.0
        self.yaw_rate_rad_s = rate
        self.yaw_rad = (self.yaw_rad + rate * dt_s + math.pi) % (2 * math.pi) - math.pi

    def _ground_contact(self) -> None:
        if self.pos_m[2] >= 0.0 and not self.on_ground:
            self.touchdown_speed_m_s = max(0.0, self.vel_m_s[2])
            self.pos_m[2] = 0.0
            self.vel_m_s = [0.0, 0.0, 0.0]
            self._reset_control()
            self.on_ground = True
        elif self.on_ground:
            self.pos_m[2] = 0.0

    def _drain(self, dt_s: float, wind_ned_m_s: tuple[float, float, float]) -> None:
        power = self.rotor.avionics_power_w + self.payload_power_w
        if self.armed and not self.on_ground:
            air_xy = math.hypot(self.vel_m_s[0] - wind_ned_m_s[0], self.vel_m_s[1] - wind_ned_m_s[1])
            power += self.propulsion_w(air_xy)
            power += self.rotor.aircraft_weight_n * max(0.0, -self.vel_m_s[2])
        elif self.armed:
            power += IDLE_POWER_FRACTION * self.hover_power_w()
        self.battery.drain(power, dt_s)

    def attitude(self) -> tuple[float, float]:
        """(roll, pitch) [rad] a multirotor needs for the current acceleration."""
        an, ae = self.acc_m_s2[0], self.acc_m_s2[1]
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        a_fwd = c * an + s * ae
        a_right = -s * an + c * ae
        g = GRAVITY_M_S2 - self.acc_m_s2[2]
        g = g if g > 1.0 else 1.0
        return math.atan2(a_right, g), -math.atan2(a_fwd, g)
