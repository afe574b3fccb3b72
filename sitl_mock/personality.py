"""The personality interface: everything that makes the mock a PX4 or an ArduCopter.

A personality is one module ``sitl_mock/<name>.py`` with a module attribute ``PERSONALITY``,
a subclass of :class:`Personality`. It holds the autopilot's mode encoding, its parameter
table, its default streams, its rules for entering modes, its failsafes and the meaning of an
external setpoint; the core (:mod:`sitl_mock.autopilot`, :mod:`sitl_mock.flight`) calls it
through the methods below and knows no autopilot by name. ``MockConfig(flavor="<name>")``
loads the module, so a third autopilot is one new file.
"""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.modes import Behaviour, Mode
from sitl_mock.parameters import ParamSpec
from sitl_mock.poscontrol import Gains

if TYPE_CHECKING:
    from sitl_mock.autopilot import MockAutopilot
    from sitl_mock.links import LinkState
    from sitl_mock.setpoints import Setpoint
    from sitl_mock.vehicle import Target

# MAV_RESULT
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

#: modules of the package that are not personalities
_CORE = frozenset({"autopilot", "cli", "commands", "config", "flight", "links", "modes", "parameters",
                   "personality", "setpoints", "streams", "telemetry", "transport", "vehicle"})
BUILTIN = ("px4", "ardupilot")

Result = tuple[int, "str | None"]


class Personality(ABC):
    """One autopilot's rules. ``self.ap`` is the :class:`~sitl_mock.autopilot.MockAutopilot`."""

    name: ClassVar[str]
    autopilot: ClassVar[int]  # MAV_AUTOPILOT in HEARTBEAT
    modes: ClassVar[tuple[Mode, ...]]
    initial_mode: ClassVar[str]
    land_mode: ClassVar[str]
    #: LAND keeps a running horizontal position controller and its target (ArduCopter) or
    #: starts from the vehicle's position (PX4); see ``Flight.on_mode_set``
    land_keeps_position_controller: ClassVar[bool] = False
    rtl_mode: ClassVar[str]
    params: ClassVar[tuple[ParamSpec, ...]]
    params_bytewise: ClassVar[bool] = False  # PARAM_VALUE integer encoding (else C cast)
    #: the parameters docs/deploy.md sets on this autopilot (``--deploy-params``)
    deploy_params: ClassVar[Mapping[str, float]] = {}
    default_rates_hz: ClassVar[Mapping[int, float]]  # streams every link starts with
    stream_groups: ClassVar[Mapping[int, tuple[int, ...]] | None] = None  # REQUEST_DATA_STREAM
    flight_sw_version: ClassVar[int]
    ready_text: ClassVar[str]  # STATUSTEXT when the position estimate becomes valid
    no_estimate_text: ClassVar[str]  # pre-arm failure before that
    battery_prearm_text: ClassVar[str]

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self._gains_key: tuple[int, str] | None = None
        self._gains: Gains | None = None

    def gains(self) -> Gains:
        """The controller gains for the current parameters and mode (cached)."""
        key = (self.ap.params.version, self.ap.mode.name)
        if key != self._gains_key or self._gains is None:
            self._gains, self._gains_key = self.make_gains(), key
        return self._gains

    @abstractmethod
    def make_gains(self) -> Gains:
        """Position-controller gains and limits from the parameters (and the mode)."""

    # ------------------------------------------------------------------ mode encoding
    def mode(self, name: str) -> Mode:
        """A mode by name (``ValueError`` when the autopilot has none of that name)."""
        for m in self.modes:
            if m.name == name:
                return m
        raise ValueError(f"unknown {self.name} mode {name!r}")

    def mode_of_custom(self, custom_mode: int) -> Mode | None:
        """The mode whose HEARTBEAT.custom_mode is ``custom_mode``."""
        return next((m for m in self.modes if m.custom_mode == custom_mode), None)

    @abstractmethod
    def decode_do_set_mode(self, base: int, main: int, sub: int) -> tuple[Mode | None, Result]:
        """MAV_CMD_DO_SET_MODE parameters -> (mode, result when there is no mode)."""

    def request_mode(self, mode: Mode) -> Result:
        """A mode change asked for over MAVLink: the autopilot's entry rules."""
        self.ap.set_mode(mode)
        return ACCEPTED, None

    @abstractmethod
    def heartbeat_base_mode(self) -> int:
        """HEARTBEAT.base_mode (without the armed flag)."""

    def system_status(self) -> int:
        """HEARTBEAT.system_status: CRITICAL in a GCS or battery failsafe, STANDBY disarmed."""
        ap = self.ap
        if self.booting():
            return mavlink.MAV_STATE_BOOT
        if ap.gcs_failsafe or ap.battery_level >= 2:
            return mavlink.MAV_STATE_CRITICAL
        if not ap.armed:
            return mavlink.MAV_STATE_STANDBY
        return self.armed_status()

    def booting(self) -> bool:
        return False

    def armed_status(self) -> int:
        return mavlink.MAV_STATE_ACTIVE

    # ------------------------------------------------------------------ commands
    @abstractmethod
    def arm_refused(self, failure: str) -> Result:
        """Answer to an arm command while a pre-arm check fails."""

    @abstractmethod
    def disarm_refused(self) -> Result:
        """Answer to a disarm command in flight (not forced)."""

    @abstractmethod
    def armed_text(self) -> str: ...

    @abstractmethod
    def disarmed_text(self, why: str) -> str: ...

    @abstractmethod
    def takeoff(self, params: list[float]) -> Result:
        """MAV_CMD_NAV_TAKEOFF."""

    @abstractmethod
    def change_speed(self, speed_m_s: float) -> tuple[str, float]:
        """MAV_CMD_DO_CHANGE_SPEED -> (parameter, value) to set."""

    def unknown_mode_text(self, custom_mode: int) -> None:
        """A legacy SET_MODE named no mode of this autopilot."""
        return None

    def takeoff_speed_m_s(self) -> float | None:
        """Climb rate of the take-off mode (None: the normal climb limit)."""
        return None

    def unknown_message_results(self, msg_id: int) -> tuple[Result, int]:
        """(SET_MESSAGE_INTERVAL answer, REQUEST_MESSAGE result) for a message it cannot send."""
        return (DENIED, None), UNSUPPORTED

    # ------------------------------------------------------------------ setpoints
    @abstractmethod
    def accept_setpoint(self, ls: LinkState, sp: Setpoint, type_mask: int) -> None:
        """A decoded SET_POSITION_TARGET_* arrived."""

    @abstractmethod
    def external_target(self, tgt: Target) -> None:
        """Fill the controller target in the external-setpoint mode (OFFBOARD, GUIDED)."""

    def taking_off(self) -> bool:
        """A take-off running inside the external-setpoint mode (ArduCopter GUIDED)."""
        return False

    # ------------------------------------------------------------------ failsafes, limits
    @abstractmethod
    def supervise(self, t: float) -> None:
        """Failsafes, every physics step (armed or not)."""

    @abstractmethod
    def check_battery(self) -> None:
        """Battery failsafe levels (also on the ground: a critical battery blocks arming)."""

    @abstractmethod
    def fence_enabled(self) -> bool: ...

    @abstractmethod
    def speed_limits(self, tgt: Target) -> None:
        """Speed and acceleration caps of the position controller from the parameters."""

    @abstractmethod
    def land_speed(self) -> float: ...

    @abstractmethod
    def rtl_altitude_m(self) -> float: ...

    @abstractmethod
    def disarm_delays(self) -> tuple[float, float]:
        """(after landing, after arming without take-off) [s]; < 0 never."""

    def failsafe_to(self, name: str) -> None:
        """Switch mode for a failsafe, never undoing a more conservative one in progress:
        a landing stays a landing, a return only gives way to a landing."""
        target = self.mode(name)
        current = self.ap.mode.behaviour
        if current is Behaviour.LAND and target != self.ap.mode:
            return
        if current is Behaviour.RTL and target.behaviour is not Behaviour.LAND:
            return
        self.ap.set_mode(target)

    def fence_breach(self, out: bool, inside: bool, text: str) -> bool:
        """Geofence state: True once when the vehicle leaves the fence (hysteresis ``inside``)."""
        if out and not self.ap.fence_breached:
            self.ap.fence_breached = True
            self.ap.statustext(2, text)
            return True
        if self.ap.fence_breached and inside:
            self.ap.fence_breached = False
        return False

    def distance_alt_m(self) -> tuple[float, float]:
        """(horizontal distance from home, altitude above home) [m]."""
        p = self.ap.vehicle.pos_m
        return math.hypot(p[0], p[1]), -p[2]

    @abstractmethod
    def is_gcs_heartbeat(self, msg: Any) -> bool:
        """Whether a HEARTBEAT counts for the GCS link-loss failsafe."""

    @abstractmethod
    def gcs_regained(self) -> None:
        """The GCS is heard again after its failsafe."""

    def extra_prearm_failures(self) -> list[str]:
        """Pre-arm failures of this autopilot's own (after the common ones)."""
        return []

    # ------------------------------------------------------------------ hooks
    def after_physics(self, t: float) -> None:
        """After each physics step of an armed vehicle."""
        return None

    def on_mode_set(self, mode: Mode) -> None:
        """After the mode changed."""
        return None

    def on_ready(self) -> None:
        """Once, when the pre-arm checks first pass."""
        return None

    def on_disarmed(self) -> None:
        """After a disarm."""
        return None

    def periodic(self, t: float) -> None:
        """After the streams of each step."""
        return None

    def extra_messages(self) -> dict[int, Any]:
        """msg id -> builder of the messages only this autopilot sends."""
        return {}

    def streamable(self, msg_id: int) -> bool:
        """Whether a scheduled stream of ``msg_id`` is sent now."""
        return True


def personality_class(name: object) -> type[Personality]:
    """The personality class of module ``sitl_mock.<name>`` (``MockError`` when there is none)."""
    from sitl_mock.config import MockError

    text = str(getattr(name, "value", name))
    bad = MockError(f"flavor must be one of {', '.join(BUILTIN)} (or a personality module), got {name!r}")
    if not text.isidentifier() or text in _CORE:
        raise bad
    try:
        module = importlib.import_module(f"sitl_mock.{text}")
    except ModuleNotFoundError as exc:
        if exc.name == f"sitl_mock.{text}":
            raise bad from None
        raise
    cls = getattr(module, "PERSONALITY", None)
    if not (isinstance(cls, type) and issubclass(cls, Personality)):
        raise bad
    return cls
