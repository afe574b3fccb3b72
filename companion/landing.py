"""The end of a flight: back to the home hover point, landing, return-to-launch, and the
controlled end on a stop request (SIGTERM / SIGINT).

- return: glide home in our mode and settle at the hover point (bounded wait);
- land: descend in our mode to the landing approach height, then the autopilot's LAND;
  wait for touch-down and disarm (disarm ourselves if the autopilot does not);
- rtl (low battery): the autopilot's own return-to-launch, then the same wait;
- stop (first request): hold (brake along the reference), then return and land, or hand
  the vehicle to the autopilot's return-to-launch (``mission.stop_action``); never while the
  pilot or the autopilot's own failsafe has it;
- fast end (second request): the autopilot's return-to-launch, and end without waiting;
- secure: the last word before the companion ends, whatever ended the flight: an armed
  vehicle in the air goes to the autopilot's RTL (LAND if RTL is refused), unless the
  autopilot already lands or returns it, or a pilot flies it; said in one line and in
  ``events.jsonl`` (``handed_over``, ``left_to_autopilot``, ``left_to_pilot``).
"""

from __future__ import annotations

import contextlib
import logging
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.autopilot import wait_for_condition
from companion.errors import CommandError, CompanionError, LinkTimeout, MissionAborted
from companion.phases import Outcome, Phase
from companion.setpoints import BrakeTarget, HoldTarget, RampTarget
from companion.slot_record import FlightResult

if TYPE_CHECKING:
    from companion.mission import Companion

log = logging.getLogger(__name__)

#: height of the landing approach [m]: descend in our mode to here, then the autopilot's LAND
APPROACH_ALT_M = 2.5

#: ``mission.home_tolerance_m`` when the field conditions are flown (``uav-vlc demo --profile
#: field`` / ``--field-seed``): the autopilot's LAND holds its point with its own position
#: controller (PX4 lands where LAND found it), so the touch-down error is that controller's
#: gust response. Its 99th percentile at the envelope's worst corner (steady 10 m/s, Dryden
#: gusts, S_FP 0.12 m^2, no payload, PX4's default gains) is 2.6 m; 1 m holds only in calm
#: air (tests/companion/test_landing_tolerance.py derives it).
FIELD_HOME_TOLERANCE_M = 2.7


async def return_home(c: Companion) -> Outcome:
    """Glide from where the reference is to the home hover point, settle there."""
    st, clock = c.state, c.clock
    # The last plan ends at home; if a failsafe left us elsewhere, glide home gently.
    now = clock.now()
    here = c.stream.target.at(now)[0] if c.stream.target is not None else st.pos_m
    c.stream.target = RampTarget(here, c.home_m, 2.0, now)
    await settle_at_home(c)
    return Outcome.HOME


async def settle_at_home(c: Companion, timeout_s: float = 20.0) -> None:
    """Hold the home hover point until the vehicle is there and still (bounded wait)."""
    st = c.state
    tol = 0.25 * c.cfg.mission.home_tolerance_m
    try:
        await wait_for_condition(
            st, c.clock, lambda: np.linalg.norm(st.pos_m - c.home_m) < tol
            and np.linalg.norm(st.vel_m_s) < 0.2, timeout_s, "the vehicle at home")
    except LinkTimeout:
        c.event("home_not_reached", error_m=float(np.linalg.norm(st.pos_m - c.home_m)))


async def land(c: Companion, result: FlightResult) -> Outcome:
    st, ap, clock = c.state, c.ap, c.clock
    assert st.flavor is not None
    c.expect_mode_change = True
    c.stream.pause()
    result.mission_complete = result.slots == c.n_slots
    if not c.cfg.mission.land_at_end and not c.stop_requested:
        # hold at home while a pilot may take over (the companion stays alive meanwhile);
        # after mission.handback_timeout_s the end of the flight hands it to RTL (secure)
        c.expect_mode_change = False
        c.stream.start(HoldTarget(c.home_m))
        c.event("mission_complete_holding")
        with contextlib.suppress(LinkTimeout):
            await wait_for_condition(st, clock, lambda: not st.in_our_mode or not st.armed,
                                     c.cfg.mission.handback_timeout_s, "the pilot to take over")
        c.stream.pause()
        return Outcome.HOLD
    c.set_phase(Phase.LANDING)
    # Descend in our own mode to the landing approach height, then let the autopilot land
    # (its LAND descends slowly; this saves most of the time).
    approach = np.array([c.home_m[0], c.home_m[1], APPROACH_ALT_M])
    if st.pos_m[2] > approach[2] + 0.5:
        c.expect_mode_change = False
        ramp = RampTarget(c.home_m, approach, 3.0, clock.now())
        c.stream.start(ramp)
        await c.wait_mission_time(ramp.duration_s)
        with contextlib.suppress(LinkTimeout):
            await wait_for_condition(st, clock, lambda: st.pos_m[2] < approach[2] + 0.3, 10.0,
                                     "the landing approach height")
        c.expect_mode_change = True
        c.stream.pause()
        if not st.in_our_mode:  # the pilot took over during the descent: theirs now
            raise MissionAborted("pilot took over during the descent", st.mode_name)
    await ap.land()
    await landed_and_disarmed(c, result)
    return Outcome.LANDED


async def rtl(c: Companion, result: FlightResult) -> Outcome:
    """The autopilot's return-to-launch (low battery, a hand-over), then wait for landing and
    disarm. Disarmed on the ground: nothing to do; armed on the ground: disarm."""
    st = c.state
    c.expect_mode_change = True
    c.stream.pause()
    c.set_phase(Phase.RETURNING)
    if not st.armed:
        return Outcome.LANDED
    if _on_ground(c):
        with contextlib.suppress(CommandError):
            await c.ap.arm(False)
        with contextlib.suppress(LinkTimeout):
            await wait_for_condition(st, c.clock, lambda: not st.armed, 5.0, "disarm")
        return Outcome.LANDED
    if not await hand_over(c, c.handover_reason or "low battery"):
        raise MissionAborted("the autopilot did not take the vehicle (RTL and LAND refused)")
    await landed_and_disarmed(c, result)
    return Outcome.LANDED


async def hand_over(c: Companion, why: str) -> bool:
    """Give the vehicle to the autopilot's RTL (its LAND if RTL is refused), wait until its
    heartbeat shows the mode; one line and a ``handed_over`` event (``handover_failed`` if
    neither was taken). The setpoint stream stops."""
    st = c.state
    fl = st.flavor
    if fl is None:
        return False
    c.expect_mode_change = True
    c.stream.pause()
    error = ""
    for mode, ask in ((fl.rtl_mode, c.ap.return_to_launch), (fl.land_mode, c.ap.land)):
        try:
            await ask()
            await wait_for_condition(st, c.clock, lambda m=mode: fl.is_mode(st.custom_mode, m), 5.0,  # type: ignore[misc]
                                     f"the autopilot's {fl.mode_name(mode)}")
        except CompanionError as exc:
            error = str(exc)
            continue
        log.warning("%s: the vehicle is handed to the autopilot's %s", why, st.mode_name)
        c.event("handed_over", mode=st.mode_name, reason=why)
        return True
    log.error("%s: the autopilot took neither RTL nor LAND (%s); its own failsafe decides", why, error)
    c.event("handover_failed", failsafe=True, reason=why, error=error)
    return False


async def secure_end(c: Companion, result: FlightResult) -> dict[str, str] | None:
    """:func:`secure`, never raising: the guard itself must not take the summary with it."""
    try:
        return await secure(c, result)
    except Exception:
        log.exception("could not secure the vehicle at the end of the flight")
        return None


async def secure(c: Companion, result: FlightResult) -> dict[str, str] | None:
    """The last word before the companion ends (any reason: the end of the flight, a stop, a
    refused start, a failsafe, an internal error): an armed vehicle in the air is never left
    with no one commanding it. Left as it is when the autopilot already lands or returns it
    (its LAND / RTL) or when a pilot flies it (``Flavor.pilot_flies``); else handed to the
    autopilot's RTL (LAND if refused). Returns what was done (``summary.json`` ->
    ``handed_over``), None when the vehicle is on the ground, disarmed, or unknown."""
    st = c.state
    fl = st.flavor
    if fl is None or not st.target_system or not st.heartbeats or not st.armed or _on_ground(c):
        return None
    why = result.abort_reason or result.stop_reason or "the flight ended"
    mode = st.mode_name
    if fl.is_mode(st.custom_mode, fl.land_mode) or fl.is_mode(st.custom_mode, fl.rtl_mode):
        log.warning("%s: the autopilot's %s lands the vehicle", why, mode)
        c.event("left_to_autopilot", mode=mode, reason=why)
        return {"action": "left_to_autopilot", "mode": mode, "reason": why}
    if fl.pilot_flies(st.custom_mode):
        log.warning("%s: the pilot flies the vehicle in %s", why, mode)
        c.event("left_to_pilot", mode=mode, reason=why)
        return {"action": "left_to_pilot", "mode": mode, "reason": why}
    ok = await hand_over(c, why)
    return {"action": "handed_over" if ok else "handover_failed", "mode": st.mode_name, "from_mode": mode,
            "reason": why}


async def landed_and_disarmed(c: Companion, result: FlightResult) -> None:
    st, ap, clock = c.state, c.ap, c.clock
    await wait_for_condition(st, clock, lambda: st.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
                             or (st.pos_m[2] < 0.3 and not st.armed), 180.0, "landing")
    # Auto-disarm normally follows; disarm ourselves if it does not within 5 s.
    try:
        await wait_for_condition(st, clock, lambda: not st.armed, 5.0, "auto-disarm")
    except LinkTimeout:
        with contextlib.suppress(CommandError):
            await ap.arm(False)
        await wait_for_condition(st, clock, lambda: not st.armed, 5.0, "disarm")
    c.set_phase(Phase.LANDED)
    result.disarmed = not st.armed
    result.home_error_m = float(np.linalg.norm(st.pos_m - st.home_enu_m))
    result.landed_home = result.home_error_m < c.cfg.mission.home_tolerance_m
    c.event("landed", home_error_m=result.home_error_m, disarmed=result.disarmed)


def _ours(c: Companion) -> bool:
    """The companion flies the vehicle now (link up, our mode, not handed to the pilot)."""
    return c.link_ok and not c.paused and c.state.in_our_mode


def _on_ground(c: Companion) -> bool:
    st = c.state
    return st.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND or (
        st.landed_state == mavlink2.MAV_LANDED_STATE_UNDEFINED and st.pos_m[2] < 0.3)


async def stop(c: Companion, result: FlightResult) -> Outcome:
    """First stop request: hold, then return and land (or hand over, per config)."""
    st, clock = c.state, c.clock
    c.set_phase(Phase.STOPPING)
    if not st.armed:
        return Outcome.IDLE
    if not _ours(c):
        # the pilot or the autopilot's own failsafe has the vehicle: it stays theirs
        c.stream.pause()
        c.event("stop_not_ours", mode=st.mode_name, link_ok=c.link_ok, paused=c.paused)
        return Outcome.NOT_OURS
    if _on_ground(c):
        c.stream.pause()
        with contextlib.suppress(CommandError):
            await c.ap.arm(False)
        with contextlib.suppress(LinkTimeout):
            await wait_for_condition(st, clock, lambda: not st.armed, 5.0, "disarm")
        return Outcome.IDLE
    now = clock.now()
    ref = c.stream.target_at(now) if c.stream.running else None
    p, v = ref.at(now) if ref is not None else (st.pos_m.copy(), st.vel_m_s.copy())
    brake = BrakeTarget(p, v, c.slots.brake_decel_m_s2, now)
    c.stream.start(brake)
    with contextlib.suppress(LinkTimeout):
        await wait_for_condition(st, clock, lambda: np.linalg.norm(st.vel_m_s) < 0.3
                                 and clock.now() >= now + brake.t_stop, brake.t_stop + 5.0, "a hold")
    c.event("stop_held", pos_m=np.round(st.pos_m, 2).tolist())
    if c.cfg.mission.stop_action == "handover":
        await hand_over(c, f"stopped by {c.stop_reason}")
        return Outcome.HANDED_OVER
    return Outcome.HELD


async def fast_end(c: Companion, result: FlightResult) -> Outcome:
    """Second stop request: the autopilot's return-to-launch, and end now."""
    st = c.state
    c.set_phase(Phase.STOPPING)
    if st.armed and _ours(c) and not _on_ground(c) and st.flavor is not None:
        await hand_over(c, f"stopped twice by {c.stop_reason}")
    return Outcome.DONE
