"""The mock in field conditions: wind drift and its recovery, the battery by the true
airspeed and all-up weight, the wind estimate on the wire (ArduPilot WIND, PX4 WIND_COV),
the payload's power report, and the command line. Every expected number is derived here
from the formula it models (Zeng et al. 2019 eq. 12; the cascade's linear model;
GCS_MAVLINK_Copter::send_wind; PX4's MavlinkStreamWindCov)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from sitl_mock.config import MockError
from tests.sitl_mock.conftest import ap_into_guided_hover, make_mock, mavlink, px4_into_offboard
from vlc.field import FieldConditions, sample_conditions
from vlc.params import RotorParams, profile

G = 9.80665
R = RotorParams()  # Zeng's Table I: W = 20 N, rho 1.225, s 0.05, A 0.503, Omega 300, R 0.4, k 0.1, d0 0.6
S_ZENG = 0.6 * 0.05 * 0.503  # d0 s A: Zeng's equivalent flat-plate area [m^2]


def zeng_w(v: float, weight_n: float = 20.0, s_fp: float = S_ZENG) -> float:
    """Zeng, Xu, Zhang (TWC 2019) eq. (12), written out from the paper's Table I numbers."""
    rho, s, a, omega, rad, k = 1.225, 0.05, 0.503, 300.0, 0.4, 0.1
    p0 = 0.012 / 8.0 * rho * s * a * omega**3 * rad**3
    pi = (1.0 + k) * weight_n**1.5 / math.sqrt(2.0 * rho * a)
    v0 = math.sqrt(weight_n / (2.0 * rho * a))
    u_tip = omega * rad
    return (p0 * (1.0 + 3.0 * v**2 / u_tip**2)
            + pi * math.sqrt(math.sqrt(1.0 + v**4 / (4.0 * v0**4)) - v**2 / (2.0 * v0**2))
            + 0.5 * rho * s_fp * v**3)


def conditions(**kw: object) -> dict:
    d = {"seed": 0, "payload_kg": 0.0, "drag_area_m2": S_ZENG, "wind_mean_m_s": [0.0, 0.0],
         "gust_std_m_s": 0.0, "gust_tau_s": 1.0, "wind_estimate_error_m_s": [0.0, 0.0], "csi_error_rel": 0.05}
    d.update(kw)
    return d


def hold(mock, c, flavor: str, seconds: float, target=(0.0, 0.0, -10.0)) -> None:
    for _ in range(round(seconds / 0.1)):  # 0.1 s = 5 physics steps of 0.02 s
        if flavor == "px4":
            c.setpoint_pos(*target)
        mock.step(0.1)


async def airborne(flavor: str, **kw):
    mock, c = await make_mock(flavor, **kw)
    if flavor == "px4":
        px4_into_offboard(mock, c, (0.0, 0.0, -10.0))
    else:
        c.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 4, 1))
        ap_into_guided_hover(mock, c, 10.0)
        c.setpoint_pos(0.0, 0.0, -10.0)
    hold(mock, c, flavor, 20.0)
    return mock, c


def test_zeng_check_numbers() -> None:
    # the paper's published figures: 168.5 W in hover, 126.0 W at 10 m/s
    assert zeng_w(0.0) == pytest.approx(168.5, abs=0.1)
    assert zeng_w(10.0) == pytest.approx(126.0, abs=0.2)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_hovering_in_a_steady_wind_draws_zeng_at_the_wind_speed(flavor: str) -> None:
    # holding position in a 5 m/s wind the vehicle flies 5 m/s through the air: P(5 m/s) + 15 W
    mock, c = await airborne(flavor, field_conditions=conditions(wind_mean_m_s=[3.0, 4.0]))
    assert math.dist(mock.position_ned_m, (0.0, 0.0, -10.0)) < 0.1
    assert mock.vehicle.battery.power_w == pytest.approx(zeng_w(5.0) + 15.0, abs=0.3)
    assert c.last("VFR_HUD").airspeed == pytest.approx(5.0, abs=0.05)


async def test_level_flight_in_wind_draws_zeng_at_the_airspeed() -> None:
    # 8 m/s north through a wind blowing 3 m/s towards the east: airspeed |(8, 0) - (0, 3)| = sqrt(73)
    mock, c = await airborne("px4", field_conditions=conditions(wind_mean_m_s=[3.0, 0.0]))
    # velocity control alone: PX4's velocity PI (1.8, 0.4) has its slow pole at 0.26 1/s, so
    # 30 s take the wind's drag error down to exp(-7.8) of itself
    for _ in range(300):
        c.setpoint_vel(8.0, 0.0, 0.0)
        mock.step(0.1)
    v = mock.vehicle.vel_m_s
    assert v[0] == pytest.approx(8.0, abs=0.02) and abs(v[1]) < 0.02 and abs(v[2]) < 0.02
    assert mock.vehicle.battery.power_w == pytest.approx(zeng_w(math.sqrt(73.0)) + 15.0, abs=0.3)


async def test_payload_and_drag_area_set_the_power_curve() -> None:
    # hover with 1 kg: W = 20 + 9.80665 N, only the induced term changes: Pi (W'/W)^1.5
    mock, _ = await airborne("px4", field_conditions=conditions(payload_kg=1.0))
    w = 20.0 + G
    p0 = 0.012 / 8.0 * 1.225 * 0.05 * 0.503 * 300.0**3 * 0.4**3
    assert mock.vehicle.battery.power_w == pytest.approx(p0 + 88.63 * (w / 20.0) ** 1.5 + 15.0, abs=0.3)
    assert mock.vehicle.battery.power_w == pytest.approx(zeng_w(0.0, weight_n=w) + 15.0, abs=0.1)
    # hovering in 6 m/s with four times Zeng's drag area: the parasite term 0.5 rho S V^3 grows
    mock, _ = await airborne("px4", field_conditions=conditions(drag_area_m2=4 * S_ZENG, wind_mean_m_s=[0.0, 6.0]))
    assert mock.vehicle.battery.power_w == pytest.approx(zeng_w(6.0, s_fp=4 * S_ZENG) + 15.0, abs=0.3)


async def test_battery_status_reports_the_power_drawn() -> None:
    mock, c = await airborne("ardupilot", field_conditions=conditions(wind_mean_m_s=[0.0, 7.0], payload_kg=0.5))
    c.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1))
    mock.step(1.0)
    bs, ss = c.last("BATTERY_STATUS"), c.last("SYS_STATUS")
    v = sum(x for x in bs.voltages if x != 65535) / 1000.0
    i = bs.current_battery / 100.0
    p = mock.vehicle.battery.power_w
    # quantisation: 4 cells of 0.5 mV, 5 mA
    assert v * i == pytest.approx(p, abs=4 * 0.0005 * i + v * 0.005 + 0.01)
    assert ss.voltage_battery / 1000.0 * ss.current_battery / 100.0 == pytest.approx(p, abs=0.0005 * i + v * 0.005 + 0.01)
    assert p == pytest.approx(zeng_w(7.0, weight_n=20.0 + 0.5 * G) + 15.0, abs=0.3)


def linear_hold_response(pos_p: float, vel_p: float, vel_i: float, tau: float, d: float, t_end: float,
                         dt: float) -> np.ndarray:
    """Displacement [m] of the linearised cascade holding a point, after a step disturbance
    ``d`` [m/s^2] at t = 0: x' = v, v' = a + d, a' = (Pv (-Pp x - v) + i - a) / tau,
    i' = I (-Pp x - v); exact (matrix exponential) at every ``dt``."""
    from scipy.linalg import expm

    a = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                  [-vel_p * pos_p / tau, -vel_p / tau, -1.0 / tau, 1.0 / tau],
                  [-vel_i * pos_p, -vel_i, 0.0, 0.0]])
    b = np.array([0.0, d, 0.0, 0.0])
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4] = a * dt, b * dt
    step = expm(m)
    s = np.zeros(5)
    s[4] = 1.0
    out = []
    for _ in range(round(t_end / dt)):
        s = step @ s
        out.append(s[0])
    return np.asarray(out)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_a_gust_drifts_the_vehicle_and_the_controller_brings_it_back(flavor: str) -> None:
    mock, c = await airborne(flavor)
    mock.faults.wind_ned_m_s = (0.0, 4.0, 0.0)  # a 4 m/s gust from the west, as a step
    east = []
    for _ in range(round(30.0 / 0.02)):
        if flavor == "px4":
            c.setpoint_pos(0.0, 0.0, -10.0)
        mock.step(0.02)
        east.append(mock.position_ned_m[1])
    # the disturbance: rotor drag 0.3 1/s x 4 m/s plus the fuselage's 0.5 rho S_FP u^2 / m
    d = 0.3 * 4.0 + 0.5 * 1.225 * S_ZENG * 16.0 * G / 20.0
    # the cascade's gains (PX4: MPC_XY_P 0.95, MPC_XY_VEL_P/I_ACC 1.8/0.4; ArduCopter:
    # PSC_POSXY_P 1, PSC_VELXY_P/I 2/1, linear sqrt_controller below 2.5 m), attitude 0.15 s
    gains = (0.95, 1.8, 0.4) if flavor == "px4" else (1.0, 2.0, 1.0)
    ref = linear_hold_response(*gains, 0.15, d, 30.0, 0.02)
    e = np.asarray(east)
    assert e.max() == pytest.approx(ref.max(), rel=0.1)  # a transient error, not a teleport
    assert int(np.argmax(e)) * 0.02 == pytest.approx(int(np.argmax(ref)) * 0.02, abs=0.5)
    assert abs(e[-1]) < 0.05 and abs(ref[-1]) < 0.05  # the integrator took the steady wind
    assert np.max(np.abs(np.diff(e))) < 0.02 * 1.0  # continuous: never more than 1 m/s of drift


async def test_gusts_follow_the_conditions_and_airspeed_is_relative_to_them() -> None:
    cond = sample_conditions(11, profile("field"))
    mock, c = await airborne("px4", field_conditions=cond.to_dict())
    for _ in range(20):
        hold(mock, c, "px4", 0.5)
        e, n = cond.wind_at(mock.sim_time_s)
        w = mock.air.wind_ned(mock.sim_time_s)
        assert w == pytest.approx((n, e, 0.0), abs=1e-9)
    hud = c.last("VFR_HUD")
    v = mock.vehicle.vel_m_s
    we, wn = cond.wind_at(mock.sim_time_s)  # the last HUD was sent within the last 0.25 s
    assert hud.airspeed == pytest.approx(math.hypot(v[0] - wn, v[1] - we), abs=0.3)


async def test_ardupilot_wind_message_is_the_estimate_in_its_frame() -> None:
    # air moving 3 m/s east and 4 m/s north comes FROM the south-west; the estimate is off by
    # 0.5 m/s east: (3.5, 4): direction atan2(-3.5, -4) = -138.81 deg, speed 5.315 m/s
    cond = conditions(wind_mean_m_s=[3.0, 4.0], wind_estimate_error_m_s=[0.5, 0.0])
    params = {"EK3_DRAG_MCOEF": 0.3}
    mock, c = await make_mock("ardupilot", field_conditions=cond, params=params)
    c.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_EXTRA3, 2, 1))
    mock.step(2.0)
    assert c.last("WIND") is None  # no position aiding yet: no airspeed vector, no WIND
    ap_into_guided_hover(mock, c, 10.0)
    mock.step(2.0)
    w = c.last("WIND")
    assert w.direction == pytest.approx(math.degrees(math.atan2(-3.5, -4.0)), abs=1e-3)
    assert w.direction == pytest.approx(-138.81, abs=0.01)
    assert w.speed == pytest.approx(math.hypot(3.5, 4.0), abs=1e-4) and w.speed_z == 0.0
    # without drag fusion EKF3 inhibits its wind states: WIND reports no wind
    mock2, c2 = await make_mock("ardupilot", field_conditions=cond)
    c2.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_EXTRA3, 2, 1))
    ap_into_guided_hover(mock2, c2, 10.0)
    mock2.step(2.0)
    assert c2.last("WIND").speed == 0.0
    assert c2.last("WIND_COV") is None  # ArduPilot sends WIND, not PX4's WIND_COV


async def test_px4_wind_cov_is_the_estimate_north_east_when_drag_fusion_runs() -> None:
    cond = conditions(wind_mean_m_s=[3.0, 4.0], wind_estimate_error_m_s=[0.0, -0.25])
    mock, c = await make_mock("px4", field_conditions=cond, params={"EKF2_DRAG_CTRL": 1})
    mock.step(4.0)
    assert c.last("WIND_COV") is None  # on the ground: no drag fusion, no wind topic
    px4_into_offboard(mock, c, (0.0, 0.0, -10.0))
    hold(mock, c, "px4", 4.0)
    w = c.last("WIND_COV")
    assert (w.wind_x, w.wind_y, w.wind_z) == pytest.approx((3.75, 3.0, 0.0), abs=1e-6)  # north, east
    n = len(c.of_type("WIND_COV"))
    hold(mock, c, "px4", 10.0)
    assert len(c.of_type("WIND_COV")) - n == pytest.approx(5, abs=1)  # 0.5 Hz by default
    mock2, c2 = await make_mock("px4", field_conditions=cond)  # EKF2_DRAG_CTRL 0 (PX4's default)
    px4_into_offboard(mock2, c2, (0.0, 0.0, -10.0))
    hold(mock2, c2, "px4", 4.0)
    assert c2.last("WIND_COV") is None and c2.last("WIND") is None


async def test_the_payload_power_report_loads_the_battery_and_hostile_ones_are_refused() -> None:
    mock, c = await airborne("px4")
    base = mock.vehicle.battery.power_w
    c.send(mavlink.MAVLink_named_value_float_message(0, b"LED_W", 32.5))
    hold(mock, c, "px4", 1.0)
    assert mock.vehicle.battery.power_w == pytest.approx(base + 32.5, abs=0.05)
    hold(mock, c, "px4", 1.5)  # no report for 2.5 s (> PAYLOAD_POWER_HOLD_S): the load is gone
    assert mock.vehicle.battery.power_w == pytest.approx(base, abs=0.05)
    for bad in (float("nan"), float("inf"), -5.0, 1e30):
        c.send(mavlink.MAVLink_named_value_float_message(0, b"LED_W", bad))
    c.send(mavlink.MAVLink_named_value_float_message(0, b"OTHER", 500.0))
    hold(mock, c, "px4", 0.5)
    assert mock.counters["bad_payload_power"] == 4
    assert mock.vehicle.battery.power_w == pytest.approx(base, abs=0.05)


def _build(*argv: str):
    import argparse

    from sitl_mock.cli import _build as build
    from sitl_mock.cli import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    return build(p.parse_args(list(argv)))


def test_command_line_conditions(tmp_path) -> None:
    cfg, faults = _build("--field-seed", "3")
    assert FieldConditions.from_dict(dict(cfg.field_conditions)) == sample_conditions(3, profile("field"))
    assert faults.wind_ned_m_s == (0.0, 0.0, 0.0)
    cfg, faults = _build("--field-seed", "3", "--wind", "4,-2,0.5", "--payload-kg", "0.7")
    c = FieldConditions.from_dict(dict(cfg.field_conditions))
    assert c.wind_mean_m_s == (-2.0, 4.0) and c.payload_kg == 0.7  # N,E -> (east, north)
    assert faults.wind_ned_m_s == (0.0, 0.0, 0.5)  # the vertical part stays a constant
    cfg, faults = _build("--wind", "1,2")  # no field option: the old constant wind
    assert cfg.field_conditions is None and faults.wind_ned_m_s == (1.0, 2.0, 0.0)
    cfg, _ = _build("--gust-std", "1.5", "--wind-estimate-error", "0.2,-0.1")
    c = FieldConditions.from_dict(dict(cfg.field_conditions))
    assert c.gust_std_m_s == 1.5 and c.wind_estimate_error_m_s == (-0.1, 0.2) and c.payload_kg == 0.0
    f = tmp_path / "c.json"
    f.write_text('{"seed": 1}')
    with pytest.raises(MockError, match="lack"):
        _build("--field-file", str(f))


def test_command_line_rejects_bad_conditions_in_one_line(tmp_path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    for argv in (["--field-file", str(bad)], ["--field-file", str(tmp_path / "missing.json")]):
        r = subprocess.run([sys.executable, "-m", "sitl_mock", *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("sitl_mock: error: --field-file"), r.stderr
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--payload-kg", "-1"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "--payload-kg" in r.stderr


def test_pymavlink_reads_the_field_wind_and_battery_of_the_mock_process(udp_port: int) -> None:
    """`python -m sitl_mock --flavor ardupilot --field-seed 3 --deploy-params` and a plain
    pymavlink client: WIND (EXTRA3) carries task 3's wind estimate in ArduPilot's frame,
    BATTERY_STATUS the power of the ground idle + avionics."""
    from pymavlink import mavutil

    from tests.sitl_mock.test_pymavlink_ardupilot import start_mock, stop_mock, wait_for

    cond = sample_conditions(3, profile("field"))
    proc, _ = start_mock("--flavor", "ardupilot", "--mavlink", f"udpout://127.0.0.1:{udp_port}", "--speedup", "10",
                         "--ready-after", "1", "--field-seed", "3", "--deploy-params")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{udp_port}", source_system=255, source_component=190,
                                      dialect="ardupilotmega")
    try:
        assert conn.wait_heartbeat(timeout=10) is not None
        conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA3, 2, 1)
        w = wait_for(conn, lambda m: True, ["WIND"], 10.0)
        e, n = cond.wind_estimate_at(0.0)
        assert w.direction == pytest.approx(math.degrees(math.atan2(-e, -n)), abs=1e-3)
        assert w.speed == pytest.approx(math.hypot(e, n), abs=1e-4)
        b = wait_for(conn, lambda m: True, ["BATTERY_STATUS"], 5.0)
        v = sum(x for x in b.voltages if x != 65535) / 1000.0
        assert v * b.current_battery / 100.0 == pytest.approx(15.0, abs=0.2)  # disarmed: avionics only
    finally:
        conn.close()
        assert stop_mock(proc) == 0


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_land_holds_its_point_against_a_gust_with_the_whole_position_controller(flavor: str) -> None:
    # LAND keeps the horizontal position with the position P and the velocity PI (ArduCopter
    # Mode::land_run_horizontal_control; PX4 FlightTaskAuto::_prepareLandSetpoints), so a
    # gust at the start of the descent drifts it exactly as it drifts a hover (the linear
    # cascade of the gust test) until touch-down, and the wind's integrator brings it back.
    mock, c = await airborne(flavor)
    assert c.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result \
        == mavlink.MAV_RESULT_ACCEPTED
    start = mock.position_ned_m
    mock.faults.wind_ned_m_s = (0.0, 4.0, 0.0)
    east = []
    while not mock.vehicle.on_ground:
        mock.step(0.02)
        east.append(mock.position_ned_m[1] - start[1])
        assert len(east) < 40.0 / 0.02, "no touch-down within 40 s"
    d = 0.3 * 4.0 + 0.5 * 1.225 * S_ZENG * 16.0 * G / 20.0
    gains = (0.95, 1.8, 0.4) if flavor == "px4" else (1.0, 2.0, 1.0)
    ref = linear_hold_response(*gains, 0.15, d, len(east) * 0.02, 0.02)
    e = np.asarray(east)
    assert e.max() == pytest.approx(ref.max(), rel=0.1)
    assert e[-1] == pytest.approx(ref[len(e) - 1], abs=0.05)  # where it touched down
    assert abs(mock.position_ned_m[0] - start[0]) < 0.05  # no drift along the other axis
