"""Helpers: fly the companion (in-process) against the mock autopilot (its own process)."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion import config as cfgmod
from companion.app import build_params, build_planner, load_policy
from companion.clock import Clock
from companion.demo import MockProcess, mock_argv
from companion.leds import SimulationLedDriver
from companion.link import MavlinkLink
from companion.lockstep import LockstepLoop
from companion.mission import Companion, FlightResult
from companion.tasks import stop_tasks
from companion.users import SimulatedUsers
from companion.vehicle import VehicleState
from vlc.alloc.baselines import GreedyAllocator

SPEEDUP = 8.0  # high, to keep CI short; all timeouts scale with it


class Gcs:
    """A second client of the mock (a ground station / the pilot's radio): watches and commands.
    Sends no heartbeat (so it does not keep the mock's GCS-loss failsafe quiet)."""

    def __init__(self, url: str, speedup: float = SPEEDUP, vehicle_clock: bool = False) -> None:
        self.link = MavlinkLink(url, system_id=255, component_id=190)
        if vehicle_clock:
            # watching a lock-step mission from outside it: the vehicle's time runs as fast as
            # the machine computes, so telemetry is checked on the vehicle's own clock (the
            # newest time_boot_ms heard)
            self._vehicle_t = 0.0
            self.link.add_listener(self._vehicle_time)
            self.state = VehicleState(clock=lambda: self._vehicle_t)
        else:
            # the vehicle's time runs ``speedup`` x wall: telemetry is checked on that clock
            self.state = VehicleState(clock=Clock(speedup).now)
        self.link.add_listener(self.state.on_message)
        self.modes: list[int] = []
        self.link.add_listener(lambda m: self.modes.append(m.custom_mode)
                               if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 else None)

    def _vehicle_time(self, m: Any) -> None:
        t = getattr(m, "time_boot_ms", None)
        if isinstance(t, int) and m.get_srcComponent() == 1:
            self._vehicle_t = max(self._vehicle_t, t / 1000.0)

    async def open(self) -> None:
        await self.link.open()
        # udpout: the mock answers whoever spoke last, so say something once.
        self.link.send(self.link.mav.request_data_stream_encode(1, 1, 0, 1, 1))

    async def set_mode(self, custom_mode: int) -> None:
        base, p2, p3 = self.state.flavor.set_mode_params(custom_mode)
        self.link.send(self.link.mav.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0,
                                                         base, p2, p3, 0, 0, 0, 0))

    async def switch_to(self, custom_mode: int, timeout_s: float = 20.0) -> None:
        """Like a pilot on the mode switch: ask until the vehicle's heartbeat shows the mode
        (PX4 refuses OFFBOARD while it does not count a setpoint stream as established,
        e.g. right after a stall of the companion's stream)."""
        fl = self.state.flavor
        async with asyncio.timeout(timeout_s):
            while fl.mode_key(self.state.custom_mode) != fl.mode_key(custom_mode):
                await self.set_mode(custom_mode)
                self.state.heartbeat_event.clear()
                with contextlib.suppress(TimeoutError):  # the next heartbeat, or ask again
                    async with asyncio.timeout(0.3):
                        await self.state.heartbeat_event.wait()

    def close(self) -> None:
        self.link.close()


async def fly(out: Path, *, flavor: str = "px4", link: str = "udp", slots: int = 5,
              speedup: float = SPEEDUP, mock_args: list[str] | None = None,
              cfg: dict[str, dict[str, Any]] | None = None, policy: str = "greedy",
              during: Any = None, mqtt: Any = None, users: Any = None,
              gcs: bool = False, lockstep: bool = True, mock_lockstep: bool | None = None,
              via: Any = None, on_mock: Any = None,
              motion_presets: bool = True) -> tuple[FlightResult, Companion, MockProcess]:
    """One flight; ``during(comp, gcs)`` runs concurrently (fault injection).

    ``lockstep`` (the default): mission time in lock-step with the mock (companion.lockstep),
    so the flight does not depend on how the machine schedules the two processes; ``speedup``
    then plays no part (the mock runs at SPEEDUP once lock-step has ended). ``lockstep=False``
    for what only wall time shows (a stalled event loop, a broker in real time).
    ``mock_lockstep``: the mock's own --lockstep (default: as ``lockstep``); ``via``: an
    ``async (mock_url) -> url`` that puts something between them (a proxy); ``on_mock(mock)``:
    the mock's process once started (to freeze it). ``motion_presets=False``: the mock's
    ArduCopter keeps its own defaults where ``mock_args`` sets nothing."""
    mock_speedup = speedup
    if lockstep:
        speedup = 1.0
        mock_speedup = SPEEDUP
    mock_ls = lockstep if mock_lockstep is None else mock_lockstep
    # ready to arm sooner (shorter tests); ArduCopter's motion parameters as docs/deploy.md
    # sets them (the companion's setpoint guard assumes them, [safety] ap_* defaults); a
    # test's own --param comes later and wins
    deploy = [] if flavor != "ardupilot" or not motion_presets else [
        a for k, v in (("GUID_TIMEOUT", 0.1), ("PSC_JERK_XY", 10), ("WPNAV_ACCEL", 350), ("WPNAV_ACCEL_Z", 250),
                             ("PSC_ANGLE_MAX", 25))
        for a in ("--param", f"{k}={v}")]
    extra = ["--ready-after", "0.5", *deploy, *(["--lockstep"] if mock_ls else []), *(mock_args or [])]
    if gcs:
        extra += ["--mavlink", "udpin://127.0.0.1:0"]
    mock = MockProcess(mock_argv(flavor, mock_speedup, link, extra), out / "mock.log")
    # The flight tests set the autopilot parameters they exercise (failsafes with PX4's
    # default offboard-loss action, ...): the companion's parameter check only warns here and
    # its guard flies with the values read (tests/companion/test_apparams.py: the refusal).
    over: dict[str, dict[str, Any]] = {"mission": {"n_slots": slots, "policy": policy, "auto_arm": True},
                                       "safety": {"param_check": "warn"}}
    for k, v in (cfg or {}).items():
        over.setdefault(k, {}).update(v)
    c = cfgmod.load(None, over)
    params = build_params(c)
    allocator, _ = load_policy(c.mission.policy, params)
    planner = build_planner(params, c.mission.planner_horizon_slots, c.mission.tracking_margin,
                            accel_margin=c.safety.accel_margin)
    g = None
    try:
        url = await mock.start(link)
        if on_mock is not None:
            on_mock(mock)
        if via is not None:
            url = await via(url)
        c = c.with_(link={"url": url, "connect_timeout_s": (cfg or {}).get("link", {}).get("connect_timeout_s", 60.0),
                          "lockstep": lockstep})
        comp = Companion(c, params, allocator=allocator, fallback=GreedyAllocator(params), planner=planner,
                         users=users or SimulatedUsers(params, seed=c.mission.seed),
                         leds=SimulationLedDriver(), out_dir=out, clock=Clock(speedup), mqtt=mqtt)
        side = None
        if gcs:
            udp = [u for u in mock.links if u.startswith("udpin://")]
            g = Gcs("udpout://" + udp[-1].removeprefix("udpin://"), mock_speedup, vehicle_clock=lockstep)
            await g.open()
        if during is not None:
            side = asyncio.create_task(during(comp, g))
        result = await comp.run()
        if side is not None:
            # Cancelled again until it has ended, within a bound: a side task looping over
            # aiomqtt's publish can lose one cancellation on Python 3.11 (companion.tasks).
            assert not await stop_tasks([side], timeout_s=10.0), "the side task did not stop"
            if not side.cancelled() and side.exception() is not None:
                raise side.exception()
    finally:
        if g is not None:
            g.close()
        await mock.stop()
    return result, comp, mock


def stall(seconds: float) -> None:
    """The companion's process stops for ``seconds`` of mission time (its event loop blocked):
    in lock-step, the loop's next step is that long (deterministic); on wall time, a blocking
    sleep of that much mission time at the tests' speed-up."""
    loop = asyncio.get_running_loop()
    if isinstance(loop, LockstepLoop) and not loop.free:
        loop.stall(seconds)
    else:
        time.sleep(seconds / SPEEDUP)


async def wall_sleep(seconds: float) -> None:
    """Sleep ``seconds`` of wall time, also on a lock-step loop whose mission time stands
    still (a frozen simulator): a timer thread wakes the loop. (Not a worker thread of the
    loop's executor, which would itself hold mission time still.)"""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[None] = loop.create_future()

    def wake() -> None:
        if not fut.done():
            fut.set_result(None)

    timer = threading.Timer(seconds, lambda: loop.call_soon_threadsafe(wake))
    timer.start()
    try:
        await fut
    finally:
        timer.cancel()


async def wait_slot(comp: Companion, slot: int, timeout_s: float = 60.0) -> None:
    async with asyncio.timeout(timeout_s):
        while comp.slot_index < slot:
            await asyncio.sleep(0.02)


def assert_within_limits(comp: Companion, gaps: int = 0, box_tol_m: float = 0.0) -> None:
    """Every logged slot within V_max, a_max and the box, from the vehicle's own telemetry.
    ``gaps``: slots allowed to lack telemetry (a cut link carries none); ``box_tol_m``: how
    far outside the box a slot may be (after a link cut, see test_failsafes)."""
    f = comp.params.flight
    assert comp.slot_records
    thin = [r for r in comp.slot_records if r["tel_samples"] < 5]
    assert len(thin) <= gaps, thin
    for r in comp.slot_records:
        if r in thin:
            continue
        assert r["max_speed_m_s"] <= f.v_max_m_s, r
        assert r["max_accel_m_s2"] <= f.a_max_m_s2, r
        if box_tol_m == 0.0:
            assert r["in_box"], r
        else:
            lo = np.asarray(f.box_min_m) - box_tol_m
            hi = np.asarray(f.box_max_m) + box_tol_m
            assert np.all(np.array([r["x_m"], r["y_m"], r["z_m"]]) >= lo), r
            assert np.all(np.array([r["x_m"], r["y_m"], r["z_m"]]) <= hi), r
        assert np.isfinite(r["sum_rate_bit_s_hz"])
