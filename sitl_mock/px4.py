"""The PX4 personality: mode encoding, parameters, streams, OFFBOARD rules and failsafes.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (main modes
1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO, 6 OFFBOARD, 7 STABILIZED; AUTO sub-modes 2 TAKEOFF,
3 LOITER, 5 RTL, 6 LAND). Parameters follow PX4's parameter reference; integers go
byte-wise in PARAM_VALUE. PX4 streams its telemetry on every link unasked.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.air import px4_wind_cov
from sitl_mock.modes import Behaviour, Mode, px4_custom_mode
from sitl_mock.parameters import ParamSpec, integer, real
from sitl_mock.personality import ACCEPTED, DENIED, TEMP_REJECTED, UNSUPPORTED, Personality, Result
from sitl_mock.poscontrol import Gains

if TYPE_CHECKING:
    from sitl_mock.links import LinkState
    from sitl_mock.setpoints import Setpoint
    from sitl_mock.vehicle import Target

log = logging.getLogger("sitl_mock.autopilot")

MODES: tuple[Mode, ...] = (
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

#: COM_OBL_RC_ACT / NAV_DLL_ACT / GF_ACTION style action codes -> mode names.
LOSS_ACTIONS: dict[int, str] = {
    0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER",
}

PARAMS: tuple[ParamSpec, ...] = (
    real("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard setpoint loss timeout [s]"),
    integer("COM_OBL_RC_ACT", 0, 0, 7, "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    real("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "data link loss timeout [s]"),
    integer("NAV_DLL_ACT", 0, 0, 6, "data link loss action: 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm"),
    real("COM_DISARM_LAND", 2.0, -1.0, 20.0, "disarm this long after landing [s] (< 0 off)"),
    real("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "disarm this long after arming without takeoff [s] (< 0 off)"),
    real("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "takeoff altitude above home [m]"),
    real("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "maximum horizontal speed [m/s]"),
    real("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "maximum climb rate [m/s]"),
    real("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "maximum descent rate [m/s]"),
    real("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "maximum horizontal acceleration [m/s^2]"),
    real("MPC_ACC_UP_MAX", 4.0, 1.0, 15.0, "maximum upward acceleration [m/s^2]"),
    # answered (the companion's guard reads them; mc_pos_control_params.c); the mock's
    # position controller brakes at MPC_ACC_HOR_MAX in every mode
    real("MPC_ACC_HOR", 3.0, 2.0, 15.0, "acceleration in auto modes [m/s^2]"),
    real("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "maximum downward acceleration [m/s^2]"),
    real("MPC_JERK_AUTO", 4.0, 1.0, 80.0, "jerk of the smoothed setpoint in auto modes [m/s^3]"),
    real("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "maximum tilt in the air [deg]"),
    real("MPC_XY_P", 0.95, 0.0, 2.0, "horizontal position P gain [1/s]"),
    real("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "horizontal velocity P gain [1/s]"),
    real("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "horizontal velocity I gain [1/s^2]"),
    real("MPC_Z_P", 1.0, 0.1, 1.5, "vertical position P gain [1/s]"),
    real("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "vertical velocity P gain [1/s]"),
    real("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "vertical velocity I gain [1/s^2]"),
    real("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "takeoff climb rate [m/s]"),
    real("MPC_LAND_SPEED", 0.7, 0.6, 4.0, "landing descent rate [m/s]"),
    real("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "return altitude above home [m]"),
    real("BAT_LOW_THR", 0.15, 0.12, 0.5, "low battery level (fraction)"),
    real("BAT_CRIT_THR", 0.07, 0.05, 0.25, "critical battery level (fraction)"),
    real("BAT_EMERGEN_THR", 0.05, 0.03, 0.1, "emergency battery level (fraction)"),
    integer("COM_LOW_BAT_ACT", 0, 0, 3, "battery failsafe: 0 warning, 1 Return at critical, 2 Land at critical, 3 Return at critical / Land at emergency"),
    integer("GF_ACTION", 2, 0, 5, "geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land"),
    real("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "maximum horizontal distance from home [m] (0 off)"),
    real("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "maximum altitude above home [m] (0 off)"),
    # EKF2 multirotor drag fusion (ekf2_params.c): the wind states, and so the `wind` topic
    # that WIND_COV streams, exist only with it (EKF2::PublishWindEstimate, get_wind_status)
    integer("EKF2_DRAG_CTRL", 0, 0, 1, "multirotor drag fusion: 0 off, 1 on (the wind estimate)"),
    real("EKF2_BCOEF_X", 100.0, 1.0, 1000.0, "ballistic coefficient X [kg/m^2] (answered, unused)"),
    real("EKF2_BCOEF_Y", 25.5, 1.0, 1000.0, "ballistic coefficient Y [kg/m^2] (answered, unused)"),
    real("EKF2_MCOEF", 0.15, 0.0, 1.0, "propeller momentum drag coefficient [1/s] (answered, unused)"),
)

#: PX4 streams these at once on every link (Hz).
DEFAULT_RATES_HZ: dict[int, float] = {
    0: 1.0,  # HEARTBEAT
    1: 2.0,  # SYS_STATUS
    2: 1.0,  # SYSTEM_TIME
    24: 2.0,  # GPS_RAW_INT
    30: 10.0,  # ATTITUDE
    31: 10.0,  # ATTITUDE_QUATERNION
    32: 10.0,  # LOCAL_POSITION_NED
    33: 10.0,  # GLOBAL_POSITION_INT
    74: 4.0,  # VFR_HUD
    85: 4.0,  # POSITION_TARGET_LOCAL_NED (only while OFFBOARD)
    147: 1.0,  # BATTERY_STATUS
    242: 0.5,  # HOME_POSITION
    245: 2.0,  # EXTENDED_SYS_STATE
    230: 0.5,  # ESTIMATOR_STATUS (mavlink_main.cpp configure_stream_local("ESTIMATOR_STATUS", 0.5f))
    231: 0.5,  # WIND_COV (configure_stream_local("WIND_COV", 0.5f)); sent only while the wind is estimated
}


class PX4(Personality):
    """PX4 v1.15 multicopter."""

    name = "px4"
    autopilot = mavlink.MAV_AUTOPILOT_PX4
    modes = MODES
    initial_mode = "AUTO.LOITER"
    land_mode = "AUTO.LAND"
    rtl_mode = "AUTO.RTL"
    params = PARAMS
    params_bytewise = True
    # docs/deploy.md section 4, PX4
    deploy_params: ClassVar[Mapping[str, float]] = {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5,
                                                    "EKF2_DRAG_CTRL": 1}  # the wind estimate
    default_rates_hz = DEFAULT_RATES_HZ
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 official
    ready_text = "home set"
    no_estimate_text = "no valid position estimate"
    battery_prearm_text = "low battery"

    # ------------------------------------------------------------------ modes
    def mode_of_custom(self, custom_mode: int) -> Mode | None:
        m = super().mode_of_custom(custom_mode)
        if m is None and (custom_mode >> 16) & 0xFF == 4 and (custom_mode >> 24) == 0:
            return self.mode("AUTO.LOITER")  # AUTO without a sub-mode: PX4 loiters
        return m

    def decode_do_set_mode(self, base: int, main: int, sub: int) -> tuple[Mode | None, Result]:
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None, (UNSUPPORTED, None)
        m = self.mode_of_custom((main & 0xFF) << 16 | (sub & 0xFF) << 24)
        return m, (DENIED, f"Unsupported mode main {main} sub {sub}")

    def offboard_stream_ok(self) -> bool:
        """OFFBOARD entry rule (commander offboardCheck.cpp): the last offboard setpoint is
        newer than COM_OF_LOSS_T."""
        sp = self.ap.flight.setpoint
        return sp is not None and self.ap.sim_time_s < sp.t_s + self.ap.params["COM_OF_LOSS_T"]

    def request_mode(self, mode: Mode) -> Result:
        ap = self.ap
        if mode.name == "OFFBOARD" and not self.offboard_stream_ok():
            sp = ap.flight.setpoint
            log.info("OFFBOARD refused: last setpoint %s", f"{ap.sim_time_s - sp.t_s:.3f} s old" if sp else "never")
            return TEMP_REJECTED, "Switching to Offboard is currently not possible: no offboard signal"
        if mode.behaviour is Behaviour.TAKEOFF:
            if not ap.armed:
                return TEMP_REJECTED, "Takeoff denied: disarmed"
            self._start_takeoff(float("nan"))
            return ACCEPTED, None
        ap.set_mode(mode)
        return ACCEPTED, None

    def heartbeat_base_mode(self) -> int:
        # flags as PX4's get_mavlink_navigation_mode sets them for a multicopter
        auto = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        manual = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        name = self.ap.mode.name
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if name.startswith("AUTO.") or name == "OFFBOARD":
            return base | auto
        if name == "POSCTL":
            return base | manual | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        return base | manual

    # ------------------------------------------------------------------ commands
    def arm_refused(self, failure: str) -> Result:
        return TEMP_REJECTED, f"Arming denied: {failure}"

    def disarm_refused(self) -> Result:
        return DENIED, "Disarming denied: not landed"

    def armed_text(self) -> str:
        return "Armed by external command"

    def disarmed_text(self, why: str) -> str:
        return f"Disarmed: {why}"

    def takeoff(self, params: list[float]) -> Result:
        if not self.ap.armed:
            return TEMP_REJECTED, "Takeoff denied: disarmed"
        self._start_takeoff(params[6])
        return ACCEPTED, None

    def _start_takeoff(self, amsl_alt: float) -> None:
        ap = self.ap
        rel = amsl_alt - ap.config.home[2] if math.isfinite(amsl_alt) else ap.params["MIS_TAKEOFF_ALT"]
        ap.flight.start_takeoff(max(rel, 1.0))
        mode = self.mode("AUTO.TAKEOFF")
        if ap.mode != mode:
            ap.set_mode(mode)

    def change_speed(self, speed_m_s: float) -> tuple[str, float]:
        return "MPC_XY_VEL_MAX", speed_m_s

    def takeoff_speed_m_s(self) -> float | None:
        return self.ap.params["MPC_TKO_SPEED"]

    # ------------------------------------------------------------------ setpoints
    def accept_setpoint(self, ls: LinkState, sp: Setpoint, type_mask: int) -> None:
        self.ap.flight.setpoint = sp  # mavlink_receiver: offboard_control_mode + trajectory_setpoint

    def external_target(self, tgt: Target) -> None:
        flight = self.ap.flight
        if flight.setpoint is None:
            flight.hold_target(tgt)
        else:
            flight.setpoint_target(tgt, flight.setpoint)

    def extra_messages(self) -> dict[int, Any]:
        return {mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self.estimator_status,
                mavlink.MAVLINK_MSG_ID_WIND_COV: lambda: px4_wind_cov(self.ap)}

    def estimator_status(self) -> Any:
        flags = self.ap.telemetry.estimator_flags()
        good = flags & mavlink.ESTIMATOR_POS_HORIZ_ABS
        return mavlink.MAVLink_estimator_status_message(
            time_usec=int(self.ap.sim_time_s * 1e6), flags=flags, vel_ratio=0.05, pos_horiz_ratio=0.05 if good else 0.0,
            pos_vert_ratio=0.05, mag_ratio=0.05, hagl_ratio=0.0, tas_ratio=0.0,
            pos_horiz_accuracy=0.5 if good else 999.0, pos_vert_accuracy=0.7)

    def streamable(self, msg_id: int) -> bool:
        return msg_id != 85 or self.ap.mode.name == "OFFBOARD"

    # ------------------------------------------------------------------ failsafes, limits
    def supervise(self, t: float) -> None:
        ap = self.ap
        p = ap.params
        if not ap.armed:
            return
        if ap.mode.name == "OFFBOARD":
            sp = ap.flight.setpoint
            if t - (sp.t_s if sp else -1e9) > p["COM_OF_LOSS_T"]:
                ap.statustext(4, "Failsafe: offboard signal lost")
                self.failsafe(int(p["COM_OBL_RC_ACT"]))
        act = int(p["NAV_DLL_ACT"])
        if self.gcs_lost(t, act, p["COM_DL_LOSS_T"], "Failsafe: data link lost"):
            self.failsafe({1: 5, 2: 3, 3: 4, 5: 6, 6: 7}.get(act, 5))
        self._check_fence()

    def gcs_lost(self, t: float, action: int, timeout_s: float, text: str) -> bool:
        """Data-link loss: armed in the air, a GCS heard once, silent for longer than
        ``timeout_s``, action enabled. True once, when it triggers."""
        ap = self.ap
        if ap.last_gcs_hb is None or ap.vehicle.on_ground:
            return False
        if action and not ap.gcs_failsafe and t - ap.last_gcs_hb > timeout_s:
            ap.gcs_failsafe = True
            ap.statustext(2, text)
            return True
        return False

    def is_gcs_heartbeat(self, msg: Any) -> bool:
        """mavlink_receiver.cpp: heartbeats of MAV_TYPE_GCS set telemetry_status
        .heartbeat_type_gcs, which commander's data-link check watches."""
        return getattr(msg, "type", None) == mavlink.MAV_TYPE_GCS

    def gcs_regained(self) -> None:
        self.ap.statustext(6, "GCS connection regained")

    def failsafe(self, action: int) -> None:
        """Apply a COM_OBL_RC_ACT-style action code (6 terminate, 7 disarm)."""
        if action in (6, 7):
            self.ap.disarm("failsafe")
            return
        self.failsafe_to(LOSS_ACTIONS.get(action, "AUTO.LOITER"))

    def check_battery(self) -> None:
        ap = self.ap
        p = ap.params
        frac = ap.vehicle.battery.fraction
        level = 3 if frac <= p["BAT_EMERGEN_THR"] else 2 if frac <= p["BAT_CRIT_THR"] \
            else 1 if frac <= p["BAT_LOW_THR"] else 0
        if level <= ap.battery_level:
            return
        ap.battery_level = level
        names = {1: "Low battery level", 2: "Critical battery level", 3: "Emergency battery level"}
        ap.statustext(4 if level == 1 else 2, names[level])
        act = int(p["COM_LOW_BAT_ACT"])
        if ap.vehicle.on_ground or not ap.armed:
            return
        if level >= 2 and act in (1, 3) and not (act == 3 and level == 3):
            self.failsafe_to("AUTO.RTL")
        elif (level >= 2 and act == 2) or (level == 3 and act == 3):
            self.failsafe_to("AUTO.LAND")

    def fence_enabled(self) -> bool:
        return self.ap.params["GF_MAX_HOR_DIST"] > 0 or self.ap.params["GF_MAX_VER_DIST"] > 0

    def _check_fence(self) -> None:
        ap = self.ap
        dist, alt = self.distance_alt_m()
        hor, ver = ap.params["GF_MAX_HOR_DIST"], ap.params["GF_MAX_VER_DIST"]
        out = (hor > 0 and dist > hor) or (ver > 0 and alt > ver)
        inside = (hor <= 0 or dist < hor - 1.0) and (ver <= 0 or alt < ver - 1.0)
        if self.fence_breach(out, inside, "Geofence violated"):
            act = int(ap.params["GF_ACTION"])
            target = {2: "AUTO.LOITER", 3: "AUTO.RTL", 5: "AUTO.LAND"}.get(act)
            if act == 4:
                ap.disarm("geofence termination")
            elif target:
                self.failsafe_to(target)

    def speed_limits(self, tgt: Target) -> None:
        p = self.ap.params
        tgt.speed_xy_m_s = p["MPC_XY_VEL_MAX"]
        tgt.climb_m_s = p["MPC_Z_VEL_MAX_UP"]
        tgt.descent_m_s = p["MPC_Z_VEL_MAX_DN"]
        tgt.accel_xy_m_s2 = p["MPC_ACC_HOR_MAX"]
        tgt.accel_z_m_s2 = p["MPC_ACC_UP_MAX"]
        tgt.gains = self.gains()

    def make_gains(self) -> Gains:
        p = self.ap.params
        # OFFBOARD: the trajectory setpoint goes straight to PositionControl; the other modes'
        # flight tasks smooth it first (jerk MPC_JERK_AUTO)
        return Gains(
            pos_xy_p=p["MPC_XY_P"], vel_xy_p=p["MPC_XY_VEL_P_ACC"], vel_xy_i=p["MPC_XY_VEL_I_ACC"],
            pos_z_p=p["MPC_Z_P"], vel_z_p=p["MPC_Z_VEL_P_ACC"], vel_z_i=p["MPC_Z_VEL_I_ACC"],
            jerk_xy_m_s3=p["MPC_JERK_AUTO"], jerk_z_m_s3=p["MPC_JERK_AUTO"],
            tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]), pos_sqrt=False,
            shaped=self.ap.mode.name != "OFFBOARD", limit_total_vel=True, antiwindup="px4")

    def land_speed(self) -> float:
        return self.ap.params["MPC_LAND_SPEED"]

    def rtl_altitude_m(self) -> float:
        return self.ap.params["RTL_RETURN_ALT"]

    def disarm_delays(self) -> tuple[float, float]:
        return self.ap.params["COM_DISARM_LAND"], self.ap.params["COM_DISARM_PRFLT"]

    def after_physics(self, t: float) -> None:
        ap = self.ap
        top = ap.flight.takeoff_point()
        if ap.mode.behaviour is Behaviour.TAKEOFF and abs(ap.vehicle.pos_m[2] - top[2]) < 0.2:
            ap.set_mode(self.mode("AUTO.LOITER"))
            ap.flight.hold_pos = top


PERSONALITY = PX4
