"""Point-mass multirotor with a cascaded position/velocity controller and a battery.

Everything here is pure (no clock, no I/O): :meth:`PointMass.step` advances the state by
``dt_s`` seconds for one control target. Frame: LOCAL_NED, metres, origin at home on the
ground (z = 0 is the ground, z < 0 is up).

Battery: power drawn [W] = avionics load + propulsion. In the air the propulsion is
``vlc.power.propulsion_power_w(horizontal airspeed, rotor)`` (Zeng et al. 2019) plus the
climb power W * v_up (weight times climb rate). Armed on the ground with rotors idling it is
10 % of hover power. Voltage is a linear 4-cell LiPo curve, 3.5 V (empty) .. 4.2 V (full) a
cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from vlc.params import RotorParams
from vlc.power import propulsion_power_w

GRAVITY_M_S2 = 9.80665
BATTERY_CELLS = 4
CELL_EMPTY_V = 3.5
CELL_FULL_V = 4.2
IDLE_POWER_FRACTION = 0.10


@dataclass(frozen=True)
class VehicleLimits:
    """Physical limits of the airframe, independent of any autopilot parameter."""

    max_speed_xy_m_s: float = 15.0
    max_climb_m_s: float = 5.0
    max_descent_m_s: float = 3.0
    max_accel_xy_m_s2: float = 8.0
    max_accel_z_m_s2: float = 6.0
    max_yaw_rate_rad_s: float = math.radians(120.0)
    pos_gain_1_s: float = 1.0
    vel_gain_1_s: float = 3.0
    vel_int_gain_1_s2: float = 1.0
    drag_1_s: float = 0.3  # wind coupling: disturbance acceleration = drag * wind

    def __post_init__(self) -> None:
        for name in ("max_speed_xy_m_s", "max_climb_m_s", "max_descent_m_s", "max_accel_xy_m_s2",
                     "max_accel_z_m_s2", "max_yaw_rate_rad_s", "pos_gain_1_s", "vel_gain_1_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"VehicleLimits.{name} must be finite and > 0, got {v!r}")


@dataclass
class Target:
    """What the controller tracks this step (NED). None fields are not controlled.

    pos_m: position [3] m; vel_m_s: velocity [3] m/s (feed-forward with a position);
    acc_m_s2: acceleration feed-forward [3]; yaw_rad / yaw_rate_rad_s.
    Speed/acceleration caps come from the autopilot parameters.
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
    _vel_int: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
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
                self._vel_int = [0.0, 0.0, 0.0]
            else:  # disarmed in the air: free fall
                self.acc_m_s2 = [0.0, 0.0, GRAVITY_M_S2]
                self.vel_m_s[2] += GRAVITY_M_S2 * dt_s
                for i in range(3):
                    self.pos_m[i] += self.vel_m_s[i] * dt_s
            self._ground_contact()
            self._drain(dt_s, wind_ned_m_s)
            return
        assert target is not None
        v_xy_max = min(target.speed_xy_m_s, lim.max_speed_xy_m_s)
        v_up = min(target.climb_m_s, lim.max_climb_m_s)
        v_dn = min(target.descent_m_s, lim.max_descent_m_s)
        a_xy_max = min(target.accel_xy_m_s2, lim.max_accel_xy_m_s2)
        a_z_max = min(target.accel_z_m_s2, lim.max_accel_z_m_s2)

        # desired velocity
        if target.pos_m is not None:
            # "square-root controller" (as ArduPilot's position controller): proportional
            # near the target, and never faster than the speed from which the acceleration
            # limit can still stop the vehicle at the target, so it does not overshoot
            dn, de = target.pos_m[0] - self.pos_m[0], target.pos_m[1] - self.pos_m[1]
            dd = target.pos_m[2] - self.pos_m[2]
            dxy = math.hypot(dn, de)
            s_xy = _sqrt_speed(dxy, lim.pos_gain_1_s, 0.8 * a_xy_max)
            k = s_xy / dxy if dxy > 1e-9 else 0.0
            v_des = [k * dn, k * de, math.copysign(_sqrt_speed(abs(dd), lim.pos_gain_1_s, 0.8 * a_z_max), dd)]
            if target.vel_m_s is not None:
                v_des = [v_des[i] + target.vel_m_s[i] for i in range(3)]
        elif target.vel_m_s is not None:
            v_des = list(target.vel_m_s)
        else:
            v_des = None
        if v_des is not None:
            h = math.hypot(v_des[0], v_des[1])
            if h > v_xy_max:
                s = v_xy_max / h
                v_des[0] *= s
                v_des[1] *= s
            v_des[2] = max(-v_up, min(v_dn, v_des[2]))
            a_cmd = [lim.vel_gain_1_s * (v_des[i] - self.vel_m_s[i]) for i in range(3)]
            if not self.on_ground:
                for i in range(3):
                    err = v_des[i] - self.vel_m_s[i]
                    if abs(err) < 0.5:  # conditional integration: no wind-up while accelerating
                        self._vel_int[i] += lim.vel_int_gain_1_s2 * err * dt_s
                    self._vel_int[i] = max(-3.0, min(3.0, self._vel_int[i]))
                    a_cmd[i] += self._vel_int[i]
            if target.acc_m_s2 is not None:
                a_cmd = [a_cmd[i] + target.acc_m_s2[i] for i in range(3)]
        else:
            a_cmd = list(target.acc_m_s2) if target.acc_m_s2 is not None else [0.0, 0.0, 0.0]
        h = math.hypot(a_cmd[0], a_cmd[1])
        if h > a_xy_max:
            s = a_xy_max / h
            a_cmd[0] *= s
            a_cmd[1] *= s
        a_cmd[2] = max(-a_z_max, min(a_z_max, a_cmd[2]))

        if self.on_ground:
            if a_cmd[2] >= -1e-3 and (v_des is None or v_des[2] >= -0.05):
                # sitting on the ground: no lift-off requested
                self.vel_m_s = [0.0, 0.0, 0.0]
                self.acc_m_s2 = [0.0, 0.0, 0.0]
                self._drain(dt_s, wind_ned_m_s)
                return
            self.on_ground = False

        # wind pushes through drag on the air-relative velocity; the controller's own drag
        # feed-forward cancels the part due to the vehicle's velocity, so what is left is a
        # disturbance drag * wind that the velocity integrator has to learn
        acc = [a_cmd[i] + lim.drag_1_s * wind_ned_m_s[i] for i in range(3)]
        v_old_xy = math.hypot(self.vel_m_s[0], self.vel_m_s[1])
        vz_old = self.vel_m_s[2]
        for i in range(3):
            self.vel_m_s[i] += acc[i] * dt_s
        if v_des is not None:
            # speed governor: the controller may not push past the speed limits (a speed
            # already above them, e.g. after a limit was lowered, is only not increased)
            h = math.hypot(self.vel_m_s[0], self.vel_m_s[1])
            cap = max(v_xy_max, v_old_xy)
            if h > cap:
                self.vel_m_s[0] *= cap / h
                self.vel_m_s[1] *= cap / h
            self.vel_m_s[2] = max(min(-v_up, vz_old), min(max(v_dn, vz_old), self.vel_m_s[2]))
        for i in range(3):
            self.pos_m[i] += self.vel_m_s[i] * dt_s
        self.acc_m_s2 = acc
        self._yaw(dt_s, target)
        self._ground_contact()
        self._drain(dt_s, wind_ned_m_s)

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
            self._vel_int = [0.0, 0.0, 0.0]
            self.on_ground = True
        elif self.on_ground:
            self.pos_m[2] = 0.0

    def _drain(self, dt_s: float, wind_ned_m_s: tuple[float, float, float]) -> None:
        power = self.rotor.avionics_power_w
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


def _sqrt_speed(dist_m: float, gain_1_s: float, accel_m_s2: float) -> float:
    """Speed [m/s] towards a target ``dist_m`` away: ``gain * d`` close in, ``sqrt(2 a d)``
    beyond the point where the two meet (the fastest speed that can still stop in time)."""
    d_lin = accel_m_s2 / (gain_1_s * gain_1_s)  # where gain * d = sqrt(2 a (d - d_lin / 2))
    if dist_m <= d_lin:
        return gain_1_s * dist_m
    return math.sqrt(2.0 * accel_m_s2 * (dist_m - 0.5 * d_lin))
