"""The mock's lock-step mode: sim time moves only on the time master's TIMESYNC requests."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m

import sitl_mock.autopilot as ap_mod
from sitl_mock.autopilot import Faults, MockAutopilot, MockConfig


def _request(link, enc, t_s: float) -> None:  # type: ignore[no-untyped-def]
    link.feed(m.MAVLink_timesync_message(0, round(t_s * 1e9)).pack(enc))


def _messages(link) -> list:  # type: ignore[no-untyped-def]
    parser = m.MAVLink(None)
    return [x for x in (parser.parse_buffer(link.drain()) or [])]


async def _mock(faults: Faults | None = None) -> MockAutopilot:
    mock = MockAutopilot(MockConfig(flavor="px4", links=("memory", "memory"), lockstep=True,
                                    ready_after_s=0.5), faults)
    await mock.start()
    return mock


async def test_time_moves_only_on_the_masters_request() -> None:
    mock = await _mock()
    master, other = mock.links
    enc = m.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        await asyncio.sleep(0.3)
        assert mock.sim_time_s == 0.0  # no request, no time
        _request(master, enc, 1.0)
        # 1.0 s in whole physics steps of 20 ms (MockConfig.physics_dt_s): 50 of them
        assert abs(mock.sim_time_s - 1.0) < 1e-9
        out = _messages(master)
        ans = [x for x in out if x.get_type() == "TIMESYNC"]
        # the lock-step answer: tc1 = -(sim ns + 1) < 0, which no real autopilot sends (PX4 and
        # ArduPilot answer with their own clock, tc1 > 0): the lock-step announcement
        assert len(ans) == 1 and ans[0].ts1 == 1_000_000_000
        assert ans[0].tc1 == -(round(mock.sim_time_s * 1e9) + 1)
        assert out[-1].get_type() == "TIMESYNC"  # the answer comes after the step's telemetry
        assert sum(x.get_type() == "HEARTBEAT" for x in out) >= 1  # 1 Hz heartbeat within 1 s
        # another client's request is answered but moves nothing
        _request(other, enc, 5.0)
        assert abs(mock.sim_time_s - 1.0) < 1e-9
        other_ans = [x for x in _messages(other) if x.get_type() == "TIMESYNC"]
        assert [x.ts1 for x in other_ans] == [5_000_000_000]
        assert other_ans[0].tc1 == round(mock.sim_time_s * 1e9)  # an ordinary answer: tc1 > 0
        # 30 ms: one more step (the next boundary is 1.02 s; 1.04 s is beyond the target)
        _request(master, enc, 1.03)
        assert abs(mock.sim_time_s - 1.02) < 1e-9
    finally:
        await mock.stop()


async def test_a_link_fault_drops_telemetry_but_not_the_clock() -> None:
    mock = await _mock(Faults(link_drops=[(0.0, 100.0)]))
    master = mock.links[0]
    enc = m.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        _request(master, enc, 2.0)
        assert abs(mock.sim_time_s - 2.0) < 1e-9
        out = _messages(master)
        assert [x.get_type() for x in out] == ["TIMESYNC"]  # only the clock's answer got through
        assert mock.counters["tx_dropped_fault"] > 0
    finally:
        await mock.stop()


async def test_a_silent_master_hands_time_to_the_wall_clock(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(ap_mod, "LOCKSTEP_RELEASE_S", 0.2)
    mock = await _mock()
    master = mock.links[0]
    enc = m.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        _request(master, enc, 1.0)
        await asyncio.sleep(0.15)
        assert abs(mock.sim_time_s - 1.0) < 1e-9  # still in lock-step
        await asyncio.sleep(0.6)
        assert mock.lockstep_released and mock.sim_time_s > 1.1  # the wall clock runs it (1x)
        assert any("Lockstep released" in text for _, _, text in mock.statustexts)
        t = mock.sim_time_s
        _request(master, enc, 100.0)  # an ordinary time-sync request now: no jump
        assert mock.sim_time_s < t + 0.5
        ans = [x for x in _messages(master) if x.get_type() == "TIMESYNC"]
        assert ans and ans[-1].tc1 > 0  # no longer announced as lock-step
    finally:
        await mock.stop()


async def test_without_lockstep_the_answer_is_an_ordinary_one() -> None:
    """Without --lockstep the mock answers as a real autopilot (tc1 = its clock > 0) and never
    says lock-step, so the companion refuses lock-step against it."""
    mock = MockAutopilot(MockConfig(flavor="ardupilot", links=("memory",), step_mode=True))
    await mock.start()
    try:
        mock.step(0.5)
        enc = m.MAVLink(None, srcSystem=1, srcComponent=191)
        mock.links[0].drain()
        _request(mock.links[0], enc, 3.0)
        ans = [x for x in _messages(mock.links[0]) if x.get_type() == "TIMESYNC"]
        assert [(x.tc1, x.ts1) for x in ans] == [(500_000_000, 3_000_000_000)]
        assert mock.sim_time_s == pytest.approx(0.5)  # a request moves nothing
    finally:
        await mock.stop()


async def test_a_request_far_ahead_moves_sim_time_by_at_most_a_minute() -> None:
    mock = await _mock()
    try:
        _request(mock.links[0], m.MAVLink(None, srcSystem=1, srcComponent=191), 1e9)
        assert abs(mock.sim_time_s - 60.0) < 1e-6  # sitl_mock.commands.LOCKSTEP_MAX_STEP_S
    finally:
        await mock.stop()


async def test_only_the_time_master_steps_or_releases_the_clock() -> None:
    """The master is the first client that asked (its link and ids); another client on the
    same link gets ordinary answers and cannot move or release sim time; the master's
    request with ts1 < 0 releases lock-step (the companion ends it so)."""
    mock = await _mock()
    master = mock.links[0]
    companion = m.MAVLink(None, srcSystem=1, srcComponent=191)
    stranger = m.MAVLink(None, srcSystem=42, srcComponent=191)
    try:
        _request(master, companion, 1.0)
        _messages(master)
        _request(master, stranger, 30.0)  # same link, other ids: answered, moves nothing
        assert abs(mock.sim_time_s - 1.0) < 1e-9
        assert [x.tc1 > 0 for x in _messages(master) if x.get_type() == "TIMESYNC"] == [True]
        master.feed(m.MAVLink_timesync_message(0, -1).pack(stranger))
        assert not mock.lockstep_released
        master.feed(m.MAVLink_timesync_message(0, -1).pack(companion))
        assert mock.lockstep_released
        await asyncio.sleep(0.3)
        assert mock.sim_time_s > 1.1  # the wall clock runs it now
    finally:
        await mock.stop()
