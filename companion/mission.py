"""The companion process: one flight as a state machine of stages, with its supervisor.

One asyncio process; under a TaskGroup run the heartbeat, the setpoint stream, the
supervisor (failsafes), MQTT telemetry (optional) and the flight itself, which goes through
the stages of :mod:`companion.phases`::

    start-up (startup.py) -> take-off (takeoff.py) -> mission (slots.py) -> return -> land
                                                                  (landing.py)

The supervisor (:mod:`companion.supervisor`) only decides; :mod:`companion.failsafes`
carries its decisions out. A stop request (:meth:`Companion.request_stop`, SIGTERM/SIGINT in
``uav-vlc fly``) is a transition of the same machine: hold, then return and land (or hand
over), and a second request ends the flight the fast way. Every failsafe is an event in
``events.jsonl`` and counted in ``summary.json``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion import landing
from companion.autopilot import Autopilot, SetpointLimits
from companion.battery import BatteryMeter, limits_for
from companion.clock import Clock
from companion.config import CompanionConfig
from companion.errors import CompanionError
from companion.failsafes import Failsafes
from companion.ground import mission_info, publish_state
from companion.health import AutopilotHealth
from companion.leds import LedCommand, LedDriver
from companion.link import MavlinkLink, load_signing_key
from companion.phases import (
    ENDING,
    HANDED,
    INTERRUPTIBLE_BY_STOP,
    Outcome,
    Phase,
    Stage,
    next_stage,
)
from companion.records import Journal, log_failures, watch_logs
from companion.rejections import io_summary
from companion.safety import build_guards
from companion.setpoints import HoldTarget, RampTarget, SetpointStream
from companion.slot_record import FlightResult, summarize
from companion.slots import SlotLoop
from companion.startup import start_up
from companion.summary import flight_summary
from companion.takeoff import enter_our_mode, take_off
from companion.tasks import stop_tasks
from companion.tlog import TlogWriter
from companion.transitions import FILE as TRANSITIONS_FILE
from companion.transitions import TransitionJournal
from companion.transitions import flight_header as transition_header
from companion.vehicle import VehicleState
from companion.wind import WindEstimate

__all__ = ["Companion", "FlightResult", "Phase", "Stage", "summarize"]

log = logging.getLogger(__name__)


class Companion:
    """One flight. ``await Companion(...).run()`` -> :class:`FlightResult`.

    params: vlc SystemParams; allocator: the policy (``decide``); fallback: the greedy
    allocator; planner: ``plan(...) -> Trajectory``; users: a user source with
    ``channel(slot, uav_pos_m) -> SlotChannel``; leds: LED driver.
    """

    def __init__(self, cfg: CompanionConfig, params: Any, *, allocator: Any, fallback: Any,
                 planner: Any, users: Any, leds: LedDriver, out_dir: str | Path,
                 clock: Clock | None = None, on_slot: Callable[[dict[str, Any]], None] | None = None,
                 on_phase: Callable[[str], None] | None = None, mqtt: Any = None,
                 on_progress: Callable[[str], None] | None = None) -> None:
        self.cfg, self.params = cfg, params
        self.allocator, self.fallback, self.planner = allocator, fallback, planner
        self.users, self.leds, self.mqtt = users, leds, mqtt
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.clock = clock or Clock(1.0)
        self.on_slot, self.on_phase, self.on_progress = on_slot, on_phase, on_progress
        self.phase = Phase.CONNECTING
        self.stage = Stage.STARTUP
        self.n_slots = params.flight.n_slots
        self.home_m = np.asarray(params.flight.home_m, float)
        self.events: list[dict[str, Any]] = []
        self.failsafe_counts: dict[str, int] = {}
        self.slot_records: list[dict[str, Any]] = []  # on-disk rows (SlotRecord.row())
        self.alarm = asyncio.Event()  # wakes the flight out of its waits (supervisor, stop)
        self.paused = False  # the pilot has the vehicle (or our mode was lost)
        self.expect_mode_change = False  # we asked for a mode change ourselves
        self.link_ok = True
        self.low_battery = False
        self.stop_count = 0
        self.stop_reason = ""
        self.handover_reason = ""  # the flight cannot go on: the autopilot's RTL (request_handover)
        self.handover_stage = ""
        self.handed_over: dict[str, Any] | None = None  # what landing.secure did at the end
        self.slot_index = -1
        self.autopilot_params: Any = None  # companion.apparams.ParamReport, read at start-up
        self.state = VehicleState(target_system=cfg.link.target_system,
                                  target_component=cfg.link.target_component, clock=self.clock.now,
                                  auto_lock=False)  # start-up chooses (companion.startup)
        self.health = AutopilotHealth(self.state)
        # what the battery really delivers and the autopilot's wind estimate (own listeners)
        self.battery = BatteryMeter(self.clock.now, self.state.is_from_autopilot, limits=limits_for(params))
        self.wind = WindEstimate(self.clock.now, self.state.is_from_autopilot)
        self.transitions: TransitionJournal | None = None
        self.slots = SlotLoop(self)
        self.failsafes = Failsafes(self)
        self._stage_task: asyncio.Task[Outcome] | None = None
        self._handover_task: asyncio.Future[Any] | None = None

    @property
    def stop_requested(self) -> bool:
        return self.stop_count > 0

    # --- events ----------------------------------------------------------------------
    def event(self, kind: str, failsafe: bool = False, **detail: Any) -> None:
        rec = {"t_s": round(self.clock.now(), 3), "wall_unix_s": time.time(), "event": kind,
               "phase": str(self.phase), "slot": self.slot_index, **detail}
        if failsafe:
            rec["failsafe"] = True
        self.events.append(rec)
        self.events_journal.write(rec)
        if failsafe:
            self.failsafe_counts[kind] = self.failsafe_counts.get(kind, 0) + 1
            log.warning("failsafe %s %s", kind, detail or "")
        else:
            log.info("event %s %s", kind, detail or "")
        if self.mqtt is not None:
            self.mqtt.publish("event", rec)

    def progress(self, text: str) -> None:
        """A start-up progress line (console of ``fly`` / ``demo``, and the log)."""
        log.info("%s", text)
        if self.on_progress is not None:
            self.on_progress(text)

    def set_phase(self, p: Phase) -> None:
        if p != self.phase:
            self.phase = p
            self.event("phase", phase_new=str(p))
            if self.on_phase is not None:
                self.on_phase(str(p))

    async def wait_mission_time(self, dt_s: float) -> bool:
        """Sleep up to ``dt_s`` mission seconds; returns early (True) on an alarm."""
        self.alarm.clear()
        try:
            await self.clock.wait_for(self.alarm.wait(), dt_s)
            return True
        except TimeoutError:
            return False

    # --- run -------------------------------------------------------------------------
    async def run(self) -> FlightResult:
        cfg = self.cfg
        self.events_journal = Journal(self.out / "events.jsonl")
        self.slots_journal = Journal(self.out / "slots.jsonl")
        tlog = TlogWriter(self.out / "flight.tlog") if cfg.log.tlog else None
        key = load_signing_key(cfg.link.signing_key_file) if cfg.link.signing_key_file else None
        result = FlightResult()
        self.link = MavlinkLink(
            cfg.link.url, system_id=cfg.link.system_id or 1, component_id=cfg.link.component_id,
            tlog=tlog, signing_key=key, signing_link_id=cfg.link.signing_link_id,
            forward_url=cfg.link.forward_url,
            backoff_s=(cfg.link.reconnect_backoff_min_s, cfg.link.reconnect_backoff_max_s))
        self.link.add_listener(self.state.on_message)
        self.link.peer_gate = self.state.is_from_autopilot
        self.link.add_listener(self.health.on_message)
        self.link.add_listener(self.battery.on_message)
        self.link.add_listener(self.wind.on_message)
        self.transitions = TransitionJournal(self.out / TRANSITIONS_FILE, transition_header(self))
        self.ap = Autopilot(self.link, self.state, self.clock, command_timeout_s=cfg.link.command_timeout_s,
                            command_retries=cfg.link.command_retries)
        self.ap.limits = SetpointLimits.from_flight(self.params.flight)
        watch_logs([self.events_journal, self.slots_journal, self.transitions.journal, tlog],
                   lambda name, error: self.event("log_write_failed", file=name, error=error))
        guards = build_guards(cfg.safety, self.params.flight) if cfg.safety.guard else None
        self.stream = SetpointStream(self.ap, self.clock, cfg.mission.setpoint_rate_hz, guards)
        self.event("start", url=cfg.link.url, policy=getattr(self.allocator, "name", "?"),
                   speedup=self.clock.speedup, lockstep=cfg.link.lockstep, mission=mission_info(self))
        if self.mqtt is not None:  # for a ground view that subscribes later (retained)
            self.mqtt.publish("mission", mission_info(self), qos=1, retain=True)
        try:
            async with self.link:
                self.progress(f"link open: {cfg.link.url}")
                if cfg.link.lockstep:  # mission time from here on follows the simulator's steps
                    st = self.state
                    self.link.start_lockstep(
                        expect=lambda: (st.target_system, st.target_component) if st.target_system else None,
                        on_end=self.failsafes.lockstep_ended)
                    self.clock.restart()  # and starts at 0 with the simulator's
                background: list[asyncio.Task[Any]] = []
                try:
                    async with asyncio.TaskGroup() as tg:
                        background.append(tg.create_task(self.ap.heartbeat_loop()))
                        background.append(tg.create_task(self.stream.run()))
                        background.append(tg.create_task(self.failsafes.watch()))
                        if self.mqtt is not None:
                            background.append(tg.create_task(self.mqtt.run()))
                            background.append(tg.create_task(publish_state(self)))
                        main = tg.create_task(self._fly(result))
                        try:
                            await main
                        finally:
                            self.stream.pause()
                            if self.mqtt is not None:
                                await self.mqtt.close()
                            await stop_tasks([*background, *self.failsafes.tasks])
                except* CompanionError as eg:
                    exc = eg.exceptions[0]
                    result.abort_reason = str(exc)
                    result.failed_stage = str(self.stage)
                    self.event("aborted", reason=str(exc))
                    # a start-up failure is the command's one closing line, not an error trace
                    (log.info if self.stage is Stage.STARTUP else log.error)("%s", exc)
                except* Exception as eg:  # a bug: the flight still gets its end (below)
                    bug = eg.exceptions[0]
                    log.error("internal error in stage %s", self.stage, exc_info=bug)
                    result.abort_reason = result.abort_reason or f"internal error: {type(bug).__name__}: {bug}"
                    result.failed_stage = result.failed_stage or str(self.stage)
                    self.event("aborted", reason=result.abort_reason, internal=True)
                finally:
                    # the last word, whatever ended the flight: never an armed vehicle in the air
                    # with no one commanding it (companion.landing.secure)
                    self.handed_over = await landing.secure_end(self, result)
        finally:
            self.slots.close()
            with contextlib.suppress(CompanionError, OSError):
                await self.leds.apply(LedCommand.off(self.params.led.n_leds, self.params.comm.n_users))
            self.leds.close()
            if tlog is not None:
                tlog.close()
            self._finish(result)
        return result

    # --- the state machine -----------------------------------------------------------
    async def _fly(self, result: FlightResult) -> None:
        stages: dict[Stage, Callable[[FlightResult], Any]] = {
            Stage.STARTUP: lambda r: start_up(self),
            Stage.TAKEOFF: self._stage_takeoff,
            Stage.MISSION: self._stage_mission,
            Stage.RETURN: lambda r: landing.return_home(self),
            Stage.RTL: lambda r: landing.rtl(self, r),
            Stage.LAND: lambda r: landing.land(self, r),
            Stage.STOP: lambda r: landing.stop(self, r),
            Stage.FAST_END: lambda r: landing.fast_end(self, r),
        }
        stage = Stage.STARTUP
        while stage is not Stage.DONE:
            self.stage = stage
            if self.handover_reason and stage not in HANDED:
                outcome = Outcome.HAND_OVER
            elif self.stop_count >= 2 and stage is not Stage.FAST_END:
                outcome = Outcome.STOP_FAST
            elif self.stop_requested and stage not in ENDING:
                outcome = Outcome.STOP
            else:
                outcome = await self._run_stage(stages[stage](result))
            log.info("stage %s -> %s", stage, outcome)
            stage = next_stage(stage, outcome)
        if self.handover_reason:
            result.abort_reason = result.abort_reason or self.handover_reason
            result.failed_stage = result.failed_stage or self.handover_stage
        if self.stop_requested:
            result.stop_reason = self.stop_reason
            result.abort_reason = result.abort_reason or f"stopped by {self.stop_reason}"

    async def _run_stage(self, coro: Any) -> Outcome:
        """One stage as its own task, so that a stop request can interrupt it."""
        task: asyncio.Task[Outcome] = asyncio.ensure_future(coro)
        self._stage_task = task
        try:
            await asyncio.wait({task})
        except asyncio.CancelledError:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
            raise
        finally:
            self._stage_task = None
        if task.cancelled():
            if self.handover_reason and self.stage not in HANDED:
                return Outcome.HAND_OVER
            return Outcome.STOP_FAST if self.stop_count >= 2 else Outcome.STOP
        return task.result()

    def request_stop(self, reason: str) -> None:
        """SIGTERM / SIGINT: the first ends the flight in a controlled way, the second fast."""
        self.stop_count += 1
        self.stop_reason = self.stop_reason or reason
        self.event("stop_requested", failsafe=True, signal=reason, count=self.stop_count)
        self.alarm.set()
        task = self._stage_task
        if task is None or task.done():
            return
        if self.stop_count >= 2 or self.stage in INTERRUPTIBLE_BY_STOP:
            task.cancel()

    def request_handover(self, reason: str) -> None:
        """A problem the flight cannot go on with (the lock-step clock ended, ...): the current
        stage ends now and the autopilot's RTL takes the vehicle (stage RTL); before anything
        was armed the start-up fails with ``reason``. The first request counts."""
        if self.handover_reason:
            return
        self.handover_reason = reason
        self.handover_stage = str(self.stage) if self.state.armed or self.stage is not Stage.STARTUP \
            else "startup"
        self.event("handover_requested", failsafe=True, reason=reason)
        self.alarm.set()
        task = self._stage_task
        if task is not None and not task.done() and self.stage not in HANDED:
            # cancelled until it has ended: a single cancel() can be lost in asyncio.wait_for
            # on Python 3.11 (companion.tasks); the slot loop also looks at the request itself
            self._handover_task = asyncio.ensure_future(stop_tasks([task], timeout_s=30.0))

    async def _stage_takeoff(self, result: FlightResult) -> Outcome:
        await take_off(self, float(self.home_m[2]))
        return Outcome.AIRBORNE

    async def _stage_mission(self, result: FlightResult) -> Outcome:
        from companion.autopilot import wait_for_condition

        st, clock = self.state, self.clock
        if not st.in_our_mode:
            self.set_phase(Phase.PRESTREAM)
            self.stream.start(HoldTarget(st.pos_m))
            await clock.sleep(self.cfg.mission.prestream_s)
            await enter_our_mode(self)
        self.stream.start(self.stream.target or HoldTarget(st.pos_m))
        # Fly to the mission start (home hover point).
        self.set_phase(Phase.TO_START)
        ramp = RampTarget(st.pos_m, self.home_m, min(3.0, self.params.flight.v_max_m_s), clock.now())
        self.stream.target = ramp
        await self.wait_mission_time(ramp.duration_s + 1.0)
        await wait_for_condition(st, clock, lambda: np.linalg.norm(st.pos_m - self.home_m) < 1.0,
                                 30.0, "the vehicle at the mission start")
        self.stream.target = HoldTarget(self.home_m)
        return await self.slots.run(result)

    # --- summary ---------------------------------------------------------------------
    def _finish(self, result: FlightResult) -> None:
        from companion.outputs import FinalWrites
        from companion.records import write_parquet

        self.events_journal.close()
        self.slots_journal.close()
        if self.transitions is not None:
            self.transitions.close()
        final = FinalWrites()  # a full disk: one line, the journal stays, the summary says so
        final.run("slots.parquet", lambda: write_parquet(self.slot_records, self.out / "slots.parquet"))
        result.summary = flight_summary(self, result)
        if getattr(self, "ap", None) is not None:
            result.summary["rejections"] = io_summary(self.link, self.state, self.ap)
        result.summary.update(logs_summary(self, final.failures))
        result.summary["battery_telemetry"] = self.battery.stats()
        result.summary["wind_estimate"] = self.wind.stats()


def logs_summary(c: Companion, final_failures: dict[str, str]) -> dict[str, Any]:
    """``log_failures`` (the logs that failed) and ``logs`` (what each journal holds: "slots.jsonl
    holds 16 of 20 slot records: the disk is full") of ``summary.json``."""
    from companion.outputs import logs_report

    tlog = c.link.tlog if getattr(c, "link", None) else None
    tj = c.transitions.journal if c.transitions is not None else None
    return {"log_failures": {**log_failures([c.events_journal, c.slots_journal, tlog, tj]), **final_failures},
            "logs": logs_report({"slots.jsonl": (c.slots_journal, None), "events.jsonl": (c.events_journal, None),
                                 "flight.tlog": (tlog, None), "transitions.jsonl": (tj, None)})}
