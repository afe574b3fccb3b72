"""Start-up: from an open link to a vehicle ready for take-off (or already flown up by the
pilot).

    heartbeat -> message rates -> the autopilot's safety parameters (companion.apparams)
      -> local position + home (+ the autopilot's own health
      before we arm: companion.health)
      -> [auto-arm: ready on the ground | wait for the pilot to arm, take off and hover]

Every step says what it waits for (``Companion.progress``: a line every few seconds), and
a time-out (``link.connect_timeout_s``) names what was missing.
"""

from __future__ import annotations

import contextlib
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.apparams import read_autopilot_params, safety_with
from companion.autopilot import wait_for_condition
from companion.errors import CompanionError, LinkTimeout
from companion.phases import Outcome, Phase
from companion.safety import build_guards
from companion.vehicle import FlavorName

if TYPE_CHECKING:
    from companion.mission import Companion


#: a progress line at most this often while something is still missing [wall s]
PROGRESS_EVERY_S = 5.0
#: without link.target_system: after the first autopilot heartbeat, listen this long [mission
#: s] for others claiming to be the autopilot (heartbeats come at 1 Hz: each is heard twice)
IDENTITY_WINDOW_S = 2.5


class IdentityRefused(CompanionError):
    """More than one system claims to be the autopilot and none is configured."""
#: the message each autopilot sends its wind estimate in
WIND_MESSAGE = {FlavorName.ARDUPILOT: mavlink2.MAVLINK_MSG_ID_WIND, FlavorName.PX4: mavlink2.MAVLINK_MSG_ID_WIND_COV}


async def start_up(c: Companion) -> Outcome:
    cfg, ap, st = c.cfg, c.ap, c.state
    c.set_phase(Phase.CONNECTING)
    await _wait_heartbeat(c)
    if cfg.link.system_id == 0:
        c.link.mav.srcSystem = st.target_system
    assert st.flavor is not None
    c.event("autopilot", flavor=str(st.flavor.name), sysid=st.target_system, mode=st.mode_name)
    c.progress(f"heartbeat: {st.flavor.name} autopilot, system {st.target_system} component "
               f"{st.target_component}, mode {st.mode_name}, {'armed' if st.armed else 'disarmed'}")
    c.set_phase(Phase.CONFIGURING)
    rates = {mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: cfg.link.telemetry_rate_hz,
             mavlink2.MAVLINK_MSG_ID_SYS_STATUS: cfg.link.status_rate_hz,
             mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: max(cfg.link.status_rate_hz, cfg.link.battery_rate_hz),
             mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: cfg.link.status_rate_hz,
             mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
             # the wind estimate: ArduPilot's WIND, PX4's WIND_COV (companion/wind.py)
             WIND_MESSAGE[st.flavor.name]: 1.0}
    for msg_id, hz in rates.items():
        await ap.set_message_interval(msg_id, hz)
    await use_autopilot_params(c)
    c.set_phase(Phase.WAIT_POSITION)
    await wait_ready(c, health=cfg.mission.auto_arm)
    if cfg.mission.auto_arm:
        return Outcome.ON_GROUND
    await wait_for_pilot(c)
    return Outcome.AIRBORNE


async def use_autopilot_params(c: Companion) -> None:
    """Read the parameters the guard and the failsafes depend on (companion.apparams); the
    guard then models the autopilot with the values read."""
    report = await read_autopilot_params(c)
    if c.cfg.safety.guard and report.overrides:
        c.stream.guards = build_guards(safety_with(c.cfg.safety, report), c.params.flight)


async def _wait_heartbeat(c: Companion) -> None:
    """The first autopilot heartbeat, with a progress line every few seconds. Without a
    configured ``link.target_system``: after the first heartbeat that claims to be an
    autopilot, listen :data:`IDENTITY_WINDOW_S` more; more than one claimant is refused
    (one line naming them), the one is locked onto (``VehicleState.lock``)."""
    timeout = c.cfg.link.connect_timeout_s
    st = c.state
    t0 = c.clock.now()
    c.progress(f"waiting for an autopilot heartbeat on {c.cfg.link.url} (up to {timeout:g} s)")
    while True:
        left = timeout - (c.clock.now() - t0)
        try:
            if st.target_system:
                await c.ap.wait_heartbeat(max(0.0, min(left, c.clock.speedup * PROGRESS_EVERY_S)))
            else:
                await _wait_claim(c, max(0.0, min(left, c.clock.speedup * PROGRESS_EVERY_S)))
            break
        except LinkTimeout:
            waited = c.clock.now() - t0
            if waited >= timeout:
                raise LinkTimeout(f"no autopilot answered on {c.cfg.link.url} within {timeout:g} s "
                                  "(no heartbeat)") from None
            c.progress(f"waiting for an autopilot heartbeat on {c.cfg.link.url} ({waited:.0f} s)")
    if st.target_system:
        return
    # who else claims to be the autopilot? (a second vehicle, a hostile sender, a stray client)
    await c.clock.sleep(IDENTITY_WINDOW_S)
    claims = sorted(st.claims)
    if len(claims) > 1:
        named = ", ".join(f"system {s} component {k} ({_autopilot_name(st.claims[(s, k)])})" for s, k in claims)
        raise IdentityRefused(f"more than one system claims to be the autopilot on {c.cfg.link.url}: {named}; "
                              "set link.target_system (and link.target_component) to the one to follow")
    st.lock(*claims[0])
    await c.ap.wait_heartbeat(max(1.0, IDENTITY_WINDOW_S))


async def _wait_claim(c: Companion, timeout_s: float) -> None:
    st = c.state
    try:
        async with c.clock.timeout(timeout_s):
            while not st.claims:
                st.claim_event.clear()
                await st.claim_event.wait()
    except TimeoutError:
        raise LinkTimeout(f"no autopilot heartbeat within {timeout_s:g} s") from None


def _autopilot_name(hb: Any) -> str:
    return {mavlink2.MAV_AUTOPILOT_PX4: "PX4", mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}.get(
        hb.autopilot, f"autopilot type {hb.autopilot}")


def _missing(c: Companion, health: bool) -> list[str]:
    st = c.state
    out = []
    if not st.have_position:
        out.append("local position (LOCAL_POSITION_NED)")
    if not st.home_set:
        out.append("home position")
    if health:
        out += c.health.missing(st.flavor, armed=st.armed,
                                require_estimator=c.cfg.mission.require_estimator_report)
    return out


async def wait_ready(c: Companion, health: bool) -> None:
    """Local position, home and (before we arm) the autopilot's own health; a progress line
    every few seconds says what is still missing, the timeout what was."""
    st, clock, ap = c.state, c.clock, c.ap
    timeout = c.cfg.link.connect_timeout_s
    t0 = clock.now()
    asked_home = False
    reported: dict[str, bool] = {}
    last_line = -1e9
    while True:
        missing = _missing(c, health)
        for what, ok in (("position", st.have_position), ("home", st.home_set),
                         ("health", health and not missing)):
            if ok and not reported.get(what):
                reported[what] = True
                c.progress(_ready_line(c, what))
        if not missing:
            return
        waited = clock.now() - t0
        if waited >= timeout:
            raise LinkTimeout(f"the autopilot was not ready within {timeout:g} s: missing "
                              + "; ".join(missing))
        if st.have_position and not st.home_set and not asked_home:
            asked_home = True
            await ap.request_message(mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
        if time.monotonic() - last_line >= PROGRESS_EVERY_S:
            last_line = time.monotonic()
            c.progress(f"waiting for {'; '.join(missing)} ({waited:.0f} s)")
        with contextlib.suppress(LinkTimeout):  # wakes on every position and heartbeat
            await wait_for_condition(st, clock, lambda: not _missing(c, health),
                                     min(0.5 * clock.speedup, timeout - waited), "readiness")


def _ready_line(c: Companion, what: str) -> str:
    st = c.state
    if what == "position":
        p = st.pos_m
        return f"position: local position ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) m ENU"
    if what == "home":
        h = st.home_enu_m
        return f"home: ({h[0]:.1f}, {h[1]:.1f}, {h[2]:.1f}) m ENU"
    est = c.health.estimator[0] if c.health.estimator else "no estimator report"
    return f"health: sensors and pre-arm checks ok ({est})"


async def wait_for_pilot(c: Companion) -> None:
    """Without auto-arm the companion never arms: it waits until the pilot has armed, taken
    off and hovers (above 2 m, below 0.5 m/s for 2 s)."""
    st, clock = c.state, c.clock
    c.set_phase(Phase.WAIT_PILOT)
    c.event("waiting_for_pilot", note="arm and take off; the companion takes over in the air")
    steady_since = [math.inf]

    def airborne_and_steady() -> bool:
        if st.armed and st.pos_m[2] > 2.0 and np.linalg.norm(st.vel_m_s) < 0.5:
            steady_since[0] = min(steady_since[0], clock.now())
            return clock.now() - steady_since[0] >= 2.0
        steady_since[0] = math.inf
        return False

    await wait_for_condition(st, clock, airborne_and_steady, 1e9, "the pilot to arm and take off")
