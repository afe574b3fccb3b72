"""Parameter tables of the two personalities (only parameters whose behaviour the mock implements).

Values, units and defaults follow the autopilots' own documentation (PX4 parameter
reference, ArduCopter full parameter list). ArduPilot speeds are in cm/s as on the real
vehicle. PX4 sends integer parameters byte-wise in PARAM_VALUE.param_value
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float
(PARAM_ENCODE_C_CAST).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from sitl_mock.modes import Flavor

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
# MAV_PARAM_TYPE -> (bits, signed) of the integer types
_INT_BITS = {1: (8, False), 2: (8, True), 3: (16, False), 4: (16, True), 5: (32, False), 6: (32, True)}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, type, allowed range and meaning."""

    name: str
    default: float
    is_int: bool
    lo: float
    hi: float
    doc: str


def _f(name: str, default: float, lo: float, hi: float, doc: str) -> ParamSpec:
    return ParamSpec(name, float(default), False, lo, hi, doc)


def _i(name: str, default: int, lo: int, hi: int, doc: str) -> ParamSpec:
    return ParamSpec(name, float(default), True, lo, hi, doc)


PX4_PARAMS: tuple[ParamSpec, ...] = (
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard setpoint loss timeout [s]"),
    _i("COM_OBL_RC_ACT", 0, 0, 7, "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    _f("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "data link loss timeout [s]"),
    _i("NAV_DLL_ACT", 0, 0, 6, "data link loss action: 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "disarm this long after landing [s] (< 0 off)"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "disarm this long after arming without takeoff [s] (< 0 off)"),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "takeoff altitude above home [m]"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "maximum horizontal speed [m/s]"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "maximum climb rate [m/s]"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "maximum descent rate [m/s]"),
    _f("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "maximum horizontal acceleration [m/s^2]"),
    _f("MPC_ACC_UP_MAX", 4.0, 1.0, 15.0, "maximum upward acceleration [m/s^2]"),
    _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "takeoff climb rate [m/s]"),
    _f("MPC_LAND_SPEED", 0.7, 0.6, 4.0, "landing descent rate [m/s]"),
    _f("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "return altitude above home [m]"),
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "low battery level (fraction)"),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.25, "critical battery level (fraction)"),
    _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.1, "emergency battery level (fraction)"),
    _i("COM_LOW_BAT_ACT", 0, 0, 3, "battery failsafe: 0 warning, 1 Return at critical, 2 Land at critical, 3 Return at critical / Land at emergency"),
    _i("GF_ACTION", 2, 0, 5, "geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "maximum horizontal distance from home [m] (0 off)"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "maximum altitude above home [m] (0 off)"),
)

ARDUCOPTER_PARAMS: tuple[ParamSpec, ...] = (
    _f("GUID_TIMEOUT", 3.0, 0.1, 5.0, "GUIDED velocity/acceleration target timeout [s]"),
    _i("FS_GCS_ENABLE", 0, 0, 7, "GCS failsafe: 0 disabled, 1 RTL, 5 Land"),
    _f("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "GCS failsafe timeout [s]"),
    _f("DISARM_DELAY", 10.0, 0.0, 127.0, "disarm this long after landing / arming without takeoff [s]"),
    _f("WPNAV_SPEED", 1000.0, 10.0, 2000.0, "horizontal speed [cm/s]"),
    _f("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0, "climb rate [cm/s]"),
    _f("WPNAV_SPEED_DN", 150.0, 10.0, 500.0, "descent rate [cm/s]"),
    _f("WPNAV_ACCEL", 250.0, 50.0, 500.0, "horizontal acceleration [cm/s^2]"),
    _f("WPNAV_ACCEL_Z", 100.0, 50.0, 500.0, "vertical acceleration [cm/s^2]"),
    _f("LAND_SPEED", 50.0, 30.0, 200.0, "final landing descent rate [cm/s]"),
    _f("RTL_ALT", 1500.0, 200.0, 300000.0, "return altitude [cm]"),
    _f("BATT_CAPACITY", 5000.0, 0.0, 1e6, "battery capacity [mAh]"),
    _f("BATT_LOW_MAH", 0.0, 0.0, 1e6, "low battery failsafe remaining capacity [mAh] (0 off)"),
    _f("BATT_CRT_MAH", 0.0, 0.0, 1e6, "critical battery failsafe remaining capacity [mAh] (0 off)"),
    _i("BATT_FS_LOW_ACT", 0, 0, 5, "low battery action: 0 none, 1 Land, 2 RTL"),
    _i("BATT_FS_CRT_ACT", 0, 0, 5, "critical battery action: 0 none, 1 Land, 2 RTL"),
    _i("FENCE_ENABLE", 0, 0, 1, "geofence enabled"),
    _i("FENCE_TYPE", 7, 0, 15, "fence types bitmask: 1 max altitude, 2 circle"),
    _i("FENCE_ACTION", 1, 0, 5, "fence action: 0 report, 1 RTL or Land, 2 Land, 4 Brake"),
    _f("FENCE_RADIUS", 300.0, 30.0, 10000.0, "circular fence radius [m]"),
    _f("FENCE_ALT_MAX", 100.0, 10.0, 1000.0, "fence maximum altitude [m]"),
    _i("SYSID_THISMAV", 1, 1, 255, "MAVLink system id (read-only in the mock)"),
)


class ParamError(ValueError):
    """A parameter name or value the mock does not accept."""


class ParamTable:
    """The live parameter set of one mock vehicle.

    ``table["COM_OF_LOSS_T"]`` reads a value (float); :meth:`set` validates and stores.
    """

    def __init__(self, flavor: Flavor, overrides: Mapping[str, float] | None = None) -> None:
        self.flavor = flavor
        specs = PX4_PARAMS if flavor is Flavor.PX4 else ARDUCOPTER_PARAMS
        self._specs: dict[str, ParamSpec] = {s.name: s for s in specs}
        self._order: list[str] = sorted(self._specs)
        self._values: dict[str, float] = {s.name: s.default for s in specs}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)

    def spec(self, name: str) -> ParamSpec:
        """The specification of a parameter (``ParamError`` when unknown)."""
        if name not in self._specs:
            raise ParamError(f"unknown {self.flavor.value} parameter {name!r}")
        return self._specs[name]

    def index(self, name: str) -> int:
        """Position of ``name`` in PARAM_REQUEST_LIST order."""
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        """Name at a PARAM_REQUEST_READ index (None when out of range)."""
        return self._order[index] if 0 <= index < len(self._order) else None

    def set(self, name: str, value: float) -> float:
        """Validate and store; returns the stored value. Bad name/value: ``ParamError``."""
        spec = self.spec(name)
        v = float(value)
        if not math.isfinite(v):
            raise ParamError(f"parameter {name} must be finite, got {value!r}")
        if not spec.lo <= v <= spec.hi:
            raise ParamError(f"parameter {name}={v:g} outside [{spec.lo:g}, {spec.hi:g}]")
        if spec.is_int:
            if v != int(v):
                raise ParamError(f"parameter {name} is an integer, got {v:g}")
            v = float(int(v))
        self._values[name] = v
        return v

    def mav_type(self, name: str) -> int:
        """MAV_PARAM_TYPE of a parameter."""
        return MAV_PARAM_TYPE_INT32 if self.spec(name).is_int else MAV_PARAM_TYPE_REAL32

    def encode(self, name: str) -> float:
        """PARAM_VALUE.param_value as this flavour encodes it."""
        v = self._values[name]
        if self.spec(name).is_int and self.flavor is Flavor.PX4:
            return struct.unpack("<f", struct.pack("<i", int(v)))[0]
        return v

    def decode(self, name: str, wire_value: float, wire_type: int) -> float:
        """Value of a PARAM_SET as this flavour decodes it (byte-wise ints on PX4)."""
        if self.flavor is Flavor.PX4 and wire_type in _INT_BITS:
            bits, signed = _INT_BITS[wire_type]
            raw = struct.unpack("<I", struct.pack("<f", wire_value))[0] & ((1 << bits) - 1)
            if signed and raw >= 1 << (bits - 1):
                raw -= 1 << bits
            return float(raw)
        return float(wire_value)


def parse_param_assignment(text: str) -> tuple[str, float]:
    """``"NAME=VALUE"`` -> (NAME, VALUE); a bad form is a ``ParamError``."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ParamError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name, float(value)
    except ValueError:
        raise ParamError(f"parameter {name}: value {value!r} is not a number") from None
