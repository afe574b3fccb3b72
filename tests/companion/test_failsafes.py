"""Failsafes in flight against the mock: link cut, pilot takeover, low battery, broker down,
a broken MQTT report stream."""

import asyncio
import dataclasses
import json
import math
import threading
import time

import numpy as np
import pytest

from companion.config import MqttConfig
from companion.mqtt import MqttTelemetry
from companion.tlog import read_tlog
from companion.users import ReportStore
from companion.vehicle import ARDUPILOT, PX4

from .conftest import free_port
from .flights import assert_within_limits, fly, stall, wait_slot

pytestmark = pytest.mark.integration


def _events(comp, kind):
    return [e for e in comp.events if e["event"] == kind]


@pytest.mark.parametrize(("flavor", "mock_params"), [
    ("ardupilot", []),  # GUIDED holds a position target without a stream: still ours after the cut
    pytest.param("px4", ["--param", "COM_OF_LOSS_T=10"], marks=pytest.mark.slow),  # loss timeout > cut
])
async def test_link_cut_5s_then_resume(tmp_path, flavor, mock_params):
    # The mission starts ~10-12 sim s after the mock boots (ready 3 s, climb 15 m, pre-stream);
    # a 5 s drop at 16 s falls into the mission's slots.
    result, comp, _ = await fly(tmp_path, flavor=flavor, slots=10,
                                mock_args=["--fault-link-drop", "16:5", *mock_params])
    lost = _events(comp, "link_lost")
    assert len(lost) == 1 and _events(comp, "link_restored") and _events(comp, "resumed")
    assert result.summary["failsafes"]["link_lost"] == 1
    # stopped within the 3 s heartbeat timeout: no setpoint of ours reached the tlog while paused
    t_lost, t_back = lost[0]["wall_unix_s"], _events(comp, "link_restored")[0]["wall_unix_s"]
    sent = [t / 1e6 for t, m in read_tlog(tmp_path / "flight.tlog")
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and t_lost + 0.05 < t / 1e6 < t_back - 0.05]
    assert sent == []
    assert result.ok and result.home_error_m < 1.0
    # The slot the cut began in has little telemetry. During the cut the autopilot keeps its
    # last setpoint, velocity feed-forward included (PX4 with COM_OF_LOSS_T > cut), so it
    # may drift up to v_ff / position gain (~1.5 m here) past it: box checked with 2 m slack.
    assert_within_limits(comp, gaps=1, box_tol_m=2.0)


async def test_link_cut_px4_takes_its_offboard_loss_action_and_we_do_not_resume(tmp_path):
    # Default COM_OF_LOSS_T = 1 s < 5 s cut: PX4 leaves OFFBOARD (COM_OBL_RC_ACT=5 -> hold).
    # The companion must not resume; the pilot (GCS here) hands control back later.
    async def during(comp, gcs):
        async with asyncio.timeout(60):
            while not _events(comp, "mode_lost_during_link_loss"):
                await asyncio.sleep(0.05)
        assert comp.state.mode_name == "AUTO.LOITER"
        await asyncio.sleep(0.5)
        assert not _events(comp, "resumed")
        await gcs.switch_to(PX4.offboard_mode)

    result, comp, _ = await fly(tmp_path, flavor="px4", slots=8, gcs=True, during=during,
                                mock_args=["--fault-link-drop", "16:5", "--param", "COM_OBL_RC_ACT=5"])
    assert _events(comp, "link_lost") and _events(comp, "mode_lost_during_link_loss")
    assert _events(comp, "resumed")  # only after the pilot switched back to OFFBOARD
    assert result.ok and result.home_error_m < 1.0


@pytest.mark.parametrize("flavor", ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)])
async def test_pilot_takeover_stops_commands_until_asked_again(tmp_path, flavor):
    fl = PX4 if flavor == "px4" else ARDUPILOT
    marks = {}

    async def during(comp, gcs):
        await wait_slot(comp, 2)
        marks["take"] = time.time()
        await gcs.switch_to(3 << 16 if flavor == "px4" else 5)
        async with asyncio.timeout(20):
            while not _events(comp, "pilot_takeover"):
                await asyncio.sleep(0.02)
        await asyncio.sleep(3.0 / 8)  # 3 sim s with the pilot
        marks["back"] = time.time()
        await gcs.switch_to(fl.offboard_mode)

    result, comp, _ = await fly(tmp_path, flavor=flavor, slots=6, gcs=True, during=during)
    assert _events(comp, "pilot_takeover") and _events(comp, "resumed")
    assert comp.state.mode_changes >= 2
    # never fights the pilot: no mode command of ours while the pilot had control
    t0, t1 = _events(comp, "pilot_takeover")[0]["wall_unix_s"], _events(comp, "resumed")[0]["wall_unix_s"]
    ours = [(t / 1e6, m) for t, m in read_tlog(tmp_path / "flight.tlog")
            if m.get_srcComponent() == 191 and t0 < t / 1e6 < t1]
    assert not [m for _, m in ours if m.get_type() == "COMMAND_LONG"]
    sp = [m for _, m in ours if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    if flavor == "ardupilot":
        assert sp == []  # nothing at all
    else:
        # PX4: only the keep-alive at the vehicle's own position (ignored outside OFFBOARD)
        assert all(abs(m.vx) + abs(m.vy) + abs(m.vz) == 0 for m in sp)
    assert result.mission_complete and result.ok and result.home_error_m < 1.0


async def test_px4_offboard_loss_on_the_ground_restarts_the_takeoff(tmp_path, monkeypatch):
    # One stall of the companion (1.6 mission s > COM_OF_LOSS_T = 1 s) right after arming: PX4 drops OFFBOARD on the ground (and would disarm 10 s later).
    # The take-off starts over instead of waiting out its 60 s timeout on the ground.
    from companion import takeoff

    arm, stalled = takeoff.arm_until_ready, []

    async def arm_then_stall(comp, deadline):
        await arm(comp, deadline)
        if not stalled:
            stalled.append(True)
            stall(1.6)  # no setpoints for 1.6 mission s

    monkeypatch.setattr(takeoff, "arm_until_ready", arm_then_stall)
    result, comp, _ = await fly(tmp_path, flavor="px4", slots=3)
    assert len(_events(comp, "takeoff_restarted")) == 1
    assert result.mission_complete and result.ok and result.home_error_m < 1.0


@pytest.mark.parametrize("flavor", [pytest.param("px4", marks=pytest.mark.slow), "ardupilot"])
async def test_low_battery_returns_home_now(tmp_path, flavor):
    result, comp, _ = await fly(tmp_path, flavor=flavor, slots=30, cfg={"mission": {"low_battery_pct": 29.0}},
                                mock_args=["--battery-start-pct", "30"])
    lb = _events(comp, "low_battery")
    assert len(lb) == 1 and result.summary["failsafes"]["low_battery"] == 1
    assert result.slots < 30 and not result.mission_complete  # cut short
    assert result.disarmed and result.home_error_m < 1.0  # but home and safe


async def test_broker_down_for_the_whole_flight(tmp_path):
    port = free_port()  # nothing listens here
    mq = MqttTelemetry(MqttConfig(enabled=True, port=port, queue_size=32, reconnect_backoff_min_s=0.1,
                                  reconnect_backoff_max_s=0.5), sysid=1)
    result, comp, _ = await fly(tmp_path, flavor="px4", slots=6, mqtt=mq)
    assert result.ok and result.home_error_m < 1.0
    m = result.summary["mqtt"]
    assert m["connects"] == 0 and m["connect_failures"] >= 2 and m["published"] == 0
    assert m["dropped"] > 0  # bounded queue, not an ever-growing one
    # the stream never waited for the broker: no pause between setpoints beyond one 20 Hz
    # period (mission time, lock-step; the 0.5 ms is float rounding of the tick times)
    assert max(comp.stream.intervals_s) <= 1.0 / 20 + 5e-4


async def test_broken_report_stream_is_dropped_not_fatal(tmp_path, broker):
    import aiomqtt

    from companion.app import build_params
    from companion.config import load

    params = build_params(load(None, {"mission": {"n_slots": 6}}))
    store = ReportStore(params)
    mq = MqttTelemetry(MqttConfig(enabled=True, port=broker.port), sysid=1, on_report=store.ingest)
    k = params.comm.n_users
    rng = np.random.default_rng(0)

    async def during(comp, gcs):
        async with aiomqtt.Client("127.0.0.1", broker.port, identifier="users") as c:
            while True:
                now = time.time()
                bad = [b"\x00\x01garbage", b"{", b'{"user": 0, "t": %f, "pos_m": [NaN, 1, 0]}' % now,
                       json.dumps({"user": 1, "t": now, "pos_m": [1e300, 0, 0]}).encode(),
                       json.dumps({"user": 2, "t": now, "csi": [1e9] * params.led.n_leds}).encode(),
                       json.dumps({"user": 99, "t": now, "pos_m": [0, 0, 0]}).encode(),
                       json.dumps({"user": 3, "t": now - 3600, "pos_m": [0, 0, 0]}).encode(),
                       bytes(rng.integers(0, 256, 64, dtype=np.uint8))]
                for b in bad:
                    await c.publish("uavvlc/1/reports", b)
                for u in range(k):
                    await c.publish("uavvlc/1/reports", json.dumps(
                        {"user": u, "t": now, "pos_m": [3.0 * u, 5.0, 0.0]}).encode())
                await asyncio.sleep(0.05)

    result, comp, _ = await fly(tmp_path, flavor="px4", slots=6, users=store, mqtt=mq, during=during)
    assert result.ok and result.home_error_m < 1.0
    s = result.summary["user_reports"]
    assert s["accepted"] > 0
    for reason in ("malformed", "non_finite", "out_of_range", "bad_user", "stale"):
        assert s["dropped"].get(reason, 0) > 0, reason
    # the allocator saw the valid users: slots scored on the reported positions
    assert all(r["scored_on"] == "estimate" for r in comp.slot_records)
    assert any(r["user_pos_m"] is not None for r in comp.slot_records)
    assert all(math.isfinite(r["p_tot_w"]) for r in comp.slot_records)


class _FaultyAllocator:
    """Test double around the greedy allocator: raises, overruns, returns NaN on given calls."""

    name = "faulty"

    def __init__(self, params):
        from vlc.alloc.baselines import GreedyAllocator

        self.inner = GreedyAllocator(params)
        self.calls = 0
        # set by the test once the companion has given up on call 3 (its budget ran out)
        self.overrun_seen = threading.Event()

    def decide(self, obs):
        self.calls += 1
        if self.calls == 2:
            raise RuntimeError("policy crashed")
        if self.calls == 3:
            # overrun of the slot budget: still computing when the budget ends, however fast
            # or loaded the machine (a fixed sleep can finish in time on a starved event loop)
            assert self.overrun_seen.wait(30.0), "the companion never gave up on this call"
        a = self.inner.decide(obs)
        if self.calls == 4:
            return dataclasses.replace(a, precoder_a=np.full_like(a.precoder_a, np.nan))
        return dataclasses.replace(a, source="faulty")


class _FaultyPlanner:
    def __init__(self, inner):
        self.inner = inner
        self.calls = 0

    def plan(self, *args, **kwargs):
        self.calls += 1
        if self.calls == 2:
            from planner import PlannerError

            raise PlannerError("Infeasible_Problem_Detected", {})
        return self.inner.plan(*args, **kwargs)


async def test_allocator_and_planner_failures_fall_back(tmp_path, monkeypatch):
    from . import flights as fl

    real_build = fl.build_planner
    box = {}

    def faulty_build(*a, **k):
        box["planner"] = _FaultyPlanner(real_build(*a, **k))
        return box["planner"]

    monkeypatch.setattr(fl, "build_planner", faulty_build)
    real_load = fl.load_policy

    def faulty_load(spec, params):
        if spec == "faulty":
            box["allocator"] = _FaultyAllocator(params)
            return box["allocator"], ""
        return real_load(spec, params)

    async def release_after_overrun(comp, _gcs):
        while not comp.slots.decider.fallbacks.get("overrun"):
            await asyncio.sleep(0.005)
        box["allocator"].overrun_seen.set()

    monkeypatch.setattr(fl, "load_policy", faulty_load)
    # wall time: in lock-step computing takes no mission time, so nothing could overrun
    result, comp, _ = await fly(tmp_path, flavor="px4", slots=7, policy="faulty", during=release_after_overrun,
                                cfg={"mission": {"slot_budget_ms": 150.0}}, lockstep=False)
    assert result.ok and result.home_error_m < 1.0
    fb = [r["fallback"] for r in comp.slot_records]
    assert fb[1].startswith("error: RuntimeError") and fb[2] == "overrun"
    assert fb[3].startswith("invalid") or fb[3] == "busy"  # busy: the overrun call still running
    assert all(r["allocator"] == "greedy" for r, f in zip(comp.slot_records, fb, strict=True) if f)
    assert all(r["allocator"] == "faulty" for r, f in zip(comp.slot_records, fb, strict=True) if not f)
    assert {"error", "overrun"} <= set(result.summary["allocator_fallbacks"])
    pf = _events(comp, "planner_failure")
    # the injected failure; on a loaded machine a late solve may add a time-out (also a hold),
    # before it too (this flight is on wall time)
    assert any("Infeasible" in e["status"] for e in pf), pf
    assert all("Infeasible" in e["status"] or e["status"] in ("timeout", "busy") for e in pf)
    assert_within_limits(comp)  # the hold brakes within the planner's own limit


async def test_without_auto_arm_waits_for_the_pilot(tmp_path):
    # ArduPilot: the pilot (GCS here) arms and takes off, then flies LOITER; only then does the
    # companion pre-stream and ask for GUIDED, once. It never arms by itself.
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    async def during(comp, gcs):
        async with asyncio.timeout(30):
            while str(comp.phase) != "wait_pilot":
                await asyncio.sleep(0.02)
        await asyncio.sleep(2.0 / 8)  # 2 sim s: the companion must not arm meanwhile
        assert not gcs.state.armed
        await gcs.switch_to(ARDUPILOT.offboard_mode)
        while True:  # arm (refused until the mock is ready), then take off
            gcs.link.send(gcs.link.mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                                           0, 1, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(0.1)
            if gcs.state.armed:
                break
        gcs.link.send(gcs.link.mav.command_long_encode(1, 1, mavlink2.MAV_CMD_NAV_TAKEOFF, 0,
                                                       0, 0, 0, 0, 0, 0, 8.0))
        while gcs.state.pos_m[2] < 7.5:
            await asyncio.sleep(0.02)
        await gcs.switch_to(5)  # LOITER: the pilot flies; the companion takes over from here

    result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=4, gcs=True, during=during,
                                cfg={"mission": {"auto_arm": False}})
    assert result.ok and result.home_error_m < 1.0
    ours = [m for _, m in read_tlog(tmp_path / "flight.tlog")
            if m.get_srcComponent() == 191 and m.get_type() == "COMMAND_LONG"]
    assert not [m for m in ours if m.command in (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                                 mavlink2.MAV_CMD_NAV_TAKEOFF) and m.param1 == 1]
    assert _events(comp, "waiting_for_pilot") and _events(comp, "entered_mode")


async def test_px4_offboard_lost_to_our_own_stall_is_taken_back(tmp_path, monkeypatch):
    # One stall of the companion's event loop mid-mission: 1.6 mission s without setpoints
    # > COM_OF_LOSS_T (1 s): PX4 leaves OFFBOARD for COM_OBL_RC_ACT (POSCTL). No
    # pilot did that: the companion asks for OFFBOARD again and finishes the mission.
    from companion.slots import SlotLoop

    step, stalled = SlotLoop.step, []

    async def step_then_stall(self, slot, *a, **k):
        rec = await step(self, slot, *a, **k)
        if slot == 2 and not stalled:
            stalled.append(True)
            stall(1.6)
        return rec

    monkeypatch.setattr(SlotLoop, "step", step_then_stall)
    result, comp, _ = await fly(tmp_path, flavor="px4", slots=6)
    assert stalled
    assert _events(comp, "mode_lost_to_own_stall") and not _events(comp, "pilot_takeover")
    assert _events(comp, "mode_retaken_after_own_stall") and _events(comp, "resumed")
    assert result.mission_complete and result.ok and result.home_error_m < 1.0


@pytest.mark.parametrize("where", ["stage", "background"])
async def test_an_internal_error_hands_the_vehicle_to_rtl(tmp_path, monkeypatch, where):
    """A bug mid-mission (in the slot loop, or in the supervisor's background task) never
    ends the companion with the vehicle in the air: the last word hands it to the
    autopilot's RTL, seen in the vehicle's own telemetry by the ground station, which then
    lands it at home (issue 21, the invariant)."""
    from companion.slots import SlotLoop
    from companion.supervisor import Supervisor

    step, decide = SlotLoop.step, Supervisor.decide

    async def buggy_step(self, slot, *a, **k):
        if where == "stage" and slot == 2:
            raise RuntimeError("a bug in the slot loop")
        return await step(self, slot, *a, **k)

    in_mission = []

    def buggy_decide(self, w):  # the supervisor decides every 0.1 mission s: ~3 s into the mission
        if where == "background" and w.phase == "mission":
            in_mission.append(1)
            if len(in_mission) >= 30:
                raise ZeroDivisionError("a bug in the supervisor")
        return decide(self, w)

    monkeypatch.setattr(SlotLoop, "step", buggy_step)
    monkeypatch.setattr(Supervisor, "decide", buggy_decide)
    seen = []

    async def watch(comp, gcs):
        seen.append(gcs)  # its heartbeats' modes (Gcs.modes), as the vehicle says them

    result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=6, gcs=True, during=watch)
    s = result.summary
    assert s["abort_reason"].startswith("internal error: "), s["abort_reason"]
    assert s["handed_over"]["action"] == "handed_over" and s["handed_over"]["mode"] == "RTL"
    assert seen[0].modes[-1] == ARDUPILOT.rtl_mode  # the vehicle itself says RTL
    assert next(e for e in comp.events if e["event"] == "aborted")["internal"] is True
