"""Telemetry of the mock: the MAVLink messages it sends, built from its state.

:class:`TelemetryMixin` is a base class of :class:`sitl_mock.autopilot.MockAutopilot`; it only
reads the state (vehicle, mode, parameters, faults) and builds pymavlink message objects.
Stream tables: what PX4 sends without being asked, and ArduPilot's REQUEST_DATA_STREAM groups.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.modes import HEALTH_NAMES, Flavor

if TYPE_CHECKING:
    from sitl_mock.modes import Mode
    from sitl_mock.parameters import ParamTable
    from sitl_mock.vehicle import PointMass

EARTH_RADIUS_M = 6378137.0
_AP_INIT_S = 3.0  # ArduCopter reports base_mode 89 for its first ~3 s (reference trace)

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

# ArduPilot REQUEST_DATA_STREAM groups -> messages the mock can produce
_AP_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: (),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (1, 24),  # SYS_STATUS, GPS_RAW_INT
    mavlink.MAV_DATA_STREAM_POSITION: (33, 32),  # GLOBAL_POSITION_INT, LOCAL_POSITION_NED
    mavlink.MAV_DATA_STREAM_EXTRA1: (30,),  # ATTITUDE
    mavlink.MAV_DATA_STREAM_EXTRA2: (74,),  # VFR_HUD
    mavlink.MAV_DATA_STREAM_EXTRA3: (2, 147),  # SYSTEM_TIME, BATTERY_STATUS
}

# PX4 streams these at once on every link (Hz); ArduCopter streams nothing but HEARTBEAT.
PX4_DEFAULT_RATES_HZ: dict[int, float] = {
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
}
ARDUPILOT_DEFAULT_RATES_HZ: dict[int, float] = {0: 1.0}


class TelemetryMixin:
    """Message builders; the attributes below are provided by ``MockAutopilot``."""

    if TYPE_CHECKING:
        flavor: Flavor
        mode: Mode
        params: ParamTable
        vehicle: PointMass
        faults: Any
        config: Any
        _t: float
        _was_ready: bool
        _gcs_failsafe: bool
        _battery_level: int
        _fence_breached: bool
        _flew_since_arm: bool
        _setpoint: Any
        _wall_start: float
        _builders: dict[int, Callable[[], Any]]

        @property
        def armed(self) -> bool: ...

        @property
        def time_boot_ms(self) -> int: ...

        @property
        def landed_state(self) -> int: ...

        def _prearm_failures(self) -> list[str]: ...

    # ------------------------------------------------------------------ message builders
    def _build_fn(self, msg_id: int) -> Callable[[], Any] | None:
        return self._builders.get(msg_id)

    def _make_builders(self) -> dict[int, Callable[[], Any]]:
        return {
            0: self._msg_heartbeat, 1: self._msg_sys_status, 2: self._msg_system_time,
            24: self._msg_gps_raw, 30: self._msg_attitude, 31: self._msg_attitude_q,
            32: self._msg_local_position, 33: self._msg_global_position, 49: self._msg_origin,
            74: self._msg_vfr_hud, 85: lambda: self._msg_position_target(None),
            147: self._msg_battery, 148: self._msg_autopilot_version, 242: self._msg_home,
            245: self._msg_ext_state,
        }

    def _build(self, msg_id: int, streaming: bool = False) -> Any:
        fn = self._build_fn(msg_id)
        if fn is None:
            return None
        if streaming:
            if msg_id == 85 and not (self.flavor is Flavor.PX4 and self.mode.name == "OFFBOARD"):
                return None
            if msg_id in (32, 242, 49) and not self._was_ready:
                return None  # no position estimate / home yet
        elif msg_id in (242, 49) and not self._was_ready:
            return None
        return fn()

    def _system_status(self) -> int:
        if self.flavor is Flavor.ARDUPILOT and self._t < min(1.5, self.config.ready_after_s):
            return mavlink.MAV_STATE_BOOT
        if self._gcs_failsafe or self._battery_level >= 2:
            return mavlink.MAV_STATE_CRITICAL
        if not self.armed:
            return mavlink.MAV_STATE_STANDBY
        if self.flavor is Flavor.PX4:
            return mavlink.MAV_STATE_ACTIVE  # PX4: ACTIVE whenever armed
        # ArduCopter: STANDBY until it has left the ground, ACTIVE from then until the
        # disarm (its land detector and the disarm come together; reference trace)
        return mavlink.MAV_STATE_ACTIVE if (self._flew_since_arm or not self.vehicle.on_ground) \
            else mavlink.MAV_STATE_STANDBY

    def _msg_heartbeat(self) -> Any:
        armed = self.armed
        if self.flavor is Flavor.PX4:
            # flags as PX4's get_mavlink_navigation_mode sets them for a multicopter
            auto = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
            manual = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            name = self.mode.name
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if name.startswith("AUTO.") or name == "OFFBOARD":
                base |= auto
            elif name == "POSCTL":
                base |= manual | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            else:
                base |= manual
            autopilot = mavlink.MAV_AUTOPILOT_PX4
        else:
            # observed on ArduCopter: 81 disarmed, 89 disarmed in GUIDED/LAND or in its first 3 s, 217 armed
            base = 81
            if armed:
                base = 217
            elif self.mode.name in ("GUIDED", "LAND") or self._t < min(_AP_INIT_S, self.config.ready_after_s):
                base = 89
            autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(
            type=mavlink.MAV_TYPE_QUADROTOR, autopilot=autopilot, base_mode=base,
            custom_mode=self.mode.custom_mode, system_status=self._system_status(), mavlink_version=3)

    def _sensor_bits(self) -> tuple[int, int, int]:
        present = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_AHRS | S_MOTORS | S_BATTERY | S_PREARM
        fence_on = (self.params["GF_MAX_HOR_DIST"] > 0 or self.params["GF_MAX_VER_DIST"] > 0) \
            if self.flavor is Flavor.PX4 else bool(self.params["FENCE_ENABLE"])
        if fence_on:
            present |= S_FENCE
        if "rc" in self.faults.failed_health:
            present |= S_RC
        enabled = present
        health = present
        if not self._was_ready:
            health &= ~(S_GPS | S_AHRS)
        for name in self.faults.failed_health:
            health &= ~HEALTH_BITS[name]
        if self._fence_breached:
            health &= ~S_FENCE
        if self._prearm_failures():
            health &= ~S_PREARM
        return present, enabled, health

    def _msg_sys_status(self) -> Any:
        present, enabled, health = self._sensor_bits()
        bat = self.vehicle.battery
        return mavlink.MAVLink_sys_status_message(
            onboard_control_sensors_present=present, onboard_control_sensors_enabled=enabled,
            onboard_control_sensors_health=health, load=150, voltage_battery=int(bat.voltage_v * 1000),
            current_battery=int(bat.current_a * 100), battery_remaining=round(bat.fraction * 100),
            drop_rate_comm=0, errors_comm=0, errors_count1=0, errors_count2=0, errors_count3=0,
            errors_count4=0)

    def _msg_system_time(self) -> Any:
        return mavlink.MAVLink_system_time_message(
            time_unix_usec=int((self._wall_start + self._t) * 1e6), time_boot_ms=self.time_boot_ms)

    def _latlon(self) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.config.home
        n, e, d = self.vehicle.pos_m
        lat = lat0 + math.degrees(n / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - d

    def _ned_of(self, lat: float, lon: float) -> tuple[float, float]:
        lat0, lon0, _ = self.config.home
        n = math.radians(lat - lat0) * EARTH_RADIUS_M
        e = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return n, e

    def _msg_gps_raw(self) -> Any:
        lat, lon, alt = self._latlon()
        fix = "gps" not in self.faults.failed_health and self._was_ready
        v = self.vehicle.vel_m_s
        cog = (math.degrees(math.atan2(v[1], v[0])) % 360.0) * 100
        return mavlink.MAVLink_gps_raw_int_message(
            time_usec=int(self._t * 1e6), fix_type=3 if fix else 1, lat=int(lat * 1e7), lon=int(lon * 1e7),
            alt=int(alt * 1000), eph=80 if fix else 9999, epv=120 if fix else 9999,
            vel=int(math.hypot(v[0], v[1]) * 100), cog=int(cog), satellites_visible=12 if fix else 0)

    def _msg_attitude(self) -> Any:
        roll, pitch = self.vehicle.attitude()
        return mavlink.MAVLink_attitude_message(
            time_boot_ms=self.time_boot_ms, roll=roll, pitch=pitch, yaw=self.vehicle.yaw_rad,
            rollspeed=0.0, pitchspeed=0.0, yawspeed=self.vehicle.yaw_rate_rad_s)

    def _msg_attitude_q(self) -> Any:
        roll, pitch = self.vehicle.attitude()
        yaw = self.vehicle.yaw_rad
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        return mavlink.MAVLink_attitude_quaternion_message(
            time_boot_ms=self.time_boot_ms, q1=cr * cp * cy + sr * sp * sy, q2=sr * cp * cy - cr * sp * sy,
            q3=cr * sp * cy + sr * cp * sy, q4=cr * cp * sy - sr * sp * cy, rollspeed=0.0, pitchspeed=0.0,
            yawspeed=self.vehicle.yaw_rate_rad_s)

    def _msg_local_position(self) -> Any:
        p, v = self.vehicle.pos_m, self.vehicle.vel_m_s
        return mavlink.MAVLink_local_position_ned_message(
            time_boot_ms=self.time_boot_ms, x=p[0], y=p[1], z=p[2], vx=v[0], vy=v[1], vz=v[2])

    def _msg_global_position(self) -> Any:
        lat, lon, alt = self._latlon()
        v = self.vehicle.vel_m_s
        hdg = int((math.degrees(self.vehicle.yaw_rad) % 360.0) * 100)
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms=self.time_boot_ms, lat=int(lat * 1e7), lon=int(lon * 1e7), alt=int(alt * 1000),
            relative_alt=int(-self.vehicle.pos_m[2] * 1000), vx=int(v[0] * 100), vy=int(v[1] * 100),
            vz=int(v[2] * 100), hdg=hdg)

    def _msg_vfr_hud(self) -> Any:
        v = self.vehicle
        gs = math.hypot(v.vel_m_s[0], v.vel_m_s[1])
        w = self.faults.wind_ned_m_s
        air = math.hypot(v.vel_m_s[0] - w[0], v.vel_m_s[1] - w[1])
        return mavlink.MAVLink_vfr_hud_message(
            airspeed=air, groundspeed=gs, heading=int(math.degrees(v.yaw_rad) % 360.0),
            throttle=50 if (v.armed and not v.on_ground) else 0, alt=self._latlon()[2], climb=-v.vel_m_s[2])

    def _msg_position_target(self, type_mask: int | None) -> Any:
        sp = self._setpoint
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
            time_boot_ms=self.time_boot_ms, coordinate_frame=mavlink.MAV_FRAME_LOCAL_NED,
            type_mask=type_mask, x=pos[0], y=pos[1], z=pos[2], vx=vel[0], vy=vel[1], vz=vel[2],
            afx=acc[0], afy=acc[1], afz=acc[2], yaw=(sp.yaw_rad or 0.0) if sp else 0.0,
            yaw_rate=(sp.yaw_rate_rad_s or 0.0) if sp else 0.0)

    def _msg_battery(self) -> Any:
        bat = self.vehicle.battery
        cell_mv = int(bat.cell_voltage_v * 1000)
        cells = [cell_mv] * 4 + [65535] * 6
        full_s = bat.remaining_wh / max(bat.power_w, 1.0) * 3600.0
        return mavlink.MAVLink_battery_status_message(
            id=0, battery_function=mavlink.MAV_BATTERY_FUNCTION_ALL, type=mavlink.MAV_BATTERY_TYPE_LIPO,
            temperature=32767, voltages=cells, current_battery=int(bat.current_a * 100),
            current_consumed=int(bat.consumed_mah),
            energy_consumed=int((bat.capacity_wh - bat.remaining_wh) * 3600 * 100),
            battery_remaining=round(bat.fraction * 100), time_remaining=int(full_s),
            charge_state=1 + min(self._battery_level, 3))

    def _msg_autopilot_version(self) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        if self.flavor is Flavor.PX4:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 official
        else:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0-dev
        return mavlink.MAVLink_autopilot_version_message(
            capabilities=caps, flight_sw_version=version, middleware_sw_version=0, os_sw_version=0,
            board_version=0, flight_custom_version=[0] * 8, middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=0x5157_0000 + self.config.sysid)

    def _msg_home(self) -> Any:
        lat, lon, alt = self.config.home
        return mavlink.MAVLink_home_position_message(
            latitude=int(lat * 1e7), longitude=int(lon * 1e7), altitude=int(alt * 1000), x=0.0, y=0.0, z=0.0,
            q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0,
            time_usec=int(self._t * 1e6))

    def _msg_origin(self) -> Any:
        lat, lon, alt = self.config.home
        return mavlink.MAVLink_gps_global_origin_message(
            latitude=int(lat * 1e7), longitude=int(lon * 1e7), altitude=int(alt * 1000), time_usec=int(self._t * 1e6))

    def _msg_ext_state(self) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(
            vtol_state=mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state=self.landed_state)

    def _msg_param(self, name: str, index: int) -> Any:
        return mavlink.MAVLink_param_value_message(
            param_id=name.encode(), param_value=self.params.encode(name),
            param_type=self.params.mav_type(name), param_count=len(self.params), param_index=index)
