"""Point-mass vehicle and battery: limits, ground contact, wind, and energy against vlc.power."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock import Faults
from sitl_mock.poscontrol import Gains
from sitl_mock.vehicle import Battery, PointMass, Target, VehicleLimits
from tests.sitl_mock.conftest import make_mock, mavlink, px4_into_offboard
from vlc.params import RotorParams

ROTOR = RotorParams()  # Zeng et al. 2019: 168.5 W hover, 126.0 W at 10 m/s; 15 W avionics


def fly(pm: PointMass, tgt: Target, seconds: float, dt: float = 0.02) -> None:
    for _ in range(round(seconds / dt)):
        pm.step(dt, tgt, (0.0, 0.0, 0.0))


def airborne() -> PointMass:
    pm = PointMass(rotor=ROTOR, battery=Battery(74.0, 74.0))
    pm.armed = True
    fly(pm, Target(pos_m=(0.0, 0.0, -10.0)), 15.0)
    assert not pm.on_ground and abs(pm.pos_m[2] + 10.0) < 0.05
    return pm


def test_hover_drains_battery_at_zeng_hover_plus_avionics() -> None:
    pm = airborne()
    e0 = pm.battery.remaining_wh
    fly(pm, Target(pos_m=(0.0, 0.0, -10.0)), 60.0)
    # 60 s at 168.5 W (Zeng's published hover power) + 15 W avionics = 183.5 W
    assert (e0 - pm.battery.remaining_wh) * 3600.0 / 60.0 == pytest.approx(168.5 + 15.0, abs=0.2)


def test_forward_flight_power_matches_zeng_at_10_m_s() -> None:
    pm = airborne()
    fly(pm, Target(vel_m_s=(10.0, 0.0, 0.0), speed_xy_m_s=10.0), 10.0)
    assert pm.vel_m_s[0] == pytest.approx(10.0, abs=0.05)
    assert pm.battery.power_w == pytest.approx(126.0 + 15.0, abs=0.5)  # Zeng: 126.0 W at 10 m/s


def test_speed_and_acceleration_limits() -> None:
    # PX4 OFFBOARD (PositionControl.cpp): the whole velocity setpoint is constrained to
    # MPC_XY_VEL_MAX, no command model; the tilt limit MPC_TILTMAX_AIR 45 deg caps the
    # horizontal acceleration at g tan(45 deg) = 9.81 m/s^2
    px4 = Gains(pos_sqrt=False, shaped=False, limit_total_vel=True, tilt_max_rad=math.radians(45.0),
                vel_xy_p=1.8, vel_xy_i=0.4)
    pm = airborne()
    tgt = Target(vel_m_s=(40.0, 0.0, 0.0), speed_xy_m_s=12.0, accel_xy_m_s2=5.0, gains=px4)
    fly(pm, tgt, 1.0)
    assert pm.vel_m_s[0] <= 9.80665 * math.tan(math.radians(45.0)) * 1.0 + 1e-6
    # the velocity PI loop s^2 + 1.8 s + 0.4 has its slow pole at 0.26 1/s: after 20 s any
    # overshoot from the integrator is down to exp(-5.2) = 0.6 %
    fly(pm, tgt, 20.0)
    assert pm.vel_m_s[0] == pytest.approx(12.0, abs=0.05)  # the parameter cap
    tgt.speed_xy_m_s = 99.0
    fly(pm, tgt, 20.0)
    assert pm.vel_m_s[0] == pytest.approx(VehicleLimits().max_speed_xy_m_s, abs=0.05)  # airframe cap


def test_ardupilot_velocity_target_is_shaped_not_capped() -> None:
    # ArduCopter GUIDED velocity (input_vel_accel_NE_m, limit_output false): the command
    # model's acceleration is limited to WPNAV_ACCEL (here 5 m/s^2) and its jerk to
    # PSC_JERK_XY 5 m/s^3, so after 1 s the desired speed is at most the jerk ramp's
    # 0.5 * 5 * 1^2 = 2.5 m/s; the velocity itself is not capped by WPNAV_SPEED (only by the
    # airframe)
    pm = airborne()
    tgt = Target(vel_m_s=(40.0, 0.0, 0.0), speed_xy_m_s=12.0, accel_xy_m_s2=5.0)
    fly(pm, tgt, 1.0)
    assert pm.cmd.vel[0] <= 0.5 * 5.0 * 1.0**2 + 1e-6
    fly(pm, tgt, 15.0)
    assert pm.vel_m_s[0] == pytest.approx(VehicleLimits().max_speed_xy_m_s, abs=0.05)


def test_disarmed_in_the_air_falls_to_the_ground_and_stays() -> None:
    pm = airborne()
    pm.armed = False
    fly(pm, Target(pos_m=(0.0, 0.0, -10.0)), 3.0)
    # free fall from 10 m: t = sqrt(2 h / g) = 1.43 s, impact at g t = 14.0 m/s
    assert pm.on_ground and pm.pos_m[2] == 0.0
    assert pm.touchdown_speed_m_s == pytest.approx(math.sqrt(2 * 9.80665 * 10.0), rel=0.03)


def test_battery_voltage_and_validation() -> None:
    assert Battery(10.0, 10.0).voltage_v == pytest.approx(16.8)  # 4 cells x 4.2 V
    assert Battery(10.0, 0.0).voltage_v == pytest.approx(14.0)  # 4 cells x 3.5 V
    with pytest.raises(ValueError, match="capacity"):
        Battery(0.0, 0.0)


async def test_wind_is_rejected_in_position_hold() -> None:
    mock, c = await make_mock("px4", faults=Faults(wind_ned_m_s=(0.0, 5.0, 0.0)))
    px4_into_offboard(mock, c, (0.0, 0.0, -5.0))
    for _ in range(400):
        c.setpoint_pos(0.0, 0.0, -5.0)
        mock.step(0.05)
    assert math.dist(mock.position_ned_m, (0.0, 0.0, -5.0)) < 0.3
    hud = c.last("VFR_HUD")
    assert hud.airspeed == pytest.approx(5.0, abs=0.3) and hud.groundspeed < 0.3


async def test_local_ned_origin_is_home() -> None:
    mock, c = await make_mock("px4", home=(47.0, 8.0, 500.0))
    px4_into_offboard(mock, c, (100.0, 0.0, -5.0))
    # PX4 OFFBOARD flies a raw position step straight through PositionControl; its velocity
    # integrator (tracking anti-windup) winds during the braking and the loop's slow mode
    # (s^3 + 1.8 s^2 + 2.11 s + 0.38 with MPC_XY_P 0.95, MPC_XY_VEL_P/I 1.8/0.4: a real root
    # near -0.2 1/s) takes the last metre away: 60 s of flight to settle within 5 cm
    for _ in range(1200):
        c.setpoint_pos(100.0, 0.0, -5.0)
        mock.step(0.05)
    lp, gp = c.last("LOCAL_POSITION_NED"), c.last("GLOBAL_POSITION_INT")
    assert lp.x == pytest.approx(100.0, abs=0.05)
    # 100 m north = 100 / 6378137 rad of latitude = 8.983e-4 deg
    assert (gp.lat - 470_000_000) * 1e-7 == pytest.approx(math.degrees(lp.x / 6378137.0), abs=2e-7)
    assert gp.alt == pytest.approx(505_000, abs=60) and gp.relative_alt == pytest.approx(5000, abs=60)
    assert c.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


@settings(max_examples=25, deadline=None)
@given(n=st.floats(-80, 80), e=st.floats(-80, 80), up=st.floats(1, 60),
       v_max=st.floats(1, 20), a_max=st.floats(1, 10))
def test_position_control_reaches_targets_within_limits(n: float, e: float, up: float,
                                                        v_max: float, a_max: float) -> None:
    pm = PointMass(rotor=ROTOR, battery=Battery(74.0, 74.0))
    pm.armed = True
    tgt = Target(pos_m=(n, e, -up), speed_xy_m_s=v_max, accel_xy_m_s2=a_max)
    cap = min(v_max, VehicleLimits().max_speed_xy_m_s)
    top_speed = 0.0
    # time to get there at the caps (climb 3 m/s default) plus 20 s to settle
    budget_s = math.hypot(n, e) / cap + up / 3.0 + 20.0
    for _ in range(round(budget_s / 0.02)):
        pm.step(0.02, tgt, (0.0, 0.0, 0.0))
        top_speed = max(top_speed, math.hypot(pm.cmd.vel[0], pm.cmd.vel[1]))
        assert pm.pos_m[2] <= 0.0  # never below the ground
    # ArduPilot's limit is on the command model (shape_pos_vel_accel limits the correction
    # velocity to vel_max); the vehicle tracks it with a lag and may pass it briefly
    assert top_speed <= cap + 1e-6
    assert math.dist(pm.pos_m, (n, e, -up)) < 0.1  # and the target is reached in that time
