"""The air the mock flies in: the wind (steady part and gusts), what the autopilot's
estimator reports of it, and the field conditions that set the airframe's power curve.

The conditions are :class:`vlc.field.FieldConditions` (the same object the MDP draws per
task): ENU, the wind given as (east, north), the velocity the air moves with. Here the wind
is turned into LOCAL_NED once (``wind_ned``), so everything else in the mock stays NED.
Time is sim time since boot: both sorties of a lock-step demo reach their first slot at the
same sim time, so they meet the same gusts (the gusts are stationary, so any origin gives
the same statistics).

The estimate is what an autopilot's EKF would report (``estimate_ned``): the conditions'
``wind_estimate_at`` (the steady wind plus the task's estimate error; it does not follow
the gusts). A constant ``Faults.wind_ned_m_s`` (``--wind``) is added to both the truth and
the estimate (an old-style constant wind is estimated exactly).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from sitl_mock.autopilot import MockAutopilot
    from sitl_mock.config import Faults

Vec3 = tuple[float, float, float]
_ZERO: Vec3 = (0.0, 0.0, 0.0)
_GRID = 64  # wind evaluations per vectorised call (1.28 s of sim at the 20 ms physics step)


class Air:
    """Wind and its estimate for one mock vehicle. ``conditions``: a
    :class:`vlc.field.FieldConditions` or None (still air plus the constant fault wind)."""

    def __init__(self, conditions: Any, faults: Callable[[], Faults], dt_s: float = 0.02) -> None:
        self.conditions = conditions
        self._faults = faults
        self._dt = dt_s
        self._t: float | None = None
        self._now: Vec3 = _ZERO
        self._grid_t0 = math.inf
        self._grid: list[tuple[float, float]] = []

    def wind_ned(self, t_s: float) -> Vec3:
        """The true wind at sim time ``t_s`` [NED m/s] (cached for the tick)."""
        if t_s != self._t:
            self._t = t_s
            const = self._faults().wind_ned_m_s
            if self.conditions is None:
                self._now = (float(const[0]), float(const[1]), float(const[2]))
            else:
                east, north = self._conditions_wind(t_s)
                self._now = (north + const[0], east + const[1], float(const[2]))
        return self._now

    def _conditions_wind(self, t_s: float) -> tuple[float, float]:
        """``conditions.wind_at`` evaluated for the next _GRID ticks in one vectorised call
        (a call per tick would cost more than the rest of the physics); a tick time off the
        grid by more than 1 us starts a new grid there."""
        k = round((t_s - self._grid_t0) / self._dt) if self._grid else -1
        if not (0 <= k < len(self._grid) and abs(t_s - (self._grid_t0 + k * self._dt)) < 1e-6):
            import numpy as np

            self._grid_t0, k = t_s, 0
            ts = t_s + self._dt * np.arange(_GRID)
            self._grid = [(float(e), float(n)) for e, n in np.asarray(self.conditions.wind_at(ts))]
        return self._grid[k]

    @property
    def now_ned(self) -> Vec3:
        """The wind of the last tick [NED m/s] (for telemetry: airspeed)."""
        return self._now

    def estimate_ned(self, t_s: float) -> Vec3:
        """The autopilot's wind estimate at ``t_s`` [NED m/s] (estimate error included)."""
        const = self._faults().wind_ned_m_s
        if self.conditions is None:
            return (float(const[0]), float(const[1]), float(const[2]))
        east, north = self.conditions.wind_estimate_at(t_s)
        return (float(north) + const[0], float(east) + const[1], float(const[2]))


def wind_message_fields(est_ned: Vec3) -> tuple[float, float, float]:
    """ArduPilot's WIND (#168) fields for an estimate ``est_ned`` (the air's velocity, NED):
    (direction the wind comes FROM [deg, -180..180], 3-D speed [m/s], speed_z [m/s, NED
    down]), as ``GCS_MAVLINK_Copter::send_wind`` computes them:
    ``degrees(atan2f(-wind.y, -wind.x)), wind.length(), wind.z``."""
    n, e, d = est_ned
    return math.degrees(math.atan2(-e, -n)), math.sqrt(n * n + e * e + d * d), d


def ardupilot_drag_fusion(ap: MockAutopilot) -> bool:
    """EKF3 estimates the wind (``NavEKF3_core::SampleDragData``): a ballistic coefficient
    EK3_DRAG_BCOEF_X/Y above 1 or a momentum drag coefficient EK3_DRAG_MCOEF above 0.001."""
    p = ap.params
    return p["EK3_DRAG_BCOEF_X"] > 1.0 or p["EK3_DRAG_BCOEF_Y"] > 1.0 or p["EK3_DRAG_MCOEF"] > 0.001


def ardupilot_wind(ap: MockAutopilot) -> Any:
    """WIND (#168, ardupilotmega), as ``GCS_MAVLINK_Copter::send_wind``: only with an airspeed
    vector (``NavEKF3_core::getAirSpdVec``: the EKF aids position, here once ready), the
    estimate (0 while the wind states are inhibited: no drag fusion); the direction the wind
    comes FROM ``degrees(atan2f(-wind.y, -wind.x))``, the 3-D length, wind.z (NED)."""
    if not ap.was_ready:
        return None
    est = ap.air.estimate_ned(ap.sim_time_s) if ardupilot_drag_fusion(ap) else _ZERO
    direction, speed, speed_z = wind_message_fields(est)
    return mavlink.MAVLink_wind_message(direction=direction, speed=speed, speed_z=speed_z)


#: WIND_COV var_horiz [m^2/s^2]: variance_north + variance_east of an estimate good to
#: 0.5 m/s per axis (vlc.params.FieldRanges.wind_estimate_std_m_s)
WIND_VAR_HORIZ_M2_S2 = 0.5


def px4_wind_cov(ap: MockAutopilot) -> Any:
    """WIND_COV (#231), as PX4's ``MavlinkStreamWindCov``: wind_x = the ``wind`` topic's
    windspeed_north, wind_y = windspeed_east (the air's velocity, NED), wind_z 0, var_horiz =
    variance_north + variance_east; only while EKF2 estimates the wind (``EKF2::
    PublishWindEstimate`` when ``get_wind_status()``: drag fusion, EKF2_DRAG_CTRL, which
    runs in the air)."""
    if not (ap.params["EKF2_DRAG_CTRL"] and ap.was_ready and not ap.vehicle.on_ground):
        return None
    n, e, _ = ap.air.estimate_ned(ap.sim_time_s)
    return mavlink.MAVLink_wind_cov_message(
        time_usec=int(ap.sim_time_s * 1e6), wind_x=n, wind_y=e, wind_z=0.0, var_horiz=WIND_VAR_HORIZ_M2_S2,
        var_vert=0.0, wind_alt=ap.telemetry.latlon()[2], horiz_accuracy=0.0, vert_accuracy=0.0)
