"""The lock-step clock under attack and bad luck (issue 21, rows 1-4): no other party on the
link moves mission time; lock-step against an ordinary autopilot is refused before anything
is armed; a wrong or stale answer, or the simulator's release after a freeze of the
companion, ends lock-step visibly and the vehicle goes to the autopilot's RTL, which lands
it. Every test checks the vehicle's end from its own telemetry on a second link."""

from __future__ import annotations

import asyncio
import json
import os
import signal

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.fly import EXIT_FAILED, EXIT_NO_AUTOPILOT, exit_status
from companion.records import read_journal
from companion.tlog import read_tlog
from companion.vehicle import PX4

from .flights import fly, wait_slot, wall_sleep
from .fly_process import fly_process
from .hostile import ClockProxy

pytestmark = pytest.mark.integration


def _home_error(state):
    return float(np.linalg.norm(state.pos_m - state.home_enu_m))


async def _landed(gcs, timeout_s=60.0):
    """The vehicle's own telemetry (the ground station's view): disarmed on the ground."""
    async with asyncio.timeout(timeout_s):
        while gcs.state.armed or gcs.state.landed_state != mavlink2.MAV_LANDED_STATE_ON_GROUND:
            await asyncio.sleep(0.05)


async def test_a_third_party_answering_while_the_simulator_is_frozen_moves_nothing(tmp_path):
    """Row 1: system 42 answers every TIMESYNC request with a well-formed lock-step answer
    while the simulator is frozen for 4 s (SIGSTOP). Before: the forged answers moved the
    mission clock (a false link loss, a hand-back time-out reached in ~20 s, exit 1, armed
    at 14 m). Now they are counted and ignored: mission time waits for the simulator."""
    proxy = ClockProxy()
    procs = []

    async def freeze(comp, gcs):
        await wait_slot(comp, 2)
        pid = procs[0].proc.pid
        proxy.forge_from = (42, 1)
        t_mission = comp.clock.now()
        os.kill(pid, signal.SIGSTOP)
        try:
            await wall_sleep(4.0)
            # frozen: the forged answers (one per request, resent every 0.5 s wall) moved nothing
            assert comp.clock.now() - t_mission < 0.05
        finally:
            os.kill(pid, signal.SIGCONT)
        await wall_sleep(0.5)
        proxy.forge_from = None

    try:
        result, comp, _ = await fly(tmp_path, flavor="px4", slots=6, gcs=True, via=proxy.start,
                                    on_mock=procs.append, during=freeze)
    finally:
        proxy.close()
    assert proxy.forged >= 4  # answered at least every resend of the 4 s
    s = result.summary
    assert result.ok, s["abort_reason"]
    assert s["lockstep_clock"]["refused"].get("other_source", 0) >= proxy.forged - 1
    assert s["lockstep_clock"]["ended"] is None
    assert not {"link_lost", "pilot_takeover", "handover_requested"} & set(s["failsafes"]), s["failsafes"]
    assert s["rejections"]["telemetry"].get("other_system", 0) >= proxy.forged - 1
    assert not comp.state.armed and _home_error(comp.state) < 1.0


async def test_lockstep_against_an_ordinary_autopilot_is_refused_before_arming(tmp_path):
    """Row 2: `[link] lockstep = true` against an autopilot that answers TIMESYNC as PX4 and
    ArduPilot do (the mock without --lockstep): before, the mission clock ran ~12x real time
    and left the vehicle armed; now the start-up ends with one line, nothing is armed."""
    result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=3, mock_lockstep=False, gcs=True)
    assert exit_status(result) == EXIT_NO_AUTOPILOT and result.failed_stage == "startup"
    assert result.abort_reason.startswith("lock-step ended: the autopilot answers TIMESYNC with its own "
                                          "clock (tc1 > 0)"), result.abort_reason
    assert "\n" not in result.abort_reason
    ls = result.summary["lockstep_clock"]
    assert ls["answers"] == 0 and ls["refused"]["not_lockstep"] >= 1 and ls["ended"]
    # the vehicle's own telemetry: never armed; and no arming command was ever sent
    assert not comp.state.armed
    ours = [m for _, m in read_tlog(tmp_path / "flight.tlog") if m.get_srcComponent() == 191]
    assert not [m for m in ours if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]
    kinds = [e["event"] for e in read_journal(tmp_path / "events.jsonl")]
    assert "lockstep_ended" in kinds


async def test_a_wrong_lockstep_answer_ends_lockstep_visibly_and_the_vehicle_lands(tmp_path):
    """Row 4: the simulator's answers come back with ts1 - 1000 from slot 2 on (inside the
    step asked for; 2^62 and the others: test_lockstep.py, Lockstep.gate). Before: ignored
    and not counted, after 20 s a log line only. Now: counted, lock-step ends at once (event
    and summary), the vehicle goes to the autopilot's RTL, which lands it at home."""
    proxy = ClockProxy()

    def fn(ts1):
        return ts1 - 1000

    async def during(comp, gcs):
        await wait_slot(comp, 2)
        proxy.rewrite_ts1 = fn
        await _landed(gcs)

    try:
        result, comp, _ = await fly(tmp_path, flavor="px4", slots=8, gcs=True, via=proxy.start, during=during)
    finally:
        proxy.close()
    s = result.summary
    ls = s["lockstep_clock"]
    assert ls["refused"] == {"wrong_ts1": 1} and "which was never requested" in ls["ended"]
    assert s["failsafes"]["lockstep_ended"] == 1 and s["failsafes"]["handover_requested"] == 1
    ev = [e for e in read_journal(tmp_path / "events.jsonl")]
    kinds = [e["event"] for e in ev]
    assert kinds.index("lockstep_ended") < kinds.index("handed_over") < kinds.index("landed")
    assert next(e for e in ev if e["event"] == "handed_over")["mode"] == "AUTO.RTL"
    assert exit_status(result) == EXIT_FAILED and not result.mission_complete
    assert result.disarmed and comp.state.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    assert _home_error(comp.state) < 1.5  # the autopilot's RTL came home


async def test_a_companion_frozen_longer_than_the_mocks_release_hands_over_to_rtl(tmp_path):
    """Row 3: the companion process stopped (SIGSTOP) for 7 s in lock-step, longer than the
    mock's 5 s release: the vehicle flew on alone (PX4's offboard loss) and the mock's time
    follows the wall clock. Before: the clock race left it armed in the air. Now the
    companion, back, gets an ordinary answer, ends lock-step, hands the vehicle to the
    autopilot's RTL (one line and events.jsonl) and waits until it has landed."""
    async with fly_process(tmp_path, "px4", capture=True) as f:
        await f.wait_slots(4)
        assert f.gcs.state.in_our_mode and f.gcs.state.armed
        os.kill(f.proc.pid, signal.SIGSTOP)
        await asyncio.sleep(7.0)
        os.kill(f.proc.pid, signal.SIGCONT)
        code = await f.wait_exit(90.0)
        stdout = f.proc.stdout.read().decode(errors="replace")
        await _landed(f.gcs, 30.0)
        assert f.gcs.state.flavor.is_mode(f.gcs.state.custom_mode, PX4.rtl_mode)
        assert _home_error(f.gcs.state) < 1.5
    assert code == EXIT_FAILED, stdout[-3000:]
    s = json.loads((f.out / "summary.json").read_text())
    assert "released lock-step" in s["lockstep_clock"]["ended"]
    assert s["handed_over"] is None  # landed before the end: nothing left to hand over
    kinds = [e["event"] for e in read_journal(f.out / "events.jsonl")]
    assert kinds.index("lockstep_ended") < kinds.index("handed_over") < kinds.index("landed")
    assert "the vehicle is handed to the autopilot's AUTO.RTL" in stdout
