"""Position controller of the mock: a jerk-limited command model and a P/PI cascade.

Follows ArduPilot's ``AP_Math/control.cpp`` and ``AC_PosControl``:

- *command model* (``shape_pos_vel_accel``): a desired state (position, velocity,
  acceleration) that moves towards the target with the correction limited to ``vel_max``
  (``sqrt_controller`` on the position error with gain ``0.5 jerk / accel`` and second-order
  limit ``accel / 2``), the acceleration correction to ``accel_max`` and the rate of change of
  the acceleration to ``jerk_max``. The target's velocity and acceleration are fed forward
  on top, *not* limited (``limit_output = false``, as GUIDED calls it).
- *tracking* (``AC_PosControl::update_NE_controller``): velocity reference = desired
  velocity + ``sqrt_controller(pos_p, accel_max)`` of the position error; acceleration =
  desired acceleration + PI of the velocity error, limited by the lean angle
  (``g tan(angle_max)``).

PX4's OFFBOARD (``PositionControl.cpp``) has no command model: the setpoint goes straight to
the cascade, the *total* velocity setpoint is constrained to MPC_XY_VEL_MAX and
MPC_Z_VEL_MAX_UP/DN, and the tilt to MPC_TILTMAX_AIR. ``Target.shaped = False`` selects that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Vec = list[float]


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """ArduPilot ``sqrt_controller``: linear ``p * error`` close in, ``sqrt(2 a |e|)`` beyond,
    never more than ``|error| / dt``."""
    e = abs(error)
    if second_ord_lim <= 0.0:
        c = e * p
    elif p <= 0.0:
        c = math.sqrt(2.0 * second_ord_lim * e)
    else:
        linear = second_ord_lim / (p * p)
        c = math.sqrt(2.0 * second_ord_lim * (e - 0.5 * linear)) if e > linear else e * p
    if dt > 0.0:
        c = min(c, e / dt)
    return math.copysign(c, error)


def shape_vel_accel_2d(vix: float, viy: float, aix: float, aiy: float, vx: float, vy: float, ax: float,
                       ay: float, accel_max: float, jerk_max: float, dt: float) -> tuple[float, float]:
    """New desired horizontal acceleration (ArduPilot ``shape_vel_accel_xy``, limit_total
    false; the corner-acceleration split is not modelled)."""
    ex, ey = vix - vx, viy - vy
    e = math.hypot(ex, ey)
    tx = ty = 0.0
    if e > 1e-12:
        c = min(sqrt_controller(e, jerk_max / accel_max, jerk_max, dt), accel_max) / e
        tx, ty = ex * c, ey * c
    dx, dy = tx + aix - ax, ty + aiy - ay  # feed-forward acceleration on top
    d, lim = math.hypot(dx, dy), jerk_max * dt
    if d > lim:
        dx, dy = dx * lim / d, dy * lim / d
    return ax + dx, ay + dy


def shape_pos_vel_accel_2d(pix: float, piy: float, vix: float, viy: float, aix: float, aiy: float,
                           px: float, py: float, vx: float, vy: float, ax: float, ay: float,
                           vel_max: float, accel_max: float, jerk_max: float, dt: float) -> tuple[float, float]:
    """New desired horizontal acceleration (ArduPilot ``shape_pos_vel_accel_xy``, limit_total
    false): correction velocity ``sqrt_controller(pos error, 0.5 j / a, a / 2)`` within
    ``vel_max``, plus the target's velocity."""
    ex, ey = pix - px, piy - py
    e = math.hypot(ex, ey)
    tx = ty = 0.0
    if e > 1e-12:
        c = sqrt_controller(e, 0.5 * jerk_max / accel_max, 0.5 * accel_max, dt)
        if vel_max > 0.0:
            c = min(c, vel_max)
        tx, ty = ex * c / e, ey * c / e
    return shape_vel_accel_2d(tx + vix, ty + viy, aix, aiy, vx, vy, ax, ay, accel_max, jerk_max, dt)


def shape_vel_accel_1d(vi: float, ai: float, v: float, a: float, accel_max: float, jerk_max: float,
                       dt: float) -> float:
    """1-D ``shape_vel_accel`` (vertical)."""
    t = sqrt_controller(vi - v, jerk_max / accel_max, jerk_max, dt)
    t = max(-accel_max, min(accel_max, t)) + ai
    lim = jerk_max * dt
    return a + max(-lim, min(lim, t - a))


def shape_pos_vel_accel_1d(pi: float, vi: float, ai: float, p: float, v: float, a: float, vel_max: float,
                           accel_max: float, jerk_max: float, dt: float) -> float:
    """1-D ``shape_pos_vel_accel`` (vertical; ``vel_max`` for the direction of the error)."""
    c = sqrt_controller(pi - p, 0.5 * jerk_max / accel_max, 0.5 * accel_max, dt)
    if vel_max > 0.0:
        c = max(-vel_max, min(vel_max, c))
    return shape_vel_accel_1d(c + vi, ai, v, a, accel_max, jerk_max, dt)


@dataclass
class Gains:
    """Cascade gains and limits of one autopilot (defaults: ArduCopter's, AC_PosControl.cpp)."""

    pos_xy_p: float = 1.0  # PSC_POSXY_P [1/s]
    vel_xy_p: float = 2.0  # PSC_VELXY_P [1/s]
    vel_xy_i: float = 1.0  # PSC_VELXY_I [1/s^2]
    pos_z_p: float = 1.0  # PSC_POSZ_P
    vel_z_p: float = 5.0  # PSC_VELZ_P
    vel_z_i: float = 1.0  # (ArduCopter's integrator is on the acceleration loop, PSC_ACCZ_I)
    jerk_xy_m_s3: float = 5.0  # PSC_JERK_XY
    jerk_z_m_s3: float = 5.0  # PSC_JERK_Z
    tilt_max_rad: float = math.radians(30.0)  # ANGLE_MAX 3000 cdeg
    pos_sqrt: bool = True  # position P as sqrt_controller (ArduPilot) or linear (PX4)
    shaped: bool = True  # a command model between the target and the cascade
    limit_total_vel: bool = False  # PX4: the whole velocity setpoint is within the limits
    # velocity integrator's anti-windup: "ardupilot" (AC_PID_2D::update_i: it may not grow
    # along the saturated acceleration, its length <= PSC_VELXY_IMAX) or "px4"
    # (PositionControl::_velocityControl: tracking anti-windup with gain 2 / P)
    antiwindup: str = "ardupilot"
    vel_xy_imax_m_s2: float = 10.0  # PSC_VELXY_IMAX 1000 cm/s^2 (AC_PosControl.h POSCONTROL_VEL_XY_IMAX)


@dataclass
class CommandModel:
    """Desired state of the command model (NED) and the velocity integrator."""

    pos: Vec = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: Vec = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: Vec = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_int: Vec = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_ref: Vec = field(default_factory=lambda: [0.0, 0.0, 0.0])  # the cascade's velocity setpoint
    active: bool = False

    def reset(self, pos: Vec, vel: Vec, acc: Vec) -> None:
        """Start from the vehicle's state (as ``init_NE_controller`` / ``init_U_controller``)."""
        self.pos, self.vel, self.acc = list(pos), list(vel), list(acc)
        self.vel_int = [0.0, 0.0, 0.0]
        self.active = True

    def advance(self, dt: float) -> None:
        """``update_pos_vel_accel``: the desired state moves along its velocity/acceleration."""
        for i in range(3):
            self.pos[i] += self.vel[i] * dt + 0.5 * self.acc[i] * dt * dt
            self.vel[i] += self.acc[i] * dt
