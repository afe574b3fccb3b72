"""Start-up identity and the tcpin link (issue 21, rows 9 and 10): with no target_system
configured the companion listens a short window and refuses, naming them, when more than one
system claims to be the autopilot, or follows the configured one; a tcpin client that sends
no autopilot heartbeat does not hold the link; refused clients are counted over the whole
run, across link re-openings. The flights check the vehicle's end from its own telemetry."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.fly import EXIT_NO_AUTOPILOT, exit_status
from companion.link import MavlinkLink
from companion.tlog import read_tlog

from .conftest import free_port
from .flights import fly, wait_slot, wall_sleep
from .hostile import ClockProxy
from .tcp_autopilot import FakeClient, TcpAutopilot

pytestmark = pytest.mark.integration


def _hb(sysid, compid):
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return bytes(enc.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 3).pack(enc))


async def _closed(reader):
    """The companion closed this connection (what it had sent before is read first)."""
    await asyncio.wait_for(reader.read(), 5.0)
    return reader.at_eof()


async def _until(cond, timeout_s=5.0):
    async with asyncio.timeout(timeout_s):
        while not cond():
            await asyncio.sleep(0.01)


def _never_armed(out):
    ours = [m for _, m in read_tlog(out / "flight.tlog") if m.get_srcComponent() == 191]
    return not [m for m in ours if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]


# --- the link: tcpin with several clients ------------------------------------------------
async def test_a_silent_first_client_does_not_hold_the_tcpin_link_and_refusals_survive_a_reopen():
    port = free_port()
    link = MavlinkLink(f"tcpin://127.0.0.1:{port}", system_id=1, component_id=191)
    link.peer_gate = lambda m: (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
    heard = []
    link.add_listener(lambda m: heard.append((m.get_srcSystem(), m.get_type())))
    async with link:
        rs, ws = await asyncio.open_connection("127.0.0.1", port)  # connects first, says nothing
        rh, wh = await asyncio.open_connection("127.0.0.1", port)  # says it is system 42
        wh.write(_hb(42, 1))
        ra, wa = await asyncio.open_connection("127.0.0.1", port)  # the autopilot, last
        link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
        for r in (rs, rh, ra):  # before one is the autopilot, all of them hear us
            assert (await asyncio.wait_for(r.read(12), 5.0))[0] == 0xFD
        wa.write(_hb(1, 1))
        await _until(lambda: (1, "HEARTBEAT") in heard)
        # the autopilot's connection is the link; the other two are closed and counted
        assert await _closed(rs) and await _closed(rh)
        assert link.refused_clients == 2 and (42, "HEARTBEAT") in heard
        rn, wn = await asyncio.open_connection("127.0.0.1", port)  # newer, while it lives: refused
        assert await _closed(rn) and link.refused_clients == 3
        # a link loss re-opens the transport: the count is the run's, not the transport's
        await link.reopen()
        assert link.refused_clients == 3
        _ra2, wa2 = await asyncio.open_connection("127.0.0.1", port)
        wa2.write(_hb(1, 1))
        await _until(lambda: heard.count((1, "HEARTBEAT")) == 2)
        rx, wx = await asyncio.open_connection("127.0.0.1", port)
        assert await _closed(rx) and link.refused_clients == 4
        for w in (ws, wh, wa, wn, wa2, wx):
            w.close()


# --- start-up identity, on the mock ----------------------------------------------------
async def test_two_systems_claiming_to_be_the_autopilot_are_refused_naming_them(tmp_path):
    """Row 9: a hostile proxy injects a PX4 heartbeat of system 42 after each of the mock's
    from the start. Before: the companion locked onto whichever came first. Now: refused in
    one line naming both, before anything is armed."""
    proxy = ClockProxy()
    proxy.impostor = (42, 1)
    try:
        result, comp, _ = await fly(tmp_path, flavor="px4", slots=2, via=proxy.start)
    finally:
        proxy.close()
    assert proxy.impostor_heartbeats >= 2
    assert exit_status(result) == EXIT_NO_AUTOPILOT and result.failed_stage == "startup"
    assert result.abort_reason.startswith("more than one system claims to be the autopilot on udpout://127.0.0.1:")
    assert "system 1 component 1 (PX4), system 42 component 1 (PX4); set link.target_system" in result.abort_reason
    assert not comp.state.armed and _never_armed(tmp_path)


async def test_the_configured_target_system_is_followed(tmp_path):
    proxy = ClockProxy()
    proxy.impostor = (42, 1)
    try:
        result, comp, _ = await fly(tmp_path, flavor="px4", slots=3, via=proxy.start,
                                    cfg={"link": {"target_system": 1}})
    finally:
        proxy.close()
    assert result.ok, result.summary["abort_reason"]
    assert result.summary["rejections"]["telemetry"]["other_system"] >= proxy.impostor_heartbeats - 1 > 0
    assert not comp.state.armed and np.linalg.norm(comp.state.pos_m - comp.state.home_enu_m) < 1.0


async def _via_tcp(mock_url, port, extra, bridges):
    """The companion listens on tcpin; ``extra`` clients connect first, then the autopilot."""
    async def connect():
        for c in extra:
            while True:
                try:
                    await c.start()
                    break
                except OSError:
                    await wall_sleep(0.05)
        b = TcpAutopilot(mock_url, port)
        bridges.append(b)
        await b.start()

    bridges.append(asyncio.ensure_future(connect()))
    return f"tcpin://127.0.0.1:{port}"


@pytest.mark.parametrize("target", [0, 1])
async def test_a_tcpin_client_before_the_autopilot(tmp_path, target):
    """Row 9: a client that claims to be system 42 connects before the autopilot (the mock,
    a TCP client here as ArduPilot's SITL with --serial0 tcpclient:). Without target_system:
    refused, naming both; with target_system 1: the autopilot is the link, the other client
    closed and counted, the mission flown and the vehicle landed."""
    port = free_port()
    fake = FakeClient(port, heartbeat_from=(42, 1))
    bridges: list = []
    try:
        result, comp, _ = await fly(tmp_path, flavor="px4", slots=3, via=lambda u: _via_tcp(u, port, [fake], bridges),
                                    cfg={"link": {"target_system": target}}, gcs=True)
    finally:
        fake.close()
        for b in bridges:
            b.cancel() if isinstance(b, asyncio.Future) else b.close()
    s = result.summary
    if target == 0:
        assert result.failed_stage == "startup" and not comp.state.armed and _never_armed(tmp_path)
        assert "system 1 component 1 (PX4), system 42 component 1 (PX4)" in result.abort_reason
    else:
        assert result.ok, s["abort_reason"]
        assert s["link"]["refused_clients"] >= 1 and fake.closed.is_set()
        assert not comp.state.armed and np.linalg.norm(comp.state.pos_m - comp.state.home_enu_m) < 1.0


async def test_a_silent_tcpin_client_before_the_autopilot_does_not_hold_the_link(tmp_path):
    port = free_port()
    silent = FakeClient(port)
    bridges: list = []
    try:
        result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=3,
                                    via=lambda u: _via_tcp(u, port, [silent], bridges))
    finally:
        silent.close()
        for b in bridges:
            b.cancel() if isinstance(b, asyncio.Future) else b.close()
    assert result.ok, result.summary["abort_reason"]
    assert result.summary["link"]["refused_clients"] == 1 and silent.closed.is_set()
    assert not comp.state.armed and np.linalg.norm(comp.state.pos_m - comp.state.home_enu_m) < 1.0


async def test_an_autopilot_reconnecting_while_its_old_connection_is_half_open(tmp_path):
    """Row 10, on wall time (a half-open connection carries nothing, not even the lock-step
    clock): the autopilot reconnects, its old connection left half open. The new one is
    refused while the old one looks alive, the link is lost (3 s), re-opened, the autopilot
    reconnects and the mission goes on to its end. Before: summary.json said refused_clients
    0 (the count was the re-opened transport's)."""
    port = free_port()
    bridges: list = []

    async def reconnect(comp, gcs):
        await wait_slot(comp, 2)
        b = next(x for x in bridges if isinstance(x, TcpAutopilot))
        await b.reconnect_leaving_half_open()

    try:
        result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=8, lockstep=False, speedup=4.0,
                                    via=lambda u: _via_tcp(u, port, [], bridges), during=reconnect, gcs=True)
    finally:
        for b in bridges:
            b.cancel() if isinstance(b, asyncio.Future) else b.close()
    s = result.summary
    assert result.ok, s["abort_reason"]
    assert s["link"]["refused_clients"] >= 1
    assert s["failsafes"].get("link_lost", 0) == 1
    kinds = [e["event"] for e in comp.events]
    assert kinds.index("link_lost") < kinds.index("link_reopened") < kinds.index("link_restored")
    json.dumps(s, default=str)
    assert not comp.state.armed and np.linalg.norm(comp.state.pos_m - comp.state.home_enu_m) < 1.0
