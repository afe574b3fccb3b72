"""The autopilot's wind estimate, as it sends it, in the model's frame (ENU).

- ArduPilot: WIND (#168, ardupilotmega dialect) as ``GCS_MAVLINK_Copter::send_wind`` fills it:
  ``direction = degrees(atan2f(-wind.y, -wind.x))`` (where the wind comes FROM, -180..180,
  clockwise from north), ``speed = wind.length()`` (3-D), ``speed_z = wind.z`` (NED, down),
  ``wind`` being the air's velocity in NED. So the air moves towards north
  ``-s_h cos(direction)`` and east ``-s_h sin(direction)`` with the horizontal speed
  ``s_h = sqrt(speed^2 - speed_z^2)``. Copter sends it only while the EKF aids position, in
  the EXTRA3 stream group (or at the rate SET_MESSAGE_INTERVAL asks); it is zero unless the
  EKF's drag fusion runs (EK3_DRAG_BCOEF_X/Y, EK3_DRAG_MCOEF; docs/deploy.md).
- PX4: WIND_COV (#231) as ``MavlinkStreamWindCov`` fills it from the ``wind`` topic:
  ``wind_x`` = windspeed_north, ``wind_y`` = windspeed_east (the air's velocity, NED;
  NaN = unknown), ``wind_z`` 0. Streamed at 0.5 Hz by default, and only while EKF2
  estimates the wind (EKF2_DRAG_CTRL = 1 on a multicopter).

:class:`WindEstimate` keeps the newest valid estimate as (east, north) m/s, the form of
``vlc.alloc.types.Observation.wind_estimate_m_s``. A value that is not finite, faster than
``max_speed_m_s``, an inconsistent WIND (|speed_z| > speed) or a direction outside
[-360, 360] deg is refused and counted by reason (a WIND_COV NaN, the message's "unknown",
as ``unknown``); nothing raises.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.rejections import Rejections

log = logging.getLogger(__name__)


def wind_enu_of_wind_msg(direction_deg: float, speed_m_s: float, speed_z_m_s: float) -> tuple[float, float]:
    """(east, north) m/s of the air, from ArduPilot's WIND fields (module docstring)."""
    s_h = math.sqrt(max(0.0, speed_m_s * speed_m_s - speed_z_m_s * speed_z_m_s))
    d = math.radians(direction_deg)
    return -s_h * math.sin(d), -s_h * math.cos(d)


class WindEstimate:
    """A link listener (``on_message``): the newest wind estimate and its age."""

    def __init__(self, clock: Callable[[], float], source_ok: Callable[[Any], bool], *,
                 max_speed_m_s: float = 60.0) -> None:
        self._clock = clock
        self._source_ok = source_ok
        self.max_speed_m_s = max_speed_m_s
        self.rejections = Rejections("wind estimate", log, quiet=("unknown",))
        self.east_north_m_s: tuple[float, float] | None = None
        self.t_s: float | None = None
        self.source = ""
        self.accepted = 0

    def on_message(self, m: Any) -> None:
        t = m.get_type()
        if t not in ("WIND", "WIND_COV") or not self._source_ok(m):
            return
        try:
            if t == "WIND":
                vals = (float(m.direction), float(m.speed), float(m.speed_z))
                if not all(math.isfinite(x) for x in vals):
                    return self.rejections.reject("non_finite", f"WIND {vals}")
                direction, speed, speed_z = vals
                if not (0.0 <= speed <= self.max_speed_m_s) or abs(speed_z) > speed + 1e-3 \
                        or abs(direction) > 360.0:
                    return self.rejections.reject("out_of_bounds", f"WIND {vals}")
                en = wind_enu_of_wind_msg(direction, speed, speed_z)
            else:
                north, east = float(m.wind_x), float(m.wind_y)
                if math.isnan(north) or math.isnan(east):
                    return self.rejections.reject("unknown", "WIND_COV NaN")  # the message's "unknown"
                if not (math.isfinite(north) and math.isfinite(east)) or math.hypot(north, east) > self.max_speed_m_s:
                    return self.rejections.reject("out_of_bounds", f"WIND_COV {north} {east}")
                en = (east, north)
        except (AttributeError, TypeError, ValueError, OverflowError) as exc:
            self.rejections.reject("invalid", f"{t}: {type(exc).__name__}"[:80])
            return
        self.east_north_m_s = en
        self.t_s = self._clock()
        self.source = t
        self.accepted += 1

    def estimate(self, max_age_s: float = 10.0) -> np.ndarray | None:
        """(east, north) m/s, or None when none arrived within ``max_age_s`` (mission s)."""
        if self.east_north_m_s is None or self.t_s is None or self._clock() - self.t_s > max_age_s:
            return None
        return np.asarray(self.east_north_m_s, dtype=float)

    def stats(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "source": self.source, "rejected": self.rejections.as_dict()}
