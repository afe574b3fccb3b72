"""Helpers for the mock-autopilot tests: an in-process MAVLink client on a memory link."""

from __future__ import annotations

import math
import socket
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import MockAutopilot, MockConfig

NAN = math.nan


class MemClient:
    """A pymavlink-codec client (255/190) attached to a mock's memory link."""

    def __init__(self, mock: MockAutopilot, link: Any, sysid: int = 255, compid: int = 190) -> None:
        self.mock = mock
        self.link = link
        self.enc = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.dec = mavlink.MAVLink(None)
        self.dec.robust_parsing = True
        self.received: list[Any] = []

    def write(self, data: bytes) -> None:  # file interface for the encoder
        self.link.feed(data)

    def send(self, msg: Any) -> None:
        self.enc.send(msg)

    def poll(self) -> list[Any]:
        """Decode everything the mock sent since the last poll."""
        msgs = self.dec.parse_buffer(self.link.drain()) or []
        msgs = [m for m in msgs if m.get_msgId() >= 0]
        self.received.extend(msgs)
        return msgs

    def of_type(self, name: str) -> list[Any]:
        self.poll()
        return [m for m in self.received if m.get_type() == name]

    def last(self, name: str) -> Any:
        ms = self.of_type(name)
        return ms[-1] if ms else None

    def command(self, cmd: int, *params: float, confirmation: int = 0) -> Any:
        """Send COMMAND_LONG and return its COMMAND_ACK (the mock answers synchronously)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.poll()
        self.send(mavlink.MAVLink_command_long_message(self.mock.config.sysid, 1, cmd, confirmation, *p))
        acks = [m for m in self.poll() if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert acks, f"no COMMAND_ACK for command {cmd}"
        return acks[-1]

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def setpoint_pos(self, n: float, e: float, d: float, frame: int = mavlink.MAV_FRAME_LOCAL_NED) -> None:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, self.mock.config.sysid, 1, frame, 0b110111111000, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0))

    def setpoint_vel(self, vn: float, ve: float, vd: float) -> None:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, self.mock.config.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, vn, ve, vd,
            0, 0, 0, 0, 0))


async def make_mock(flavor: str = "px4", **kw: Any) -> tuple[MockAutopilot, MemClient]:
    faults = kw.pop("faults", None)
    cfg = MockConfig(flavor=flavor, links=("memory",), step_mode=True, **kw)
    mock = MockAutopilot(cfg, faults)
    await mock.start()
    return mock, MemClient(mock, mock.links[0])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()
