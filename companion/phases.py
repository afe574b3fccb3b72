"""The flight as a small state machine: stages, their outcomes, and the transitions.

A flight runs through *stages*; each stage is one coroutine of the companion that returns an
*outcome*, and :data:`TRANSITIONS` says which stage follows. The failsafes and the stop
requests (SIGTERM/SIGINT) are transitions of this table, nothing else::

    STARTUP --on_ground--> TAKEOFF --airborne--> MISSION --complete--> RETURN --home--> LAND
       |  `--airborne (the pilot took off)----------^  |                  `--hold----> DONE
       `--stop--> DONE                                 |--low_battery--> RTL --landed--> DONE
              TAKEOFF / MISSION --stop--> STOP --held--> RETURN   (mission.stop_action "land")
                                            `--handed_over / not_ours / idle--> DONE
    any stage --stop_fast (second signal)--> FAST_END --done--> DONE
    any stage --hand_over (a problem the flight cannot go on with)--> RTL

Whatever way the flight ends, :func:`companion.landing.secure` has the last word before the
companion does: an armed vehicle in the air is handed to the autopilot's RTL (LAND if
refused) unless the autopilot already lands or returns it, or the pilot flies it.

:class:`Phase` is the finer-grained step within a stage, as logged in ``events.jsonl``
(``phase`` events) and shown on the console.
"""

from __future__ import annotations

import enum


class Phase(enum.StrEnum):
    CONNECTING = "connecting"
    CONFIGURING = "configuring"
    WAIT_POSITION = "wait_position"
    WAIT_HEALTH = "wait_health"
    WAIT_PILOT = "wait_pilot"
    TAKEOFF = "takeoff"
    PRESTREAM = "prestream"
    TO_START = "to_start"
    MISSION = "mission"
    PAUSED = "paused"
    STOPPING = "stopping"
    RETURNING = "returning"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"


class Stage(enum.StrEnum):
    STARTUP = "startup"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    RETURN = "return"  # our own glide home and settle at the hover point
    RTL = "rtl"  # the autopilot's return-to-launch (low battery)
    LAND = "land"
    STOP = "stop"  # controlled end on request: hold, then return and land or hand over
    FAST_END = "fast_end"  # second request: hand the vehicle to the autopilot's RTL, end now
    DONE = "done"


class Outcome(enum.StrEnum):
    ON_GROUND = "on_ground"  # start-up done, vehicle ready on the ground (auto-arm)
    AIRBORNE = "airborne"  # in the air, ready for the mission
    COMPLETE = "complete"  # every slot flown (or the loop ended without a failsafe)
    LOW_BATTERY = "low_battery"
    HOME = "home"  # at the home hover point
    HOLD = "hold"  # mission.land_at_end = false: holding at home, the flight ends here
    LANDED = "landed"
    STOP = "stop"  # a stop was requested (SIGTERM/SIGINT)
    STOP_FAST = "stop_fast"  # a second stop request
    HELD = "held"  # stopped and holding: go home and land
    HANDED_OVER = "handed_over"  # stopped: the autopilot's RTL has it (mission.stop_action "handover")
    NOT_OURS = "not_ours"  # stopped while the pilot or the autopilot had the vehicle
    IDLE = "idle"  # stopped while disarmed on the ground
    DONE = "done"
    HAND_OVER = "hand_over"  # the flight cannot go on (lock-step clock, ...): the autopilot's RTL


TRANSITIONS: dict[tuple[Stage, Outcome], Stage] = {
    (Stage.STARTUP, Outcome.ON_GROUND): Stage.TAKEOFF,
    (Stage.STARTUP, Outcome.AIRBORNE): Stage.MISSION,
    (Stage.STARTUP, Outcome.STOP): Stage.DONE,
    (Stage.TAKEOFF, Outcome.AIRBORNE): Stage.MISSION,
    (Stage.TAKEOFF, Outcome.STOP): Stage.STOP,
    (Stage.MISSION, Outcome.COMPLETE): Stage.RETURN,
    (Stage.MISSION, Outcome.LOW_BATTERY): Stage.RTL,
    (Stage.MISSION, Outcome.STOP): Stage.STOP,
    (Stage.STOP, Outcome.HELD): Stage.RETURN,
    (Stage.STOP, Outcome.HANDED_OVER): Stage.DONE,
    (Stage.STOP, Outcome.NOT_OURS): Stage.DONE,
    (Stage.STOP, Outcome.IDLE): Stage.DONE,
    (Stage.RETURN, Outcome.HOME): Stage.LAND,
    (Stage.LAND, Outcome.HOLD): Stage.DONE,
    (Stage.LAND, Outcome.LANDED): Stage.DONE,
    (Stage.RTL, Outcome.LANDED): Stage.DONE,
    (Stage.FAST_END, Outcome.DONE): Stage.DONE,
}


def next_stage(stage: Stage, outcome: Outcome) -> Stage:
    """The stage after ``stage`` ended with ``outcome`` (a second stop request always ends
    the flight the fast way)."""
    if outcome is Outcome.STOP_FAST:
        return Stage.DONE if stage is Stage.FAST_END else Stage.FAST_END
    if outcome is Outcome.HAND_OVER:
        return Stage.RTL
    try:
        return TRANSITIONS[(stage, outcome)]
    except KeyError:
        raise ValueError(f"no transition from stage {stage} on outcome {outcome}") from None


#: stages in which a first stop request interrupts the stage at once (its waits are long
#: and it has nothing to finish); the mission stage ends at its next slot boundary instead,
#: and the stages that already end the flight carry on.
INTERRUPTIBLE_BY_STOP = frozenset({Stage.STARTUP, Stage.TAKEOFF})
#: stages that already end the flight: a first stop request changes nothing
ENDING = frozenset({Stage.STOP, Stage.RETURN, Stage.RTL, Stage.LAND, Stage.FAST_END, Stage.DONE})
#: stages a hand-over request does not interrupt (the autopilot's RTL already has the vehicle)
HANDED = frozenset({Stage.RTL, Stage.FAST_END, Stage.DONE})
