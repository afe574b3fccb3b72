"""Flight modes of the two personalities and how they appear on the wire.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (main modes
1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO, 6 OFFBOARD, 7 STABILIZED; AUTO sub-modes 2 TAKEOFF,
3 LOITER, 5 RTL, 6 LAND). ArduCopter sends its mode number (0 STABILIZE, 2 ALT_HOLD,
4 GUIDED, 5 LOITER, 6 RTL, 9 LAND, 16 POSHOLD, 17 BRAKE).

Each mode maps to one :class:`Behaviour` that the mock's controller implements.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, StrEnum

#: PX4 SITL instance 0: API link (MAVSDK's udpin://0.0.0.0:14540) and ground-station link.
DEFAULT_LINKS: tuple[str, ...] = ("udpout://127.0.0.1:14540", "udpout://127.0.0.1:14550")
#: PX4 SITL's default home (Zurich), degrees, degrees, metres AMSL.
DEFAULT_HOME: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
#: sensor names accepted by the failed-health fault (SYS_STATUS bits in autopilot.HEALTH_BITS)
HEALTH_NAMES: tuple[str, ...] = ("accel", "ahrs", "baro", "battery", "gps", "gyro", "mag", "prearm", "rc")


class Flavor(StrEnum):
    """Which autopilot the mock impersonates."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class Behaviour(Enum):
    """What the vehicle does in a mode (the mock has no RC: manual modes hold)."""

    HOLD = "hold"  # hold the current position (manual modes with centred sticks, loiter, brake)
    TAKEOFF = "takeoff"  # climb to the takeoff altitude, then hold
    EXTERNAL = "external"  # follow external setpoints (PX4 OFFBOARD, ArduCopter GUIDED)
    RTL = "rtl"  # climb to the return altitude, fly home, land
    LAND = "land"  # descend at the landing speed and disarm on touchdown


@dataclass(frozen=True)
class Mode:
    """One flight mode: its name, wire value and behaviour."""

    name: str
    custom_mode: int
    behaviour: Behaviour


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word: ``main << 16 | sub << 24``."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


PX4_MODES: tuple[Mode, ...] = (
    Mode("MANUAL", px4_custom_mode(1), Behaviour.HOLD),
    Mode("ALTCTL", px4_custom_mode(2), Behaviour.HOLD),
    Mode("POSCTL", px4_custom_mode(3), Behaviour.HOLD),
    Mode("AUTO.TAKEOFF", px4_custom_mode(4, 2), Behaviour.TAKEOFF),
    Mode("AUTO.LOITER", px4_custom_mode(4, 3), Behaviour.HOLD),
    Mode("AUTO.RTL", px4_custom_mode(4, 5), Behaviour.RTL),
    Mode("AUTO.LAND", px4_custom_mode(4, 6), Behaviour.LAND),
    Mode("OFFBOARD", px4_custom_mode(6), Behaviour.EXTERNAL),
    Mode("STABILIZED", px4_custom_mode(7), Behaviour.HOLD),
)

ARDUCOPTER_MODES: tuple[Mode, ...] = (
    Mode("STABILIZE", 0, Behaviour.HOLD),
    Mode("ALT_HOLD", 2, Behaviour.HOLD),
    Mode("GUIDED", 4, Behaviour.EXTERNAL),
    Mode("LOITER", 5, Behaviour.HOLD),
    Mode("RTL", 6, Behaviour.RTL),
    Mode("LAND", 9, Behaviour.LAND),
    Mode("POSHOLD", 16, Behaviour.HOLD),
    Mode("BRAKE", 17, Behaviour.HOLD),
)

#: PX4 COM_OBL_RC_ACT / NAV_DLL_ACT / GF_ACTION style action codes -> mode names.
PX4_OFFBOARD_LOSS_ACTIONS: dict[int, str] = {
    0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER",
}


def modes_of(flavor: Flavor) -> tuple[Mode, ...]:
    """All modes of a flavour."""
    return PX4_MODES if flavor is Flavor.PX4 else ARDUCOPTER_MODES


def mode_by_name(flavor: Flavor, name: str) -> Mode:
    """Look a mode up by name; a bad name is a ``ValueError``."""
    for m in modes_of(flavor):
        if m.name == name:
            return m
    raise ValueError(f"unknown {flavor.value} mode {name!r}")


def mode_by_custom(flavor: Flavor, custom_mode: int) -> Mode | None:
    """The mode whose wire value is ``custom_mode`` (None when there is none)."""
    for m in modes_of(flavor):
        if m.custom_mode == custom_mode:
            return m
    if flavor is Flavor.PX4 and (custom_mode >> 16) & 0xFF == 4 and (custom_mode >> 24) == 0:
        return mode_by_name(flavor, "AUTO.LOITER")  # AUTO without a sub-mode: PX4 loiters
    return None
