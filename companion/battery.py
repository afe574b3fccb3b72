"""The power the vehicle really draws, from the autopilot's battery telemetry.

:class:`BatteryMeter` listens to BATTERY_STATUS (#147) and SYS_STATUS (#1) of the autopilot
and gives the mean electrical power over a time window (a slot): the integral of
voltage x current over the window divided by its length.

Reading the messages as the autopilots fill them:

- BATTERY_STATUS: ``voltages[10]`` cell voltages in mV, UINT16_MAX = no such cell; an
  autopilot that cannot measure cells puts the pack voltage into the first entries
  (ArduPilot ``GCS_MAVLINK::send_battery_status``: chunks of at most 65534 mV), so the pack
  voltage is the sum of the valid entries, plus ``voltages_ext[4]`` (MAVLink 2 extension, 0
  = none); ``current_battery`` in cA, -1 = not measured; ``id`` the battery (only
  ``battery_id``, 0 by default, is metered: a second pack is another supply).
- SYS_STATUS: ``voltage_battery`` mV (UINT16_MAX = unknown), ``current_battery`` cA (-1 =
  unknown): the primary battery, used where no BATTERY_STATUS sample covers a window.

Each sample is held from its arrival (on the mission clock) until the next one (zero-order
hold), for at most ``max_age_s``: a window with samples covering less than ``min_coverage``
of it has no measurement (``reason`` says why). Nothing from the link is used unchecked:
only the autopilot's own frames count (the caller's ``source_ok``), and a value outside
:class:`BatteryLimits` (a negative current, an absurd voltage or power, a frame repeated
with the same sequence number and content) is refused and counted by reason in
``rejections``, never raised. A plausible but false value from a hostile sender cannot be
told from a true one here: MAVLink 2 signing (``link.signing_key_file``) keeps such frames
out at the link.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.rejections import Rejections

log = logging.getLogger(__name__)

UINT16_MAX = 65535


@dataclass(frozen=True)
class BatteryLimits:
    """What battery telemetry a multicopter can physically report."""

    max_voltage_v: float = 100.0  # a 24S pack at 4.2 V a cell
    max_current_a: float = 400.0
    max_power_w: float = 10_000.0
    max_age_s: float = 2.0  # a sample stands for at most this long (mission s)
    min_coverage: float = 0.5  # a window needs samples over at least this fraction of it


def limits_for(params: Any) -> BatteryLimits:
    """The limits for the airframe of ``params``: at most ten times its hover power plus the
    avionics (a multirotor at thrust/weight 2 draws about 2.8 times its hover power, so a
    payload or a strong wind stays far inside; 10 kW of telemetry from a 2 kg vehicle is not)."""
    from vlc.power import propulsion_power_w

    hover = float(propulsion_power_w(0.0, params.rotor)) + params.rotor.avionics_power_w
    return BatteryLimits(max_power_w=10.0 * hover)


@dataclass(frozen=True)
class PowerReading:
    """Mean power over a window: ``power_w`` None when not measurable (``reason``)."""

    power_w: float | None
    samples: int  # samples that arrived inside the window
    source: str  # "BATTERY_STATUS", "SYS_STATUS" or ""
    coverage: float  # fraction of the window covered by fresh samples
    reason: str = ""  # "" | "no_samples" | "stale"


@dataclass(frozen=True)
class _Sample:
    t_s: float
    voltage_v: float
    current_a: float

    @property
    def power_w(self) -> float:
        return self.voltage_v * self.current_a


class BatteryMeter:
    """A link listener (``on_message``) and the mean power over windows (``mean_power``)."""

    def __init__(self, clock: Callable[[], float], source_ok: Callable[[Any], bool], *,
                 battery_id: int = 0, limits: BatteryLimits | None = None, keep: int = 20_000) -> None:
        self._clock = clock
        self._source_ok = source_ok
        self.battery_id = battery_id
        self.limits = limits or BatteryLimits()
        self.rejections = Rejections("battery telemetry", log)
        self._samples: dict[str, deque[_Sample]] = {"BATTERY_STATUS": deque(maxlen=keep),
                                                    "SYS_STATUS": deque(maxlen=keep)}
        self._last_frame: dict[str, tuple[int, bytes]] = {}
        self.accepted = 0

    # --- listener --------------------------------------------------------------------
    def on_message(self, m: Any) -> None:
        t = m.get_type()
        if t not in self._samples or not self._source_ok(m):
            return
        try:
            vi = self._read(m, t)
        except ValueError as exc:
            self.rejections.reject("out_of_bounds", f"{t}: {exc}"[:160])
            return
        except (AttributeError, TypeError, OverflowError) as exc:
            self.rejections.reject("invalid", f"{t}: {type(exc).__name__}: {exc}"[:160])
            return
        if vi is None:
            return
        frame = (m.get_seq(), bytes(m.get_payload() or b""))
        if self._last_frame.get(t) == frame:
            self.rejections.reject("repeated_frame", f"{t} seq {frame[0]}")
            return
        v, i = vi
        lim = self.limits
        if not (math.isfinite(v) and math.isfinite(i)):
            return self.rejections.reject("non_finite", f"{t} {v} V {i} A")
        if i < 0.0:
            return self.rejections.reject("negative_current", f"{t} {i:.2f} A")
        if not (0.0 < v <= lim.max_voltage_v) or i > lim.max_current_a or v * i > lim.max_power_w:
            return self.rejections.reject("out_of_bounds", f"{t} {v:.3f} V {i:.2f} A")
        self._last_frame[t] = frame
        # arrival on the mission clock, to the microsecond: a lock-step clock reaches the same
        # instant through different float sums in two runs (1e-13 s apart); the same records
        # need the same times
        self._samples[t].append(_Sample(round(self._clock(), 6), v, i))
        self.accepted += 1

    def _read(self, m: Any, t: str) -> tuple[float, float] | None:
        """(voltage V, current A), or None when the message measures neither; a frame with
        an impossible ``battery_remaining`` (int8, -1 = unknown) is refused as a whole."""
        rem = int(m.battery_remaining)
        if rem > 100 or rem < -1:
            raise ValueError(f"battery_remaining {rem}")
        if t == "BATTERY_STATUS":
            if int(m.id) != self.battery_id:
                return None
            cells = [int(x) for x in m.voltages if int(x) != UINT16_MAX]
            ext = [int(x) for x in (getattr(m, "voltages_ext", None) or []) if int(x) != 0]
            mv = sum(cells) + sum(ext)
            ca = int(m.current_battery)
        else:
            mv = int(m.voltage_battery)
            if mv == UINT16_MAX:
                return None
            ca = int(m.current_battery)
        if ca == -1 or mv <= 0:
            return None  # not measured (MAVLink: -1 / no cell) - nothing to count
        return mv / 1000.0, ca / 100.0

    # --- windows ---------------------------------------------------------------------
    def mean_power(self, t0_s: float, t1_s: float) -> PowerReading:
        """Mean power [W] over [t0_s, t1_s] (mission s, taken to the microsecond) from
        BATTERY_STATUS, else SYS_STATUS."""
        t0_s, t1_s = round(t0_s, 6), round(t1_s, 6)
        first = self._window("BATTERY_STATUS", t0_s, t1_s)
        if first.power_w is not None:
            return first
        second = self._window("SYS_STATUS", t0_s, t1_s)
        if second.power_w is not None or first.reason == "no_samples":
            return second if second.power_w is not None or second.reason != "no_samples" else first
        return first

    def _window(self, source: str, t0: float, t1: float) -> PowerReading:
        span = t1 - t0
        if not span > 0:
            return PowerReading(None, 0, source, 0.0, "no_samples")
        samples = self._samples[source]
        before: _Sample | None = None
        inside: list[_Sample] = []
        for s in reversed(samples):  # newest first; stop once before the window
            if s.t_s > t1:
                continue
            if s.t_s < t0:
                before = s
                break
            inside.append(s)
        inside.reverse()
        seq = ([before] if before is not None else []) + inside
        if not seq:
            return PowerReading(None, 0, source, 0.0, "no_samples")
        energy = covered = 0.0
        for k, s in enumerate(seq):
            start = max(s.t_s, t0)
            end = min(seq[k + 1].t_s if k + 1 < len(seq) else t1, t1, s.t_s + self.limits.max_age_s)
            if end > start:
                energy += s.power_w * (end - start)
                covered += end - start
        coverage = covered / span
        if coverage < self.limits.min_coverage:
            return PowerReading(None, len(inside), source, coverage, "stale" if seq else "no_samples")
        return PowerReading(energy / covered, len(inside), source, coverage)

    def stats(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "rejected": self.rejections.as_dict()}
