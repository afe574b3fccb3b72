"""Telemetry of the mock: the MAVLink messages it sends, built from its state.

:class:`Telemetry` only reads the state (vehicle, mode, parameters, faults) and builds
pymavlink message objects; what differs between autopilots (HEARTBEAT flags and status,
version, which streams are sent when) is asked of the personality.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.modes import HEALTH_NAMES

if TYPE_CHECKING:
    from sitl_mock.autopilot import MockAutopilot

EARTH_RADIUS_M = 6378137.0

# SYS_STATUS sensor bits
S_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
S_ACCEL = mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
S_MAG = mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
S_BARO = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
S_GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
S_RC = mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
S_AHRS = mavlink.MAV_SYS_STATUS_AHRS
S_MOTORS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
S_FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
S_BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
S_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
HEALTH_BITS: dict[str, int] = {
    "gyro": S_GYRO, "accel": S_ACCEL, "mag": S_MAG, "baro": S_BARO, "gps": S_GPS,
    "rc": S_RC, "battery": S_BATTERY, "prearm": S_PREARM, "ahrs": S_AHRS,
}
assert set(HEALTH_BITS) == set(HEALTH_NAMES)

# EKF_STATUS_REPORT / ESTIMATOR_STATUS flags (ESTIMATOR_STATUS_FLAGS)
EKF_NO_POSITION = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                   | mavlink.ESTIMATOR_POS_VERT_ABS | mavlink.ESTIMATOR_CONST_POS_MODE)  # 0xa7
EKF_POSITION = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_POS_VERT_ABS
                | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS)  # 0x33f
assert (EKF_NO_POSITION, EKF_POSITION) == (0xA7, 0x33F)


class Telemetry:
    """Message builders of one mock vehicle (``ap``)."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self._builders: dict[int, Callable[[], Any]] = {
            0: self.heartbeat, 1: self.sys_status, 2: self.system_time,
            24: self.gps_raw, 30: self.attitude, 31: self.attitude_q,
            32: self.local_position, 33: self.global_position, 49: self.origin,
            74: self.vfr_hud, 85: lambda: self.position_target(None),
            147: self.battery, 148: self.autopilot_version, 242: self.home,
            245: self.ext_state,
        }
        self._builders.update(ap.personality.extra_messages())

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def build(self, msg_id: int, streaming: bool = False) -> Any:
        """The message ``msg_id`` now (None when there is none to send)."""
        fn = self._builders.get(msg_id)
        if fn is None:
            return None
        ready = self.ap.was_ready
        if streaming:
            if not self.ap.personality.streamable(msg_id):
                return None
            if msg_id in (32, 242, 49) and not ready:
                return None  # no position estimate / home yet
        elif msg_id in (242, 49) and not ready:
            return None
        return fn()

    def heartbeat(self) -> Any:
        ap = self.ap
        base = ap.personality.heartbeat_base_mode()
        if ap.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(
            type=mavlink.MAV_TYPE_QUADROTOR, autopilot=ap.personality.autopilot, base_mode=base,
            custom_mode=ap.mode.custom_mode, system_status=ap.personality.system_status(), mavlink_version=3)

    def sensor_bits(self) -> tuple[int, int, int]:
        present = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_AHRS | S_MOTORS | S_BATTERY | S_PREARM
        if self.ap.personality.fence_enabled():
            present |= S_FENCE
        if "rc" in self.ap.faults.failed_health:
            present |= S_RC
        enabled = present
        health = present
        if not self.ap.was_ready:
            health &= ~(S_GPS | S_AHRS)
        for name in self.ap.faults.failed_health:
            health &= ~HEALTH_BITS[name]
        if self.ap.fence_breached:
            health &= ~S_FENCE
        if self.ap.prearm_failures():
            health &= ~S_PREARM
        return present, enabled, health

    def sys_status(self) -> Any:
        present, enabled, health = self.sensor_bits()
        bat = self.ap.vehicle.battery
        return mavlink.MAVLink_sys_status_message(
            onboard_control_sensors_present=present, onboard_control_sensors_enabled=enabled,
            onboard_control_sensors_health=health, load=150, voltage_battery=round(bat.voltage_v * 1000),
            current_battery=round(bat.current_a * 100), battery_remaining=round(bat.fraction * 100),
            drop_rate_comm=0, errors_comm=0, errors_count1=0, errors_count2=0, errors_count3=0,
            errors_count4=0)

    def system_time(self) -> Any:
        return mavlink.MAVLink_system_time_message(
            time_unix_usec=int((self.ap.wall_start + self.ap.sim_time_s) * 1e6), time_boot_ms=self.ap.time_boot_ms)

    def latlon(self) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.ap.config.home
        n, e, d = self.ap.vehicle.pos_m
        lat = lat0 + math.degrees(n / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - d

    def ned_of(self, lat: float, lon: float) -> tuple[float, float]:
        lat0, lon0, _ = self.ap.config.home
        n = math.radians(lat - lat0) * EARTH_RADIUS_M
        e = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return n, e

    def gps_raw(self) -> Any:
        lat, lon, alt = self.latlon()
        fix = "gps" not in self.ap.faults.failed_health and self.ap.was_ready
        v = self.ap.vehicle.vel_m_s
        cog = (math.degrees(math.atan2(v[1], v[0])) % 360.0) * 100
        return mavlink.MAVLink_gps_raw_int_message(
            time_usec=int(self.ap.sim_time_s * 1e6), fix_type=3 if fix else 1, lat=int(lat * 1e7), lon=int(lon * 1e7),
            alt=int(alt * 1000), eph=80 if fix else 9999, epv=120 if fix else 9999,
            vel=int(math.hypot(v[0], v[1]) * 100), cog=int(cog), satellites_visible=12 if fix else 0)

    def attitude(self) -> Any:
        roll, pitch = self.ap.vehicle.attitude()
        return mavlink.MAVLink_attitude_message(
            time_boot_ms=self.ap.time_boot_ms, roll=roll, pitch=pitch, yaw=self.ap.vehicle.yaw_rad,
            rollspeed=0.0, pitchspeed=0.0, yawspeed=self.ap.vehicle.yaw_rate_rad_s)

    def attitude_q(self) -> Any:
        roll, pitch = self.ap.vehicle.attitude()
        yaw = self.ap.vehicle.yaw_rad
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        return mavlink.MAVLink_attitude_quaternion_message(
            time_boot_ms=self.ap.time_boot_ms, q1=cr * cp * cy + sr * sp * sy, q2=sr * cp * cy - cr * sp * sy,
            q3=cr * sp * cy + sr * cp * sy, q4=cr * cp * sy - sr * sp * cy, rollspeed=0.0, pitchspeed=0.0,
            yawspeed=self.ap.vehicle.yaw_rate_rad_s)

    def local_position(self) -> Any:
        p, v = self.ap.vehicle.pos_m, self.ap.vehicle.vel_m_s
        return mavlink.MAVLink_local_position_ned_message(
            time_boot_ms=self.ap.time_boot_ms, x=p[0], y=p[1], z=p[2], vx=v[0], vy=v[1], vz=v[2])

    def global_position(self) -> Any:
        lat, lon, alt = self.latlon()
        v = self.ap.vehicle.vel_m_s
        hdg = int((math.degrees(self.ap.vehicle.yaw_rad) % 360.0) * 100)
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms=self.ap.time_boot_ms, lat=int(lat * 1e7), lon=int(lon * 1e7), alt=int(alt * 1000),
            relative_alt=int(-self.ap.vehicle.pos_m[2] * 1000), vx=int(v[0] * 100), vy=int(v[1] * 100),
            vz=int(v[2] * 100), hdg=hdg)

    def vfr_hud(self) -> Any:
        v = self.ap.vehicle
        gs = math.hypot(v.vel_m_s[0], v.vel_m_s[1])
        w = self.ap.air.now_ned
        air = math.hypot(v.vel_m_s[0] - w[0], v.vel_m_s[1] - w[1])
        return mavlink.MAVLink_vfr_hud_message(
            airspeed=air, groundspeed=gs, heading=int(math.degrees(v.yaw_rad) % 360.0),
            throttle=50 if (v.armed and not v.on_ground) else 0, alt=self.latlon()[2], climb=-v.vel_m_s[2])

    def position_target(self, type_mask: int | None) -> Any:
        sp = self.ap.flight.setpoint
        pos = sp.pos_m if sp and sp.pos_m else (0.0, 0.0, 0.0)
        vel = sp.vel_m_s if sp and sp.vel_m_s else (0.0, 0.0, 0.0)
        acc = sp.acc_m_s2 if sp and sp.acc_m_s2 else (0.0, 0.0, 0.0)
        if type_mask is None:
            type_mask = 0
            if not (sp and sp.pos_m):
                type_mask |= 0b111
            if not (sp and sp.vel_m_s):
                type_mask |= 0b111000
            if not (sp and sp.acc_m_s2):
                type_mask |= 0b111000000
        return mavlink.MAVLink_position_target_local_ned_message(
            time_boot_ms=self.ap.time_boot_ms, coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
            type_mask=type_mask, x=pos[0], y=pos[1], z=pos[2], vx=vel[0], vy=vel[1], vz=vel[2],
            afx=acc[0], afy=acc[1], afz=acc[2], yaw=(sp.yaw_rad or 0.0) if sp else 0.0,
            yaw_rate=(sp.yaw_rate_rad_s or 0.0) if sp else 0.0)

    def battery(self) -> Any:
        bat = self.ap.vehicle.battery
        cell_mv = round(bat.cell_voltage_v * 1000)
        cells = [cell_mv] * 4 + [65535] * 6
        full_s = bat.remaining_wh / max(bat.power_w, 1.0) * 3600.0
        return mavlink.MAVLink_battery_status_message(
            id=0, battery_function=mavlink.MAV_BATTERY_FUNCTION_ALL, type=mavlink.MAV_BATTERY_TYPE_LIPO,
            temperature=32767, voltages=cells, current_battery=round(bat.current_a * 100),
            current_consumed=int(bat.consumed_mah),
            energy_consumed=int((bat.capacity_wh - bat.remaining_wh) * 3600 * 100),
            battery_remaining=round(bat.fraction * 100), time_remaining=int(full_s),
            charge_state=1 + min(self.ap.battery_level, 3))

    def autopilot_version(self) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        personality = self.ap.personality
        caps |= (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if personality.params_bytewise
                 else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        version = personality.flight_sw_version
        return mavlink.MAVLink_autopilot_version_message(
            capabilities=caps, flight_sw_version=version, middleware_sw_version=0, os_sw_version=0,
            board_version=0, flight_custom_version=[0] * 8, middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=0x5157_0000 + self.ap.config.sysid)

    def home(self) -> Any:
        lat, lon, alt = self.ap.config.home
        return mavlink.MAVLink_home_position_message(
            latitude=int(lat * 1e7), longitude=int(lon * 1e7), altitude=int(alt * 1000), x=0.0, y=0.0, z=0.0,
            q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0,
            time_usec=int(self.ap.sim_time_s * 1e6))

    def origin(self) -> Any:
        lat, lon, alt = self.ap.config.home
        return mavlink.MAVLink_gps_global_origin_message(
            latitude=int(lat * 1e7), longitude=int(lon * 1e7), altitude=int(alt * 1000), time_usec=int(self.ap.sim_time_s * 1e6))

    def ext_state(self) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(
            vtol_state=mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state=self.ap.landed_state)

    def estimator_flags(self) -> int:
        """EKF_STATUS_REPORT / ESTIMATOR_STATUS flags: attitude, velocity and vertical position
        from boot, horizontal position once the estimate is valid (ArduCopter reference trace:
        0xa7 before, 0x33f after); a failed GPS keeps the first, a failed AHRS reports nothing."""
        failed = self.ap.faults.failed_health
        if "ahrs" in failed:
            return 0
        if not self.ap.was_ready or "gps" in failed:
            return EKF_NO_POSITION
        return EKF_POSITION
