"""The autopilot parameters the companion's safety depends on, read at start-up.

The setpoint guard (companion/safety.py) models how the autopilot stops when the setpoints
stop, from its parameters; the GCS failsafe (ArduCopter) and the offboard-loss action (PX4)
decide what a dead companion leaves behind. Before it flies, the companion reads them with
PARAM_REQUEST_READ (by name, a few tries, a bounded wait on the mission clock), then

* the guard uses the values read (in place of the ``[safety]`` ``ap_*`` / ``px4_*`` keys);
* each value docs/deploy.md requires is checked: with ``safety.param_check = "refuse"`` a
  wrong or unanswered one ends the start-up with one line naming the parameter, its value
  and the required value; with ``"warn"`` the line is logged and the flight goes on.

A value counts only when it is plausible and genuinely the autopilot's, whatever
``param_check`` says (these end the start-up with one line, before anything is armed):

* within the autopilot's own range for that parameter (:data:`RANGES`, from its parameter
  metadata: ArduPilot's ``@Range`` / ``@Values`` in the parameter's source file, PX4's
  ``@min`` / ``@max`` in its module's params.c or .yaml): 1e30, 1e-30 or -100 is not a
  setting of the vehicle, and a guard built on it would be meaningless;
* read twice with the same answer (each PARAM_REQUEST_READ is answered once): a frame
  spoofed under the autopilot's ids races the genuine answer, and two different answers
  for one name are refused, never raced; on a signed link (MAVLink 2 signing, unsigned
  frames refused) one answer is enough. A name answered only once is not answered.

Names, units and defaults follow the autopilots' sources:

* ArduCopter: ``GUID_TIMEOUT`` [s] (``ArduCopter/Parameters.cpp``); the position
  controller's jerk, ``PSC_JERK_XY`` / ``PSC_JERK_Z`` [m/s^3] up to 4.6, ``PSC_JERK_NE`` /
  ``PSC_JERK_D`` then ``PSC_NE_JERK`` / ``PSC_D_JERK`` after ArduPilot's renames
  (``libraries/AC_AttitudeControl/AC_PosControl.cpp``, default 5); ``WPNAV_ACCEL`` /
  ``WPNAV_ACCEL_Z`` [cm/s^2] (``libraries/AC_WPNav/AC_WPNav.cpp``), ``WP_ACC`` / ``WP_ACC_Z``
  [m/s^2] in 4.7; ``ATC_ACCEL_R_MAX`` / ``ATC_ACCEL_P_MAX`` [cdeg/s^2]
  (``AC_AttitudeControl.cpp``); ``MAV_GCS_SYSID`` (``SYSID_MYGCS`` before 4.7),
  ``FS_GCS_ENABLE``, ``FS_GCS_TIMEOUT`` [s]. The names are tried together, newest first;
  the one the autopilot answers is used. ArduPilot answers an unknown name with PARAM_ERROR
  (``GCS_Param.cpp``, ``param_io_timer``; older versions stay silent) and a known one with
  PARAM_VALUE, integers cast to float.
* PX4: ``COM_OF_LOSS_T`` [s], ``COM_OBL_RC_ACT`` (commander), ``MPC_ACC_HOR``,
  ``MPC_ACC_DOWN_MAX`` [m/s^2], ``MPC_JERK_AUTO`` [m/s^3], ``MPC_XY_P``, ``MPC_Z_P`` [1/s]
  (``mc_pos_control_params.c``); integers byte-wise in PARAM_VALUE.param_value
  (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from companion.errors import CompanionError

if TYPE_CHECKING:
    from companion.mission import Companion

log = logging.getLogger(__name__)

_INT_TYPES = {1: (8, False), 2: (8, True), 3: (16, False), 4: (16, True), 5: (32, False), 6: (32, True)}


class ParameterRefused(CompanionError):
    """An autopilot parameter the companion's safety needs is wrong or was not answered."""


@dataclass(frozen=True)
class Need:
    """A value docs/deploy.md requires: ``ok(value, own_sysid)`` and how to say it."""

    ok: Callable[[float, int], bool]
    text: Callable[[int], str]


def at_most(limit: float, unit: str) -> Need:
    return Need(lambda v, _s: v <= limit + 1e-6, lambda _s: f"<= {limit:g} {unit}".rstrip())


def at_least(limit: float, unit: str) -> Need:
    return Need(lambda v, _s: v >= limit - 1e-6, lambda _s: f">= {limit:g} {unit}".rstrip())


def one_of(values: dict[int, str]) -> Need:
    return Need(lambda v, _s: int(v) in values and v == int(v),
                lambda _s: " or ".join(f"{k} ({n})" for k, n in values.items()))


#: MAV_GCS_SYSID must be the system id the companion's heartbeats carry
OWN_SYSID = Need(lambda v, s: int(v) == s, lambda s: f"{s} (the companion's system id)")


@dataclass(frozen=True)
class Param:
    """One quantity: the names it goes by (newest first) with the factor to SI units each,
    the unit, the ``[safety]`` key the guard takes it from, and what deploy.md requires."""

    label: str
    names: tuple[tuple[str, float], ...]
    unit: str = ""
    key: str | None = None
    need: Need | None = None


ARDUPILOT = (
    Param("GUID_TIMEOUT", (("GUID_TIMEOUT", 1.0),), "s", "ap_guid_timeout_s", at_most(0.1, "s")),
    Param("PSC_JERK_XY", (("PSC_NE_JERK", 1.0), ("PSC_JERK_NE", 1.0), ("PSC_JERK_XY", 1.0)), "m/s^3",
          "ap_psc_jerk_xy_m_s3", at_least(10.0, "m/s^3")),
    Param("PSC_JERK_Z", (("PSC_D_JERK", 1.0), ("PSC_JERK_D", 1.0), ("PSC_JERK_Z", 1.0)), "m/s^3",
          "ap_psc_jerk_z_m_s3"),
    Param("WPNAV_ACCEL", (("WP_ACC", 1.0), ("WPNAV_ACCEL", 0.01)), "m/s^2", "ap_wpnav_accel_m_s2",
          at_least(3.5, "m/s^2 (WPNAV_ACCEL 350)")),
    Param("WPNAV_ACCEL_Z", (("WP_ACC_Z", 1.0), ("WPNAV_ACCEL_Z", 0.01)), "m/s^2", "ap_wpnav_accel_z_m_s2",
          at_least(2.5, "m/s^2 (WPNAV_ACCEL_Z 250)")),
    Param("ATC_ACCEL_R_MAX", (("ATC_ACCEL_R_MAX", 0.01),), "deg/s^2", "ap_atc_accel_rp_max_deg_s2"),
    Param("ATC_ACCEL_P_MAX", (("ATC_ACCEL_P_MAX", 0.01),), "deg/s^2", "ap_atc_accel_rp_max_deg_s2"),
    # the lean limit, PSC_ANGLE_MAX [deg] (AC_PosControl.cpp) or ANGLE_MAX [cdeg] when it is 0
    # (ArduCopter Parameters.cpp): checked with WPNAV_ACCEL_Z against a_max (lean_check)
    Param("PSC_ANGLE_MAX", (("PSC_ANGLE_MAX", 1.0),), "deg"),
    Param("ANGLE_MAX", (("ANGLE_MAX", 0.01),), "deg"),
    Param("MAV_GCS_SYSID", (("MAV_GCS_SYSID", 1.0), ("SYSID_MYGCS", 1.0)), "", None, OWN_SYSID),
    Param("FS_GCS_ENABLE", (("FS_GCS_ENABLE", 1.0),), "", None,
          one_of({5: "Land", 1: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or Land"})),
    Param("FS_GCS_TIMEOUT", (("FS_GCS_TIMEOUT", 1.0),), "s"),
)

PX4 = (
    Param("COM_OF_LOSS_T", (("COM_OF_LOSS_T", 1.0),), "s", "px4_of_loss_t_s", at_most(0.5, "s")),
    Param("COM_OBL_RC_ACT", (("COM_OBL_RC_ACT", 1.0),), "", None, one_of({5: "Hold", 4: "Land"})),
    Param("MPC_ACC_HOR", (("MPC_ACC_HOR", 1.0),), "m/s^2", "px4_acc_hor_m_s2"),
    Param("MPC_ACC_DOWN_MAX", (("MPC_ACC_DOWN_MAX", 1.0),), "m/s^2", "px4_acc_down_m_s2"),
    Param("MPC_JERK_AUTO", (("MPC_JERK_AUTO", 1.0),), "m/s^3", "px4_jerk_auto_m_s3"),
    Param("MPC_XY_P", (("MPC_XY_P", 1.0),), "1/s", "px4_xy_p"),
    Param("MPC_Z_P", (("MPC_Z_P", 1.0),), "1/s", "px4_z_p"),
)

TABLES = {"ardupilot": ARDUPILOT, "px4": PX4}

#: The autopilots' own range of each name read, in the unit it is sent in: (min, max, where).
#: ArduPilot: ``@Range`` (``@Values`` for an enum) of the master of October 2025
#: (2598e9d4b2); its later renames keep the parameter (same AP_GROUPINFO index) and its range,
#: converted where the unit changed (WP_ACC [m/s^2] = WPNAV_ACCEL [cm/s^2] / 100). PX4:
#: ``@min`` / ``@max`` (``@value`` for an enum).
RANGES: dict[str, tuple[float, float, str]] = {
    "GUID_TIMEOUT": (0.1, 5.0, "ArduCopter/Parameters.cpp"),
    "PSC_JERK_XY": (1.0, 20.0, "libraries/AC_AttitudeControl/AC_PosControl.cpp"),
    "PSC_JERK_NE": (1.0, 50.0, "libraries/AC_AttitudeControl/AC_PosControl.cpp (4.7)"),
    "PSC_NE_JERK": (1.0, 50.0, "AC_PosControl.cpp, PSC_JERK_NE renamed"),
    "PSC_JERK_Z": (5.0, 50.0, "libraries/AC_AttitudeControl/AC_PosControl.cpp"),
    "PSC_JERK_D": (1.0, 50.0, "libraries/AC_AttitudeControl/AC_PosControl.cpp (4.7)"),
    "PSC_D_JERK": (1.0, 50.0, "AC_PosControl.cpp, PSC_JERK_D renamed"),
    "WPNAV_ACCEL": (50.0, 500.0, "libraries/AC_WPNav/AC_WPNav.cpp"),
    "WPNAV_ACCEL_Z": (50.0, 500.0, "libraries/AC_WPNav/AC_WPNav.cpp"),
    "WP_ACC": (0.5, 5.0, "AC_WPNav.cpp, WPNAV_ACCEL in m/s^2"),
    "WP_ACC_Z": (0.5, 5.0, "AC_WPNav.cpp, WPNAV_ACCEL_Z in m/s^2"),
    "ATC_ACCEL_R_MAX": (0.0, 180000.0, "libraries/AC_AttitudeControl/AC_AttitudeControl.cpp"),
    "ATC_ACCEL_P_MAX": (0.0, 180000.0, "libraries/AC_AttitudeControl/AC_AttitudeControl.cpp"),
    "PSC_ANGLE_MAX": (0.0, 45.0, "libraries/AC_AttitudeControl/AC_PosControl.cpp"),
    "ANGLE_MAX": (1000.0, 8000.0, "ArduCopter/Parameters.cpp"),
    "MAV_GCS_SYSID": (1.0, 255.0, "libraries/GCS_MAVLink/GCS.cpp"),
    "SYSID_MYGCS": (1.0, 255.0, "ArduCopter/Parameters.cpp (before 4.7)"),
    "FS_GCS_ENABLE": (0.0, 7.0, "ArduCopter/Parameters.cpp (@Values 0..7)"),
    "FS_GCS_TIMEOUT": (2.0, 120.0, "ArduCopter/Parameters.cpp"),
    "COM_OF_LOSS_T": (0.0, 60.0, "src/modules/commander/commander_params.c"),
    "COM_OBL_RC_ACT": (-1.0, 7.0, "src/modules/commander/commander_params.c (@value -1..7)"),
    "MPC_ACC_HOR": (2.0, 15.0, "src/modules/mc_pos_control/multicopter_autonomous_params.yaml"),
    "MPC_ACC_DOWN_MAX": (2.0, 15.0, "src/modules/mc_pos_control/mc_pos_control_params.c"),
    "MPC_JERK_AUTO": (1.0, 80.0, "src/modules/mc_pos_control/multicopter_autonomous_params.yaml"),
    "MPC_XY_P": (0.0, 2.0, "src/modules/mc_pos_control/multicopter_position_control_gain_params.yaml"),
    "MPC_Z_P": (0.1, 1.5, "src/modules/mc_pos_control/multicopter_position_control_gain_params.yaml"),
}


def decode_value(raw: float, param_type: int, bytewise: bool) -> float:
    """PARAM_VALUE.param_value as a number: PX4 sends integers byte-wise in the float's
    bytes, ArduPilot casts them to float."""
    if bytewise and param_type in _INT_TYPES:
        bits, signed = _INT_TYPES[param_type]
        v = struct.unpack("<I", struct.pack("<f", raw))[0] & ((1 << bits) - 1)
        if signed and v >= 1 << (bits - 1):
            v -= 1 << bits
        return float(v)
    return float(raw)


def _pid(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


@dataclass
class ParamReport:
    """What was read: ``values`` by the name the autopilot answered (SI value and raw),
    ``missing`` the quantities nobody answered, ``problems`` the lines about wrong values."""

    flavor: str
    values: dict[str, dict[str, Any]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    overrides: dict[str, float] = field(default_factory=dict)
    tries: int = 0
    refused: list[str] = field(default_factory=list)  # implausible or conflicting: never flown
    answers: dict[str, list[float]] = field(default_factory=dict)  # every answer, by name

    def as_dict(self) -> dict[str, Any]:
        return {"flavor": self.flavor, "values": self.values, "missing": self.missing,
                "problems": self.problems, "refused": self.refused, "answers": self.answers,
                "tries": self.tries}


async def read_names(c: Companion, names: list[str], timeout_s: float, retries: int, reads: int = 1,
                     on_try: Callable[[int, list[str]], None] | None = None,
                     settle_s: float = 0.0) -> tuple[dict[str, list[Any]], set[str], int]:
    """PARAM_REQUEST_READ of every name (all at once), again for those without ``reads``
    answers yet, up to ``retries`` tries of ``timeout_s`` mission seconds each; then
    ``settle_s`` more of listening (an answer racing the last one is still heard). Returns
    every PARAM_VALUE of the autopilot's ids by name (all of them, in order: the caller
    decides what agrees), the names answered with PARAM_ERROR (not asked again), and the
    number of tries."""
    st, link = c.state, c.link
    got: dict[str, list[Any]] = {}
    dead: set[str] = set()
    wanted = set(names)
    changed = asyncio.Event()

    def listen(m: Any) -> None:
        t = m.get_type()
        if t not in ("PARAM_VALUE", "PARAM_ERROR") or not st.is_from_autopilot(m):
            return
        name = _pid(m.param_id)
        if name not in wanted:
            return
        if t == "PARAM_VALUE":
            got.setdefault(name, []).append(m)
        else:
            dead.add(name)
        changed.set()

    def n_got(n: str) -> int:
        return len(got.get(n, ()))

    link.add_listener(listen)
    tries = 0
    try:
        for tries in range(1, retries + 1):
            todo = [n for n in names if n not in dead and n_got(n) < reads]
            if not todo:
                tries -= 1
                break
            if on_try is not None:
                on_try(tries, todo)
            need = {n: n_got(n) + 1 for n in todo}  # one more answer to this try's request
            for n in todo:
                link.send(link.mav.param_request_read_encode(st.target_system, st.target_component,
                                                             n.encode(), -1))
            with contextlib.suppress(TimeoutError):
                async with c.clock.timeout(timeout_s):
                    while any(n not in dead and n_got(n) < need[n] for n in todo):
                        changed.clear()
                        await changed.wait()
        if settle_s > 0:
            await c.clock.sleep(settle_s)
    finally:
        link.remove_listener(listen)
    return got, dead, max(tries, 1)


def _agreed(report: ParamReport, flavor: str, answers: dict[str, list[Any]], dead: set[str],
            reads: int, bytewise: bool) -> tuple[dict[str, float], set[str], set[str]]:
    """The value of each name whose answers agree (``reads`` of them at least); refusals
    (``report.refused``) of those that conflict or lie outside the autopilot's range; the
    names answered too few times; the names refused."""
    out: dict[str, float] = {}
    once: set[str] = set()
    bad: set[str] = set()
    for name, msgs in answers.items():
        vals = [decode_value(m.param_value, m.param_type, bytewise) for m in msgs]
        report.answers[name] = vals
        if len({struct.pack("<d", v) for v in vals}) > 1 or name in dead:
            shown = ", ".join(f"{v:g}" for v in vals) + (" and PARAM_ERROR" if name in dead else "")
            report.refused.append(f"{flavor} parameter {name}: conflicting answers ({shown}); a second "
                                  "sender answers under the autopilot's ids, none is used")
            bad.add(name)
            continue
        lo, hi, where = RANGES.get(name, (-math.inf, math.inf, ""))
        if not lo <= vals[0] <= hi:
            report.refused.append(f"{flavor} parameter {name} = {vals[0]:g} is outside the autopilot's own "
                                  f"range {lo:g} .. {hi:g} ({where})")
            bad.add(name)
            continue
        if len(vals) < reads:
            once.add(name)
            continue
        out[name] = vals[0]
    return out, once, bad


async def read_autopilot_params(c: Companion) -> ParamReport:
    """Read, check and report the flavour's table (see the module docstring)."""
    cfg = c.cfg.safety
    flavor = str(c.state.flavor.name) if c.state.flavor is not None else "?"
    table = TABLES.get(flavor, ())
    report = ParamReport(flavor)
    if not table:
        return report
    names = [n for p in table for n, _ in p.names]
    c.progress(f"parameters: reading {len(table)} {flavor} parameters the setpoint guard and the "
               f"failsafes depend on")

    def on_try(k: int, todo: list[str]) -> None:
        if k > 2 or (k == 2 and reads == 1):
            c.progress(f"parameters: try {k} of {cfg.param_retries + reads - 1}, still waiting for "
                       f"{', '.join(todo)}")

    # on a signed link every frame taken was signed with our key: one answer is the
    # autopilot's; else two reads must agree (a spoofed answer cannot race the real one)
    reads = 1 if c.link.mav.signing.secret_key is not None else 2
    answers, dead, report.tries = await read_names(
        c, names, cfg.param_timeout_s, cfg.param_retries + reads - 1, reads, on_try,
        settle_s=min(cfg.param_timeout_s, 0.25))
    bytewise = flavor == "px4"
    got, once, refused = _agreed(report, flavor, answers, dead, reads, bytewise)
    own = int(c.link.mav.srcSystem)
    by_key: dict[str, list[float]] = {}
    for p in table:
        hit = next(((n, k) for n, k in p.names if n in got), None)
        if hit is None:
            report.missing.append(p.label)
            if p.need is not None and not any(n in refused for n, _ in p.names):
                alts = "/".join(n for n, _ in p.names)
                how = " twice alike" if any(n in once for n, _ in p.names) else ""
                report.problems.append(f"{flavor} parameter {alts} not answered{how} after {report.tries} "
                                       f"tries (docs/deploy.md requires {p.need.text(own)})")
            continue
        name, factor = hit
        raw = got[name]
        si = raw * factor
        report.values[name] = {"value": raw, "si": si, "unit": p.unit}
        if p.key is not None:
            by_key.setdefault(p.key, []).append(si)
        if p.need is not None and not p.need.ok(si, own):
            shown = f"{raw:g}" + (f" ({si:g} {p.unit})" if factor != 1.0 else (f" {p.unit}" if p.unit else ""))
            report.problems.append(f"{flavor} parameter {name} = {shown}, docs/deploy.md requires "
                                   f"{p.need.text(own)}")
    # several readings of one key (ATC_ACCEL_R_MAX / _P_MAX): the smaller one bounds the jerk
    report.overrides = {k: min(v) for k, v in by_key.items() if all(x > 0 for x in v)}
    if flavor == "ardupilot":
        lean_check(c, report)
    read = ", ".join(f"{n} {v['value']:g}" for n, v in report.values.items())
    c.progress(f"parameters: {read or 'none answered'}"
               + (f"; not answered: {', '.join(report.missing)}" if report.missing else ""))
    c.event("autopilot_params", values={n: v["value"] for n, v in report.values.items()},
            missing=report.missing, problems=report.problems, refused=report.refused)
    c.autopilot_params = report  # in the summary, refused or not
    for line in report.refused + report.problems:
        log.warning("%s", line)
    if report.refused:  # not the autopilot's own plausible value: whatever param_check says
        raise ParameterRefused(report.refused[0])
    if report.problems and cfg.param_check == "refuse":
        raise ParameterRefused(report.problems[0] + ' (safety.param_check = "warn" flies anyway)')
    return report


def lean_check(c: Companion, report: ParamReport) -> None:
    """ArduCopter's lean limit: the guard's ``ap_angle_max_deg``, and with WPNAV_ACCEL_Z it
    must keep the vehicle within a_max (companion.safety.ardupilot_vertical_ff_max):
    g tan(angle) <= sqrt(a_max^2 - WPNAV_ACCEL_Z^2)."""
    from companion.safety import lean_accel_m_s2

    v = report.values
    psc = v.get("PSC_ANGLE_MAX", {}).get("si")
    angle = psc if psc else v.get("ANGLE_MAX", {}).get("si")
    if angle is None or not angle > 0:
        return
    report.overrides["ap_angle_max_deg"] = float(angle)
    a_max = float(c.params.flight.a_max_m_s2)
    acc_z = report.overrides.get("ap_wpnav_accel_z_m_s2", c.cfg.safety.ap_wpnav_accel_z_m_s2)
    worst = math.hypot(lean_accel_m_s2(angle), acc_z)
    if worst > a_max + 1e-6:
        limit = math.degrees(math.atan(math.sqrt(max(0.0, a_max ** 2 - acc_z ** 2)) / 9.80665))
        name = f"PSC_ANGLE_MAX = {psc:g}" if psc else f"PSC_ANGLE_MAX = 0, ANGLE_MAX = {angle * 100:g}"
        report.problems.append(
            f"ardupilot parameter {name}: a lean limit of {angle:g} deg with WPNAV_ACCEL_Z {acc_z:g} m/s^2 "
            f"lets the vehicle accelerate {worst:.2f} m/s^2 > a_max {a_max:g}; docs/deploy.md requires "
            f"PSC_ANGLE_MAX 25 (at most {limit:.1f} deg)")


def safety_with(safety: Any, report: ParamReport) -> Any:
    """The ``[safety]`` section with the values read in place of the configured ones."""
    return replace(safety, **report.overrides) if report.overrides else safety
