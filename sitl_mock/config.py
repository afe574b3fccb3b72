"""Configuration of the mock: :class:`MockConfig` (one vehicle), :class:`Faults` (injected
faults, changeable while it runs) and :class:`MockError` (a bad value, one line)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from sitl_mock import transport
from sitl_mock.modes import DEFAULT_HOME, DEFAULT_LINKS, HEALTH_NAMES, Flavor
from sitl_mock.vehicle import VehicleLimits


class MockError(ValueError):
    """A bad configuration of the mock (one line, names the bad value)."""


@dataclass
class Faults:
    """Injected faults; may be changed while the mock runs. Times are sim seconds since boot.

    link_drops: (start_s, duration_s) windows in which no byte goes in or out;
    heartbeat_silences: windows in which no HEARTBEAT is sent; deny_commands: MAV_CMD ids
    answered DENIED; packet_loss: probability of dropping each packet (both directions);
    failed_health: sensor names (see ``modes.HEALTH_NAMES``) reported unhealthy; wind_ned_m_s.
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
            if name not in HEALTH_NAMES:
                raise MockError(f"unknown health bit {name!r}; one of {', '.join(HEALTH_NAMES)}")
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
    field_conditions: the task's field conditions as ``vlc.field.FieldConditions.to_dict()`` (wind and
    gusts, payload, drag area, the wind estimate's error; None: still air and the profile's
    airframe), see :mod:`sitl_mock.air`.
    """

    flavor: Flavor | str = Flavor.PX4  # or the module name of another personality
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
    lockstep: bool = False  # sim time advances only on the time master's TIMESYNC requests
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    field_conditions: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        from sitl_mock.personality import personality_class

        personality_class(self.flavor)  # MockError naming the flavour when there is none
        if self.flavor in {f.value for f in Flavor}:
            object.__setattr__(self, "flavor", Flavor(self.flavor))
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
        if self.field_conditions is not None:
            self.conditions()  # MockError naming the bad value

    def conditions(self) -> Any:
        """The field conditions (``vlc.field.FieldConditions``) or None."""
        if self.field_conditions is None:
            return None
        from vlc.field import FieldConditions

        try:
            return FieldConditions.from_dict(dict(self.field_conditions))
        except (TypeError, ValueError) as exc:
            raise MockError(f"field conditions: {exc}") from None
