"""Streams (defaults per flavour, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE), TIMESYNC and parameters."""

from __future__ import annotations

import struct
from collections import Counter

import pytest

from sitl_mock import MockConfig, MockError
from sitl_mock.modes import Flavor
from sitl_mock.parameters import ParamError, ParamTable, parse_param_assignment
from tests.sitl_mock.conftest import make_mock, mavlink

R = mavlink


async def test_px4_streams_by_default_ardupilot_only_heartbeat() -> None:
    px4, cp = await make_mock("px4", ready_after_s=1.0)
    ap, ca = await make_mock("ardupilot", ready_after_s=1.0)
    px4.step(10.0)
    ap.step(10.0)
    got_px4 = Counter(m.get_type() for m in cp.poll())
    got_ap = Counter(m.get_type() for m in ca.poll())
    for name in ("SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "ATTITUDE", "LOCAL_POSITION_NED",
                 "GLOBAL_POSITION_INT", "HOME_POSITION", "BATTERY_STATUS", "SYSTEM_TIME"):
        assert got_px4[name] > 0, name
    assert got_px4["HEARTBEAT"] == pytest.approx(10, abs=1)  # 1 Hz
    # as the reference trace shows: HEARTBEAT, STATUSTEXT, TIMESYNC, and HOME_POSITION and
    # GPS_GLOBAL_ORIGIN once when the origin is set
    assert set(got_ap) == {"HEARTBEAT", "STATUSTEXT", "TIMESYNC", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"}
    assert got_ap["HOME_POSITION"] == 1
    assert got_ap["HEARTBEAT"] == pytest.approx(10, abs=1)


async def test_set_message_interval_is_honoured_exactly() -> None:
    mock, c = await make_mock("ardupilot", ready_after_s=0.0)
    ack = c.command(R.MAV_CMD_SET_MESSAGE_INTERVAL, R.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000)
    assert ack.result == R.MAV_RESULT_ACCEPTED
    c.poll()
    mock.step(10.0)
    n = sum(1 for m in c.poll() if m.get_type() == "GLOBAL_POSITION_INT")
    assert n == pytest.approx(100, abs=1)  # 10 Hz for 10 s
    c.command(R.MAV_CMD_SET_MESSAGE_INTERVAL, R.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1)  # off
    mock.step(2.0)
    assert not [m for m in c.poll() if m.get_type() == "GLOBAL_POSITION_INT"]


async def test_request_data_stream_groups() -> None:
    mock, c = await make_mock("ardupilot", ready_after_s=0.0)
    c.send(R.MAVLink_request_data_stream_message(1, 1, R.MAV_DATA_STREAM_ALL, 4, 1))
    mock.step(5.0)
    got = Counter(m.get_type() for m in c.poll())
    for name in ("SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "BATTERY_STATUS"):
        assert got[name] == pytest.approx(20, abs=1), name  # 4 Hz for 5 s


@pytest.mark.parametrize(("flavor", "encoding"), [
    ("px4", R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE),
    ("ardupilot", R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)])
async def test_autopilot_version_on_request(flavor: str, encoding: int) -> None:
    _mock, c = await make_mock(flavor)
    assert c.command(R.MAV_CMD_REQUEST_MESSAGE, R.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == R.MAV_RESULT_ACCEPTED
    av = c.last("AUTOPILOT_VERSION")
    for bit in (R.MAV_PROTOCOL_CAPABILITY_MAVLINK2, R.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                R.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, encoding):
        assert av.capabilities & bit
    assert not av.capabilities & (R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                                  | R.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST) & ~encoding


async def test_home_position_only_once_ready() -> None:
    mock, c = await make_mock("px4", ready_after_s=2.0, home=(10.0, 20.0, 100.0))
    c.command(R.MAV_CMD_REQUEST_MESSAGE, R.MAVLINK_MSG_ID_HOME_POSITION)
    assert c.last("HOME_POSITION") is None
    mock.step(2.5)
    c.command(R.MAV_CMD_REQUEST_MESSAGE, R.MAVLINK_MSG_ID_HOME_POSITION)
    home = c.last("HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (100_000_000, 200_000_000, 100_000)
    gp = c.last("GLOBAL_POSITION_INT")
    assert (gp.lat, gp.lon, gp.relative_alt) == (100_000_000, 200_000_000, 0)  # on the ground at home


async def test_timesync_reply() -> None:
    mock, c = await make_mock("px4")
    mock.step(1.0)
    c.send(R.MAVLink_timesync_message(tc1=0, ts1=123456789))
    reply = c.last("TIMESYNC")
    assert reply.ts1 == 123456789 and reply.tc1 == pytest.approx(1.0e9, rel=1e-3)  # sim ns


async def test_param_protocol_px4_bytewise() -> None:
    mock, c = await make_mock("px4")
    c.send(R.MAVLink_param_request_list_message(1, 1))
    values = c.of_type("PARAM_VALUE")
    assert len(values) == len(mock.params) and {v.param_count for v in values} == {len(mock.params)}
    # int parameters travel byte-wise on PX4: 4 as int32 bits in a float
    as_float = struct.unpack("<f", struct.pack("<i", 4))[0]
    c.send(R.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", as_float, R.MAV_PARAM_TYPE_INT32))
    echo = c.last("PARAM_VALUE")
    assert echo.param_id == "COM_OBL_RC_ACT" and echo.param_value == as_float
    assert mock.params["COM_OBL_RC_ACT"] == 4
    c.send(R.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 99.0, R.MAV_PARAM_TYPE_REAL32))  # out of range
    echo = c.last("PARAM_VALUE")
    assert echo.param_value == 1.0 and mock.params["COM_OF_LOSS_T"] == 1.0  # old value echoed
    assert "COM_OF_LOSS_T" in c.last("STATUSTEXT").text
    c.send(R.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert c.last("PARAM_VALUE").param_value == pytest.approx(2.5)


async def test_param_read_by_name_as_each_autopilot_answers() -> None:
    # ArduPilot (GCS_Param.cpp, param_io_timer): a read by name is answered with the
    # request's param_index (-1, 65535 in PARAM_VALUE's uint16), an unknown name with
    # PARAM_ERROR DOES_NOT_EXIST addressed to the asker; PX4 answers with the index.
    _ap, ca = await make_mock("ardupilot")
    ca.send(R.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    v = ca.last("PARAM_VALUE")
    assert v.param_id == "GUID_TIMEOUT" and v.param_value == pytest.approx(3.0) and v.param_index == 65535
    ca.send(R.MAVLink_param_request_read_message(1, 1, b"PSC_NE_JERK", -1))  # a newer ArduPilot's name
    e = ca.last("PARAM_ERROR")
    assert e is not None and e.param_id == "PSC_NE_JERK" and e.error == R.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert (e.target_system, e.target_component) == (255, 190) and e.param_index == -1
    px4, cp = await make_mock("px4")
    cp.send(R.MAVLink_param_request_read_message(1, 1, b"MPC_ACC_HOR", -1))
    v = cp.last("PARAM_VALUE")
    assert v.param_value == pytest.approx(3.0) and v.param_index == px4.params.index("MPC_ACC_HOR")
    n = len(cp.of_type("PARAM_VALUE"))
    cp.send(R.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    assert len(cp.of_type("PARAM_VALUE")) == n and cp.last("PARAM_ERROR") is None


def test_deploy_params_preset_what_docs_deploy_md_sets() -> None:
    import argparse

    from sitl_mock.cli import _build, add_arguments

    def build_parser():
        p = argparse.ArgumentParser()
        add_arguments(p)
        return p

    cfg, _ = _build(build_parser().parse_args(["--flavor", "ardupilot", "--deploy-params",
                                               "--param", "WPNAV_ACCEL=400"]))
    assert cfg.params == {"GUID_TIMEOUT": 0.1, "PSC_JERK_XY": 10.0, "WPNAV_ACCEL": 400.0,
                          "WPNAV_ACCEL_Z": 250.0, "PSC_ANGLE_MAX": 25.0, "MAV_GCS_SYSID": 1, "FS_GCS_ENABLE": 5,
                          "EK3_DRAG_BCOEF_X": 135.0, "EK3_DRAG_BCOEF_Y": 135.0, "EK3_DRAG_MCOEF": 0.3}
    cfg, _ = _build(build_parser().parse_args(["--flavor", "px4", "--deploy-params"]))
    assert cfg.params == {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5, "EKF2_DRAG_CTRL": 1}
    cfg, _ = _build(build_parser().parse_args(["--flavor", "px4"]))
    assert cfg.params == {}


def test_param_table_validation() -> None:
    t = ParamTable(Flavor.ARDUPILOT, {"GUID_TIMEOUT": 2.0})
    assert t["GUID_TIMEOUT"] == 2.0
    with pytest.raises(ParamError, match="NOPE"):
        ParamTable(Flavor.PX4, {"NOPE": 1})
    with pytest.raises(ParamError, match="integer"):
        t.set("FENCE_ENABLE", 0.5)
    with pytest.raises(ParamError, match="finite"):
        t.set("GUID_TIMEOUT", float("nan"))
    assert parse_param_assignment("COM_OF_LOSS_T=0.5") == ("COM_OF_LOSS_T", 0.5)
    with pytest.raises(ParamError, match="NAME=VALUE"):
        parse_param_assignment("COM_OF_LOSS_T")


def test_config_validation() -> None:
    for kw, needle in (({"flavor": "inav"}, "inav"), ({"speedup": 0}, "speedup"), ({"sysid": 0}, "sysid"),
                       ({"links": ("tcp://x",)}, "tcp"), ({"battery_start_pct": 120}, "120"),
                       ({"signing_key": b"short"}, "32 bytes")):
        with pytest.raises((MockError, ValueError), match=needle):
            MockConfig(**kw)


async def test_mission_protocol_reports_empty_and_refuses_uploads() -> None:
    _mock, c = await make_mock("px4")
    c.send(R.MAVLink_mission_request_list_message(1, 1, 0))
    assert c.last("MISSION_COUNT").count == 0
    c.send(R.MAVLink_mission_count_message(1, 1, 3, 0))
    assert c.last("MISSION_ACK").type == R.MAV_MISSION_UNSUPPORTED
    c.send(R.MAVLink_mission_clear_all_message(1, 1, 0))
    ack = c.last("MISSION_ACK")
    assert ack.type == R.MAV_MISSION_ACCEPTED and ack.target_system == 255


async def test_a_third_personality_is_one_module(monkeypatch: pytest.MonkeyPatch) -> None:
    # MockConfig(flavor=NAME) loads module sitl_mock.NAME and its PERSONALITY class; here the
    # module is made in memory instead of as a file
    import sys
    import types

    from sitl_mock.ardupilot import ArduCopter

    class OtherCopter(ArduCopter):
        name = "othercopter"
        initial_mode = "LOITER"

    module = types.ModuleType("sitl_mock.othercopter")
    module.PERSONALITY = OtherCopter  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "sitl_mock.othercopter", module)
    mock, c = await make_mock("othercopter", ready_after_s=0.0)
    mock.step(1.0)
    hb = c.last("HEARTBEAT")
    assert mock.personality.name == "othercopter" and hb.custom_mode == 5  # LOITER
    for bad in ("nope", "autopilot", "../x"):  # no module; a core module; not a name
        with pytest.raises(MockError, match="flavor"):
            MockConfig(flavor=bad)


async def test_ardupilot_lean_limit_is_psc_angle_max_else_angle_max() -> None:
    # AC_PosControl::get_lean_angle_max_cd: PSC_ANGLE_MAX [deg] when > 0, else ANGLE_MAX [cdeg]
    import math

    mock, _ = await make_mock("ardupilot")
    assert mock.personality.make_gains().tilt_max_rad == pytest.approx(math.radians(30.0))
    mock, _ = await make_mock("ardupilot", params={"PSC_ANGLE_MAX": 25.0})
    assert mock.personality.make_gains().tilt_max_rad == pytest.approx(math.radians(25.0))
