"""A plain pymavlink client flies the ArduCopter-flavoured mock in GUIDED, the mock running as
the program H5 starts (``python -m sitl_mock ...``), over UDP at speedup 10."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

SPEEDUP = 10.0


def start_mock(*args: str) -> tuple[subprocess.Popen[str], str]:
    """Start ``python -m sitl_mock`` and return it with its ready line."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "sitl_mock", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("sitl_mock: ready"):
        proc.kill()
        raise AssertionError(f"no ready line: {line!r} {proc.stderr.read() if proc.stderr else ''}")
    return proc, line.strip()


def stop_mock(proc: subprocess.Popen[str]) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()


def wait_for(conn: Any, pred: Any, types: list[str], timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"timed out waiting for {types}")


def command(conn: Any, cmd: int, *p: float) -> int:
    params = [*p, *([0.0] * (7 - len(p)))]
    conn.mav.command_long_send(1, 1, cmd, 0, *params)
    ack = wait_for(conn, lambda m: m.command == cmd, ["COMMAND_ACK"], 5.0)
    assert ack.target_system == 255 and ack.target_component == 190  # addressed to the sender
    return ack.result


def test_pymavlink_guided_flight_on_ardupilot(udp_port: int) -> None:
    proc, ready = start_mock("--flavor", "ardupilot", "--mavlink", f"udpout://127.0.0.1:{udp_port}",
                             "--speedup", str(SPEEDUP), "--ready-after", "3", "--sysid", "1",
                             "--param", "LAND_SPEED=150", "--param", "WPNAV_SPEED_UP=500")
    assert ready == f"sitl_mock: ready sysid=1 flavor=ardupilot links=udpout://127.0.0.1:{udp_port}"
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{udp_port}", source_system=255,
                                      source_component=190, dialect="ardupilotmega")
    try:
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == 2
        # ArduCopter streams nothing but HEARTBEAT until asked (reference trace)
        seen = set()
        t_end = time.monotonic() + 0.25  # 2.5 s sim
        while time.monotonic() < t_end:
            m = conn.recv_match(blocking=True, timeout=0.05)
            if m is not None:
                seen.add(m.get_type())
        assert "GLOBAL_POSITION_INT" not in seen and "HEARTBEAT" in seen
        conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1)
        wait_for(conn, lambda m: True, ["GLOBAL_POSITION_INT"], 5.0)

        assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED  # GUIDED
        # arming fails until the position estimate is ready, then succeeds
        deadline = time.monotonic() + 10
        while command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mavlink.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, "never became ready to arm"
            time.sleep(0.05)
        assert command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 10.0) == mavlink.MAV_RESULT_ACCEPTED
        wait_for(conn, lambda m: m.relative_alt > 9700, ["GLOBAL_POSITION_INT"], 10.0)
        hb = wait_for(conn, lambda m: m.get_srcSystem() == 1, ["HEARTBEAT"], 3.0)
        assert (hb.base_mode, hb.custom_mode) == (217, 4)  # armed GUIDED as in the reference trace

        # one position target holds indefinitely; it is echoed as POSITION_TARGET_LOCAL_NED
        conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                    20.0, 0.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0)
        echo = wait_for(conn, lambda m: True, ["POSITION_TARGET_LOCAL_NED"], 3.0)
        assert (echo.x, echo.y, echo.z) == (20.0, 0.0, -10.0)
        pos = wait_for(conn, lambda m: math.dist((m.x, m.y, m.z), (20.0, 0.0, -10.0)) < 0.3,
                       ["LOCAL_POSITION_NED"], 15.0)
        assert abs(pos.x - 20.0) < 0.3

        assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 9) == mavlink.MAV_RESULT_ACCEPTED  # LAND
        hb = wait_for(conn, lambda m: m.get_srcSystem() == 1 and not m.base_mode & 128, ["HEARTBEAT"], 20.0)
        assert hb.custom_mode == 9  # disarmed after touchdown, still in LAND
        assert hb.base_mode == 89  # disarmed in LAND, as observed on ArduCopter
        gp = wait_for(conn, lambda m: True, ["GLOBAL_POSITION_INT"], 3.0)
        assert abs(gp.relative_alt) < 50  # on the ground (mm)
    finally:
        conn.close()
        rc = stop_mock(proc)
    assert rc == 0  # clean exit on SIGTERM


def test_cli_rejects_bad_options() -> None:
    for args, needle in ((["--param", "NOPE=1"], "NOPE"), (["--mavlink", "bogus://x"], "bogus"),
                         (["--flavor", "ardupilot", "--param", "GUID_TIMEOUT=99"], "GUID_TIMEOUT")):
        r = subprocess.run([sys.executable, "-m", "sitl_mock", *args], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2, r.stderr
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_exits_cleanly_on_signal(sig: int, udp_port: int) -> None:
    proc, ready = start_mock("--mavlink", f"udpin://127.0.0.1:{udp_port}")
    assert ready.startswith("sitl_mock: ready sysid=1 flavor=px4 links=udpin://127.0.0.1:")
    proc.send_signal(sig)
    assert proc.wait(10) == 0


def test_uav_vlc_sitl_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli import main

    rc = main(["sitl", "--flavor", "ardupilot", "--mavlink", "udpin://127.0.0.1:0", "--speedup", "20",
               "--duration", "1"])
    out = capsys.readouterr().out
    assert rc == 0 and out.startswith("sitl_mock: ready sysid=1 flavor=ardupilot links=udpin://127.0.0.1:")


def test_cli_lists_parameters() -> None:
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--flavor", "px4", "--list-params"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert "COM_OF_LOSS_T" in names and "COM_OBL_RC_ACT" in names and "GUID_TIMEOUT" not in names
