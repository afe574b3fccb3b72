"""The ArduCopter personality: mode numbers, parameters, stream groups, GUIDED rules, failsafes.

ArduCopter sends its mode number in HEARTBEAT.custom_mode (0 STABILIZE, 2 ALT_HOLD, 4 GUIDED,
5 LOITER, 6 RTL, 9 LAND, 16 POSHOLD, 17 BRAKE). Parameters follow ArduCopter's parameter
list (speeds in cm/s as on the vehicle); integers are cast to float in PARAM_VALUE. It
streams nothing but HEARTBEAT until asked (REQUEST_DATA_STREAM groups, SET_MESSAGE_INTERVAL).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.air import ardupilot_wind
from sitl_mock.modes import Behaviour, Mode
from sitl_mock.parameters import ParamSpec, integer, real
from sitl_mock.personality import ACCEPTED, DENIED, FAILED, Personality, Result
from sitl_mock.poscontrol import Gains

if TYPE_CHECKING:
    from sitl_mock.links import LinkState
    from sitl_mock.setpoints import Setpoint
    from sitl_mock.vehicle import Target

_INIT_S = 3.0  # ArduCopter reports base_mode 89 for its first ~3 s (reference trace)

class GuidedTarget:
    """GUIDED's current target (mode_guided.cpp guided_pos_target_cm / vel / accel)."""

    sub: str = ""  # "", pos, posvelaccel, velaccel, accel
    pos: list[float] | None = None
    vel: list[float] | None = None
    acc: list[float] | None = None
    t_s: float = 0.0  # update_time_ms
    timed_out: bool = False

    def __init__(self, sub: str = "", pos: Any = None, vel: Any = None, acc: Any = None, t_s: float = 0.0) -> None:
        self.sub, self.t_s, self.timed_out = sub, t_s, False
        self.pos = list(pos) if pos is not None else None
        self.vel = list(vel) if vel is not None else ([0.0, 0.0, 0.0] if sub == "posvelaccel" else None)
        self.acc = list(acc) if acc is not None else ([0.0, 0.0, 0.0] if sub in ("posvelaccel", "velaccel") else None)

    def advance(self, dt: float) -> None:
        """update_pos_vel_accel: position along velocity and acceleration, velocity along
        acceleration."""
        vel, acc = self.vel, self.acc
        for i in range(3):
            a = acc[i] if acc is not None else 0.0
            if self.pos is not None and vel is not None:
                self.pos[i] += vel[i] * dt + 0.5 * a * dt * dt
            if vel is not None:
                vel[i] += a * dt


MODES: tuple[Mode, ...] = (
    Mode("STABILIZE", 0, Behaviour.HOLD),
    Mode("ALT_HOLD", 2, Behaviour.HOLD),
    Mode("GUIDED", 4, Behaviour.EXTERNAL),
    Mode("LOITER", 5, Behaviour.HOLD),
    Mode("RTL", 6, Behaviour.RTL),
    Mode("LAND", 9, Behaviour.LAND),
    Mode("POSHOLD", 16, Behaviour.HOLD),
    Mode("BRAKE", 17, Behaviour.HOLD),
)

PARAMS: tuple[ParamSpec, ...] = (
    real("GUID_TIMEOUT", 3.0, 0.1, 5.0, "GUIDED velocity/acceleration target timeout [s]"),
    integer("FS_GCS_ENABLE", 0, 0, 7, "GCS failsafe: 0 disabled, 1 RTL, 5 Land"),
    real("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "GCS failsafe timeout [s]"),
    integer("MAV_GCS_SYSID", 255, 1, 255, "system id of the GCS whose heartbeats count for the GCS failsafe"),
    real("DISARM_DELAY", 10.0, 0.0, 127.0, "disarm this long after landing / arming without takeoff [s]"),
    real("WPNAV_SPEED", 1000.0, 10.0, 2000.0, "horizontal speed [cm/s]"),
    real("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0, "climb rate [cm/s]"),
    real("WPNAV_SPEED_DN", 150.0, 10.0, 500.0, "descent rate [cm/s]"),
    real("WPNAV_ACCEL", 250.0, 50.0, 500.0, "horizontal acceleration [cm/s^2]"),
    real("WPNAV_ACCEL_Z", 100.0, 50.0, 500.0, "vertical acceleration [cm/s^2]"),
    real("ANGLE_MAX", 3000.0, 1000.0, 8000.0, "maximum lean angle [cdeg]"),
    real("PSC_ANGLE_MAX", 0.0, 0.0, 45.0, "lean angle limit of the position controller [deg] (0: ANGLE_MAX)"),
    real("PSC_POSXY_P", 1.0, 0.5, 2.0, "horizontal position P gain [1/s]"),
    real("PSC_VELXY_P", 2.0, 0.1, 6.0, "horizontal velocity P gain [1/s]"),
    real("PSC_VELXY_I", 1.0, 0.02, 1.0, "horizontal velocity I gain [1/s^2]"),
    real("PSC_POSZ_P", 1.0, 1.0, 3.0, "vertical position P gain [1/s]"),
    real("PSC_VELZ_P", 5.0, 1.0, 8.0, "vertical velocity P gain [1/s]"),
    real("PSC_JERK_XY", 5.0, 1.0, 20.0, "horizontal jerk of the command model [m/s^3]"),
    real("PSC_JERK_Z", 5.0, 5.0, 50.0, "vertical jerk of the command model [m/s^3]"),
    # answered (the companion's guard reads them); the mock's attitude is not rate-limited
    real("ATC_ACCEL_R_MAX", 110000.0, 0.0, 180000.0, "roll acceleration limit [cdeg/s^2]"),
    real("ATC_ACCEL_P_MAX", 110000.0, 0.0, 180000.0, "pitch acceleration limit [cdeg/s^2]"),
    real("LAND_SPEED", 50.0, 30.0, 200.0, "final landing descent rate [cm/s]"),
    real("RTL_ALT", 1500.0, 200.0, 300000.0, "return altitude [cm]"),
    real("BATT_CAPACITY", 5000.0, 0.0, 1e6, "battery capacity [mAh]"),
    real("BATT_LOW_MAH", 0.0, 0.0, 1e6, "low battery failsafe remaining capacity [mAh] (0 off)"),
    real("BATT_CRT_MAH", 0.0, 0.0, 1e6, "critical battery failsafe remaining capacity [mAh] (0 off)"),
    integer("BATT_FS_LOW_ACT", 0, 0, 5, "low battery action: 0 none, 1 Land, 2 RTL"),
    integer("BATT_FS_CRT_ACT", 0, 0, 5, "critical battery action: 0 none, 1 Land, 2 RTL"),
    integer("FENCE_ENABLE", 0, 0, 1, "geofence enabled"),
    integer("FENCE_TYPE", 7, 0, 15, "fence types bitmask: 1 max altitude, 2 circle"),
    integer("FENCE_ACTION", 1, 0, 5, "fence action: 0 report, 1 RTL or Land, 2 Land, 4 Brake"),
    real("FENCE_RADIUS", 300.0, 30.0, 10000.0, "circular fence radius [m]"),
    real("FENCE_ALT_MAX", 100.0, 10.0, 1000.0, "fence maximum altitude [m]"),
    integer("SYSID_THISMAV", 1, 1, 255, "MAVLink system id (read-only in the mock)"),
    # EKF3 drag fusion (AP_NavEKF3_Measurements.cpp SampleDragData: on when a BCOEF > 1 or
    # MCOEF > 0.001): without it the wind states are inhibited and WIND reports 0
    real("EK3_DRAG_BCOEF_X", 0.0, 0.0, 1000.0, "ballistic coefficient X for drag fusion [kg/m^2] (0 off)"),
    real("EK3_DRAG_BCOEF_Y", 0.0, 0.0, 1000.0, "ballistic coefficient Y for drag fusion [kg/m^2] (0 off)"),
    real("EK3_DRAG_MCOEF", 0.0, 0.0, 1.0, "momentum (rotor) drag coefficient for drag fusion [1/s] (0 off)"),
)

#: REQUEST_DATA_STREAM groups -> messages the mock can produce
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (1, 24),  # SYS_STATUS, GPS_RAW_INT
    mavlink.MAV_DATA_STREAM_POSITION: (33, 32),  # GLOBAL_POSITION_INT, LOCAL_POSITION_NED
    mavlink.MAV_DATA_STREAM_EXTRA1: (30,),  # ATTITUDE
    mavlink.MAV_DATA_STREAM_EXTRA2: (74,),  # VFR_HUD
    # SYSTEM_TIME, BATTERY_STATUS, EKF_STATUS_REPORT, WIND (GCS_MAVLink_Parameters.cpp STREAM_EXTRA3_msgs)
    mavlink.MAV_DATA_STREAM_EXTRA3: (2, 147, 193, 168),
}


#: docs/deploy.md section 4, ArduPilot (Copter): the companion sends as system 1; the wind
#: estimate (EKF3 drag fusion) for this airframe: the mock's rotor drag 0.3 1/s and
#: BCOEF = m / S_FP = 2.04 kg / 0.0151 m^2 (sitl_mock/vehicle.py)
DEPLOY_PARAMS: dict[str, float] = {
    "GUID_TIMEOUT": 0.1, "PSC_JERK_XY": 10.0, "WPNAV_ACCEL": 350.0, "WPNAV_ACCEL_Z": 250.0,
    "PSC_ANGLE_MAX": 25.0, "MAV_GCS_SYSID": 1, "FS_GCS_ENABLE": 5,
    "EK3_DRAG_BCOEF_X": 135.0, "EK3_DRAG_BCOEF_Y": 135.0, "EK3_DRAG_MCOEF": 0.3}


def lean_angle_max_deg(p: Any) -> float:
    """``AC_PosControl::get_lean_angle_max_cd``: PSC_ANGLE_MAX, or ANGLE_MAX when it is 0."""
    return p["PSC_ANGLE_MAX"] if p["PSC_ANGLE_MAX"] > 0 else p["ANGLE_MAX"] / 100.0


class ArduCopter(Personality):
    """ArduCopter 4.7."""

    name = "ardupilot"
    autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    modes = MODES
    initial_mode = "STABILIZE"
    land_mode = "LAND"
    land_keeps_position_controller = True  # ModeLand::init
    rtl_mode = "RTL"
    params = PARAMS
    deploy_params: ClassVar[Mapping[str, float]] = DEPLOY_PARAMS
    default_rates_hz: ClassVar[Mapping[int, float]] = {0: 1.0}  # HEARTBEAT only
    stream_groups = STREAM_GROUPS
    flight_sw_version = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0-dev
    ready_text = "EKF3 IMU0 is using GPS"
    no_estimate_text = "Need Position Estimate"
    battery_prearm_text = "Battery below minimum arming level"

    def __init__(self, ap: Any) -> None:
        super().__init__(ap)
        self._guided_takeoff = False
        self._timesync_next = 0.0
        self._target = GuidedTarget()
        self._prearm_next = 1.0  # AP_Arming::update at 1 Hz
        self._prearm_shown = 0.0
        self._prearm_ok = False
        self._prearm_soon = False
        ap.params._values["SYSID_THISMAV"] = float(ap.config.sysid)

    # ------------------------------------------------------------------ modes
    def decode_do_set_mode(self, base: int, main: int, sub: int) -> tuple[Mode | None, Result]:
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None, (FAILED, None)
        return self.mode_of_custom(main), (FAILED, f"No such mode {main}")

    def unknown_mode_text(self, custom_mode: int) -> None:
        self.ap.statustext(4, f"No such mode {custom_mode}")

    def heartbeat_base_mode(self) -> int:
        # observed on ArduCopter: 81 disarmed, 89 disarmed in GUIDED/LAND or in its first 3 s, 217 armed
        ap = self.ap
        if ap.armed:
            return 217
        if ap.mode.name in ("GUIDED", "LAND") or ap.sim_time_s < min(_INIT_S, ap.config.ready_after_s):
            return 89
        return 81

    def booting(self) -> bool:
        return self.ap.sim_time_s < min(1.5, self.ap.config.ready_after_s)

    def armed_status(self) -> int:
        # STANDBY until it has left the ground, ACTIVE from then until the disarm (its land
        # detector and the disarm come together; reference trace)
        ap = self.ap
        return mavlink.MAV_STATE_ACTIVE if (ap.flight.flew_since_arm or not ap.vehicle.on_ground) \
            else mavlink.MAV_STATE_STANDBY

    def on_mode_set(self, mode: Mode) -> None:
        self._target = GuidedTarget()
        if mode.behaviour is not Behaviour.EXTERNAL:
            self._guided_takeoff = False
        else:
            self.ap.flight.setpoint = None  # a GUIDED entry starts from position hold

    # ------------------------------------------------------------------ commands
    def arm_refused(self, failure: str) -> Result:
        return FAILED, f"PreArm: {failure}"

    def disarm_refused(self) -> Result:
        return FAILED, "Disarm: vehicle in flight"

    def armed_text(self) -> str:
        return "Arming motors"

    def disarmed_text(self, why: str) -> str:
        return "Disarming motors"

    def on_disarmed(self) -> None:
        self._guided_takeoff = False

    def takeoff(self, params: list[float]) -> Result:
        ap = self.ap
        v = ap.vehicle
        if ap.mode.name != "GUIDED" or not v.armed or not v.on_ground:
            return FAILED, None
        alt = params[6] if math.isfinite(params[6]) else 0.0
        if alt <= 0:
            return FAILED, None
        ap.flight.start_takeoff(alt)
        self._guided_takeoff = True
        ap.flight.setpoint = None
        return ACCEPTED, None

    def change_speed(self, speed_m_s: float) -> tuple[str, float]:
        return "WPNAV_SPEED", speed_m_s * 100.0

    def unknown_message_results(self, msg_id: int) -> tuple[Result, int]:
        return (DENIED, f"No ap_message for mavlink id ({msg_id})"), DENIED

    # ------------------------------------------------------------------ setpoints
    def accept_setpoint(self, ls: LinkState, sp: Setpoint, type_mask: int) -> None:
        """GCS_MAVLink_Copter.cpp handle_message_set_position_target_local_ned: position and
        velocity (and acceleration) -> set_destination_posvelaccel; velocity (and
        acceleration) -> set_velaccel; acceleration -> set_accel; position -> set_destination;
        anything else (position with acceleration, no velocity) -> init(): hold here."""
        ap = self.ap
        if ap.mode.name != "GUIDED":
            return  # ArduCopter ignores setpoints outside GUIDED
        self._guided_takeoff = False  # a target during the GUIDED takeoff takes over from it
        if sp.pos_m is not None and sp.vel_m_s is None and sp.acc_m_s2 is not None:
            ap.flight.setpoint = None
            self._target = GuidedTarget()
            ap.flight.hold_pos = ap.position_ned_m
            ap.flight.restart_controller()
        else:
            sub = ("pos" if sp.vel_m_s is None else "posvelaccel") if sp.pos_m is not None \
                else ("velaccel" if sp.vel_m_s is not None else "accel")
            if sub != self._target.sub:
                ap.flight.restart_controller()  # pva_control_start(): init_NE/U_controller
            ap.flight.setpoint = sp
            self._target = GuidedTarget(sub, sp.pos_m, sp.vel_m_s, sp.acc_m_s2, sp.t_s)
        ap.send(ls, ap.telemetry.position_target(type_mask))

    def external_target(self, tgt: Target) -> None:
        """mode_guided.cpp *_control_run: the target moves along its velocity and
        acceleration (AC_PosControl::input_pos_vel_accel_NE_m updates the caller's target
        with update_pos_vel_accel) until GUID_TIMEOUT passes without a new one; then the
        velocity and acceleration targets are zeroed and the vehicle brakes to the last
        extrapolated point. A position-only target holds indefinitely."""
        ap = self.ap
        flight = ap.flight
        gt = self._target
        if self._guided_takeoff:
            tgt.pos_m = flight.takeoff_point()
            return
        sp = flight.setpoint
        if sp is None or gt.sub == "":
            flight.hold_target(tgt)
            return
        timeout = max(ap.params["GUID_TIMEOUT"], 0.1)  # ModeGuided::get_timeout_ms
        if gt.sub != "pos" and not gt.timed_out and ap.sim_time_s - gt.t_s > timeout:
            gt.timed_out = True
            gt.vel, gt.acc = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        tgt.pos_m = tuple(gt.pos) if gt.pos is not None else None  # type: ignore[assignment]
        tgt.vel_m_s = tuple(gt.vel) if gt.vel is not None else None  # type: ignore[assignment]
        tgt.acc_m_s2 = tuple(gt.acc) if gt.acc is not None else None  # type: ignore[assignment]
        tgt.yaw_rad = sp.yaw_rad
        tgt.yaw_rate_rad_s = None if gt.timed_out else sp.yaw_rate_rad_s
        gt.advance(ap.config.physics_dt_s)

    def taking_off(self) -> bool:
        return self._guided_takeoff

    # ------------------------------------------------------------------ failsafes, limits
    def supervise(self, t: float) -> None:
        self._gcs_check(t)
        if self.ap.armed:
            self._check_fence()

    def is_gcs_heartbeat(self, msg: Any) -> bool:
        """GCS_Common.cpp handle_heartbeat: only heartbeats from system MAV_GCS_SYSID count
        (sysid_mygcs_seen), whatever their component."""
        return msg.get_srcSystem() == int(self.ap.params["MAV_GCS_SYSID"])

    def _gcs_check(self, t: float) -> None:
        """events.cpp failsafe_gcs_check / failsafe_gcs_on_event: runs armed or not once the
        GCS was seen; disarmed: only the flag (pre-arm "GCS failsafe on"); landed: disarm;
        in the air: FS_GCS_ENABLE's action."""
        ap = self.ap
        act = int(ap.params["FS_GCS_ENABLE"])
        if act == 0 or ap.last_gcs_hb is None or ap.gcs_failsafe:
            return
        if t - ap.last_gcs_hb <= ap.params["FS_GCS_TIMEOUT"]:
            return
        ap.gcs_failsafe = True
        if not ap.armed:
            ap.statustext(4, "GCS Failsafe")
        elif ap.vehicle.on_ground:
            ap.statustext(4, "GCS Failsafe - Disarming")
            ap.disarm("GCS failsafe")
        else:
            ap.statustext(4, "GCS Failsafe")
            self.failsafe_to({4: "LAND", 5: "LAND", 7: "BRAKE"}.get(act, "RTL"))

    def gcs_regained(self) -> None:
        self.ap.statustext(4, "GCS Failsafe Cleared")

    def extra_prearm_failures(self) -> list[str]:
        return ["GCS failsafe on"] if self.ap.gcs_failsafe else []  # AP_Arming_Copter.cpp

    def check_battery(self) -> None:
        ap = self.ap
        p = ap.params
        bat = ap.vehicle.battery
        remaining_mah = p["BATT_CAPACITY"] * bat.fraction
        low, crt = p["BATT_LOW_MAH"], p["BATT_CRT_MAH"]
        level = 2 if crt > 0 and remaining_mah <= crt else 1 if low > 0 and remaining_mah <= low else 0
        if level <= ap.battery_level:
            return
        ap.battery_level = level
        ap.statustext(2, f"Battery 1 is {'critical' if level == 2 else 'low'} {bat.voltage_v:.2f}V "
                         f"used {bat.consumed_mah:.0f} mAh")
        act = int(p["BATT_FS_CRT_ACT" if level == 2 else "BATT_FS_LOW_ACT"])
        if ap.vehicle.on_ground or not ap.armed or act == 0:
            return
        self.failsafe_to("LAND" if act == 1 else "RTL")

    def fence_enabled(self) -> bool:
        return bool(self.ap.params["FENCE_ENABLE"])

    def _check_fence(self) -> None:
        ap = self.ap
        p = ap.params
        if not p["FENCE_ENABLE"]:
            return
        dist, alt = self.distance_alt_m()
        ftype = int(p["FENCE_TYPE"])
        rad, amax = p["FENCE_RADIUS"], p["FENCE_ALT_MAX"]
        out = bool((ftype & 2 and dist > rad) or (ftype & 1 and alt > amax))
        inside = not ((ftype & 2 and dist > rad - 2.0) or (ftype & 1 and alt > amax - 1.0))
        if self.fence_breach(out, inside, "Fence Breached"):
            target = {1: "RTL", 2: "LAND", 3: "RTL", 4: "BRAKE", 5: "LAND"}.get(int(p["FENCE_ACTION"]))
            if target:
                self.failsafe_to(target)

    def speed_limits(self, tgt: Target) -> None:
        p = self.ap.params
        tgt.speed_xy_m_s = p["WPNAV_SPEED"] / 100.0
        tgt.climb_m_s = p["WPNAV_SPEED_UP"] / 100.0
        tgt.descent_m_s = p["WPNAV_SPEED_DN"] / 100.0
        tgt.accel_xy_m_s2 = p["WPNAV_ACCEL"] / 100.0
        tgt.accel_z_m_s2 = p["WPNAV_ACCEL_Z"] / 100.0
        tgt.gains = self.gains()

    def make_gains(self) -> Gains:
        p = self.ap.params
        return Gains(
            pos_xy_p=p["PSC_POSXY_P"], vel_xy_p=p["PSC_VELXY_P"], vel_xy_i=p["PSC_VELXY_I"],
            pos_z_p=p["PSC_POSZ_P"], vel_z_p=p["PSC_VELZ_P"], jerk_xy_m_s3=p["PSC_JERK_XY"],
            jerk_z_m_s3=p["PSC_JERK_Z"], tilt_max_rad=math.radians(lean_angle_max_deg(p)))

    def land_speed(self) -> float:
        above = -self.ap.vehicle.pos_m[2] > 10.0
        return (self.ap.params["WPNAV_SPEED_DN"] if above else self.ap.params["LAND_SPEED"]) / 100.0

    def rtl_altitude_m(self) -> float:
        return self.ap.params["RTL_ALT"] / 100.0

    def disarm_delays(self) -> tuple[float, float]:
        return 2.0, self.ap.params["DISARM_DELAY"]

    def after_physics(self, t: float) -> None:
        ap = self.ap
        top = ap.flight.takeoff_point()
        if self._guided_takeoff and abs(ap.vehicle.pos_m[2] - top[2]) < 0.2:
            self._guided_takeoff = False
            ap.flight.hold_pos = top

    def periodic(self, t: float) -> None:
        if t >= self._timesync_next and self.ap.link_states:
            self._timesync_next = t + 10.0
            self.ap.broadcast(mavlink.MAVLink_timesync_message(tc1=0, ts1=int(t * 1e9)))
        if t >= self._prearm_next:
            self._prearm_next = t + 1.0
            self._report_prearm(t)

    def _report_prearm(self, t: float) -> None:
        """AP_Arming::update (1 Hz): disarmed, the failing pre-arm checks are sent as
        "PreArm: ..." every PREARM_DISPLAY_PERIOD (30 s), or 4 s after the checks went from
        passing to failing (AP_Arming_Copter::pre_arm_checks passes while armed)."""
        ap = self.ap
        fails = [] if ap.armed else ap.prearm_failures()
        if fails and self._prearm_ok:
            self._prearm_soon = True
        self._prearm_ok = not fails
        if (self._prearm_soon and t - self._prearm_shown > 4.0) or t - self._prearm_shown > 30.0:
            self._prearm_soon = False
            self._prearm_shown = t
            for text in fails:
                ap.statustext(2, f"PreArm: {text}")

    def extra_messages(self) -> dict[int, Any]:
        return {mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: self.ekf_status_report,
                mavlink.MAVLINK_MSG_ID_WIND: lambda: ardupilot_wind(self.ap)}

    def ekf_status_report(self) -> Any:
        """EKF_STATUS_REPORT (ArduPilot's EXTRA3 stream group); variances as in the reference
        trace before / after the position estimate."""
        flags = self.ap.telemetry.estimator_flags()
        good = flags & mavlink.ESTIMATOR_POS_HORIZ_ABS
        return mavlink.MAVLink_ekf_status_report_message(
            flags=flags, velocity_variance=0.001 if good else 0.0, pos_horiz_variance=6e-5 if good else 0.0016,
            pos_vert_variance=9e-5 if good else 0.001, compass_variance=0.03 if good else 0.044,
            terrain_alt_variance=0.0, airspeed_variance=0.0)

    def on_ready(self) -> None:
        self.ap.broadcast(self.ap.telemetry.origin())


PERSONALITY = ArduCopter
