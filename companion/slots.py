"""The mission's slot loop: the paper's loop, one slot at a time.

:meth:`SlotLoop.step` is one slot: observe (the CSI estimate now; the position, velocity
and slots left where the reference will be at the next slot boundary, where the wish acts)
-> decide (the policy within its budget, greedy on failure) -> plan (the next slots, from
that boundary state) -> command (the new plan at the boundary, the LEDs
now) -> record (:class:`~companion.slot_record.SlotRecord`). :meth:`SlotLoop.run` repeats it
for the mission's L slots, waiting while the pilot or a link failsafe has the vehicle.
The policy and the planner run in their own worker threads (:mod:`companion.workers`).
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import CompanionError, MissionAborted
from companion.leds import LedCommand, SimulationLedDriver
from companion.phases import Outcome, Phase
from companion.rejections import rejected_frames
from companion.setpoints import BrakeTarget, TrajectoryTarget
from companion.slot_record import MQTT_SLOT_KEYS, FlightResult, SlotRecord, SlotScore, kinematics
from companion.users import SlotChannel, observation
from companion.workers import Decider, PlannerWorker

if TYPE_CHECKING:
    from companion.mission import Companion

log = logging.getLogger(__name__)

#: telemetry older than this [mission s] is not decided on
STALE_POSITION_S = 0.5
#: the plan continues from the reference if the vehicle is this close to it [m]
TRACKING_TOLERANCE_M = 2.0
#: allocators whose decide() is a function of the observation alone: only they are asked once
#: more per slot at the plan's position (an extra call would change what a stateful one, the
#: random allocator's RNG or a test double's call count, decides for the flight)
PURE_ALLOCATORS = frozenset({"greedy", "meta-sac", "sac"})


class SlotLoop:
    """The slot loop of one flight (owned by the :class:`~companion.mission.Companion`)."""

    def __init__(self, comp: Companion) -> None:
        self.c = comp
        self.slot_s = comp.params.flight.slot_s
        self.n_slots = comp.params.flight.n_slots
        self.decider = Decider(comp.allocator, comp.fallback, comp.clock, comp.cfg.mission.slot_budget_ms,
                               on_fallback=lambda reason: comp.event("allocator_fallback", failsafe=True,
                                                                     reason=reason))
        self.planner = PlannerWorker(comp.planner, comp.clock, comp.home_m,
                                     on_failure=lambda status: comp.event("planner_failure", failsafe=True,
                                                                          status=status))
        self._prev_vel = np.zeros(3)

    def close(self) -> None:
        self.decider.close()
        self.planner.close()

    @property
    def brake_decel_m_s2(self) -> float:
        """Deceleration of a hold: the planner's own acceleration limit."""
        return self.c.cfg.safety.accel_margin * self.c.params.flight.a_max_m_s2

    # --- the loop --------------------------------------------------------------------
    async def run(self, result: FlightResult) -> Outcome:
        c = self.c
        st, clock = c.state, c.clock
        c.set_phase(Phase.MISSION)
        slot = 0
        while slot < self.n_slots:
            if c.handover_reason:
                return Outcome.HAND_OVER
            if c.low_battery:
                return Outcome.LOW_BATTERY
            if c.stop_requested:
                return Outcome.STOP
            if c.paused or not c.link_ok:
                c.set_phase(Phase.PAUSED)
                await self._wait_resumed()
                if c.handover_reason:
                    return Outcome.HAND_OVER
                if c.low_battery:
                    return Outcome.LOW_BATTERY
                if c.stop_requested:
                    return Outcome.STOP
                c.set_phase(Phase.MISSION)
            if st.position_age_s() > STALE_POSITION_S:
                # Telemetry stopped (link trouble not yet confirmed by the heartbeat timeout):
                # decide nothing on stale data; the current plan is flyable and goes home.
                await c.wait_mission_time(0.1)
                continue
            c.slot_index = slot
            t_slot = clock.now()
            vt0 = st.pos_time_s
            rec = await self.step(slot, t_slot, st.pos_m.copy(), st.vel_m_s.copy(), self.n_slots - slot)
            rec.interrupted = await c.wait_mission_time(t_slot + self.slot_s - clock.now())
            rec.kinematics = kinematics(st.history, vt0, st.pos_time_s, c.params.flight.box_min_m,
                                        c.params.flight.box_max_m)
            rec.power = c.battery.mean_power(t_slot, clock.now())  # what the battery delivered
            self.record(rec)
            slot += 1
            result.slots = slot
        return Outcome.COMPLETE

    async def _wait_resumed(self) -> None:
        """While paused (pilot or link): wait for our mode back, a low battery or a stop
        request; give up when the vehicle has landed and disarmed, or after
        ``mission.handback_timeout_s`` (the vehicle stays with the pilot / the autopilot)."""
        c = self.c
        st, clock = c.state, c.clock
        limit_s = c.cfg.mission.handback_timeout_s
        # The bound is on the mission clock's own reading, not on a count of waits: a stalled
        # event loop makes a wait longer, never the bound.
        give_up = clock.now() + limit_s
        while c.paused or not c.link_ok:
            if c.low_battery or c.stop_requested or c.handover_reason:
                return
            if st.heartbeats and not st.armed and st.landed_state in (0, mavlink2.MAV_LANDED_STATE_ON_GROUND):
                raise MissionAborted("vehicle landed and disarmed while the companion was paused")
            if clock.now() >= give_up:
                raise MissionAborted(f"not handed back within mission.handback_timeout_s = {limit_s:g} s",
                                     f"mode {st.mode_name}, link {'up' if c.link_ok else 'down'}")
            await c.wait_mission_time(min(0.5, give_up - clock.now()))

    # --- one slot --------------------------------------------------------------------
    async def step(self, slot: int, t_slot: float, pos: np.ndarray, vel: np.ndarray,
                   slots_left: int) -> SlotRecord:
        """observe -> decide -> plan -> command -> record."""
        c = self.c
        ch: SlotChannel = c.users.channel(slot, pos)                          # observe
        wind = c.wind.estimate()
        t_next = t_slot + self.slot_s
        ref = c.stream.target_at(t_slot)  # where the plan (and the policy's MDP) puts the vehicle now
        plan_pos = np.asarray(ref.at(t_slot)[0], float) if ref is not None else None
        if slots_left > 1:
            # The velocity wish is flown from the next slot boundary (the plan starts there),
            # so the allocator decides it from that state and the slots left from there, as
            # the MDP does (vlc/env/batched.py, FlightParams.actuation_delay_slots); the
            # LEDs and the CSI are this slot's.
            start_pos, start_vel, start_acc = self.plan_start(t_slot, t_next, pos, vel)
            obs = observation(ch, start_pos, start_vel, slots_left - 1, wind)
        else:
            obs = observation(ch, pos, vel, slots_left, wind)
        alloc, decision_ms, fallback = await self.decider.decide(obs)        # decide
        traj, planner_ms, plan_status = None, float("nan"), "not_needed"
        if slots_left > 1:                                                    # plan
            traj, planner_ms, plan_status = await self.planner.plan(
                start_pos, start_vel, slots_left - 1, alloc.velocity_wish_m_s, deadline_s=t_next,
                acc_m_s2=start_acc)
            self.command_motion(traj, t_next)                                 # command
        await self.command_leds(alloc)
        score = self.score(ch, obs, alloc, pos, vel)
        at_plan = (await self.score_at_plan(ch, obs, plan_pos, pos, vel, score)
                   if plan_pos is not None and c.phase == Phase.MISSION else None)
        if score is not None and isinstance(c.leds, SimulationLedDriver):
            # simulated LEDs: tell the simulator what they draw from the flight battery
            c.ap.send_payload_power(score.p_led_w + score.p_cir_w)
        self._prev_vel = vel
        mask = np.asarray(alloc.led_mask, bool)
        swing = np.abs(np.asarray(alloc.precoder_a, float)).sum(-1) * mask
        return SlotRecord(                                                    # record
            slot=slot, t_s=t_slot, wall_unix_s=time.time(), mode=c.state.mode_name,
            slots_left=slots_left, pos_m=pos, vel_m_s=vel,
            wish_vel_m_s=np.asarray(alloc.velocity_wish_m_s, float),
            allocator=alloc.source or getattr(c.allocator, "name", "?"), fallback=fallback,
            decision_ms=decision_ms, planner_ms=planner_ms, planner_status=plan_status,
            n_active=int(np.count_nonzero(alloc.led_mask)), i_dc_a=float(alloc.i_dc_a),
            led_mask=[bool(x) for x in np.asarray(alloc.led_mask)], battery_pct=c.state.battery_pct,
            user_pos_m=None if ch.user_pos_m is None else np.asarray(ch.user_pos_m).ravel().tolist(),
            score=score, led_swing_a=[round(float(x), 6) for x in swing],
            plan_m=None if traj is None else np.round(np.asarray(traj.pos_m, float), 2).tolist(),
            rejected_frames=rejected_frames(c.link, c.state),
            plan_pos_m=plan_pos, plan_score=at_plan,
            avionics_power_w=c.params.rotor.avionics_power_w, wind_estimate_m_s=wind,
            policy_input=getattr(alloc, "policy_input", None), action_raw=getattr(alloc, "action_raw", None))

    async def score_at_plan(self, ch: SlotChannel, obs: Any, plan_pos: np.ndarray, pos: np.ndarray,
                            vel: np.ndarray, score: SlotScore | None) -> SlotScore | None:
        """What the tracking error costs the link: the slot decided and scored as the plan
        has it, with the vehicle at the reference position (where the policy's MDP assumes
        it), on the same users and the same relative CSI error as the flight's slot
        (``SimulatedUsers.at_position``). The flight's own score when the vehicle is on the
        plan within 1 cm; None without simulated users, for an allocator not in
        :data:`PURE_ALLOCATORS`, or when the policy cannot be asked (busy, failed, invalid)."""
        at = getattr(self.c.users, "at_position", None)
        if at is None or ch.h_true is None or getattr(self.c.allocator, "name", "") not in PURE_ALLOCATORS:
            return None
        if float(np.linalg.norm(plan_pos - pos)) < 0.01:
            return score
        ch_plan = at(ch, plan_pos)
        obs_plan = observation(ch_plan, obs.uav_pos_m, obs.uav_vel_m_s, obs.slots_left,
                               obs.wind_estimate_m_s)
        alloc = await self.decider.decide_aside(obs_plan, self.slot_s / 4)
        if alloc is None:
            return None
        return self._evaluate(ch_plan, alloc, plan_pos, vel, None)

    def plan_start(self, t_slot: float, t_next: float, pos: np.ndarray,
                   vel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the next plan starts: the reference continuity rule.

        Plan the next slots now from where the current reference will be at the next slot
        boundary, and switch to the new plan exactly there: the reference stays continuous in
        position, velocity and acceleration however long the solve takes (within one slot).
        Not tracking the reference (after a pause or a fault): brake from the telemetry."""
        c = self.c
        stream = c.stream
        ref_now, ref_next = stream.target_at(t_slot), stream.target_at(t_next)
        if (ref_now is not None and ref_next is not None
                and np.linalg.norm(ref_now.at(t_slot)[0] - pos) < TRACKING_TOLERANCE_M):
            start_pos, start_vel = ref_next.at(t_next)
        elif c.paused or not c.link_ok:
            start_pos, start_vel = pos, vel
        else:
            stream.target = BrakeTarget(pos, vel, self.brake_decel_m_s2, t_slot)
            start_pos, start_vel = stream.target.at(t_next)
        acc_fn = getattr(stream.target_at(t_next), "acc_at", None)
        start_acc = acc_fn(t_next) if acc_fn is not None else np.zeros(3)
        f = c.params.flight
        return np.clip(start_pos, f.box_min_m, f.box_max_m), start_vel, start_acc  # planner needs a start in the box

    def command_motion(self, traj: Any, t_next: float) -> None:
        """The new plan from the slot boundary on; no plan: brake along the reference there."""
        c = self.c
        if c.paused or not c.link_ok:
            return  # the pilot or a link failsafe took over meanwhile: do not touch the stream
        if traj is not None:
            c.stream.schedule(TrajectoryTarget(traj, t_next), t_next)
        elif (ref := c.stream.target_at(t_next)) is not None:
            p_n, v_n = ref.at(t_next)
            c.stream.schedule(BrakeTarget(p_n, v_n, self.brake_decel_m_s2, t_next), t_next)

    async def command_leds(self, alloc: Any) -> None:
        cmd = LedCommand(np.asarray(alloc.led_mask, bool), float(alloc.i_dc_a),
                         np.asarray(alloc.precoder_a, float))
        try:
            await self.c.leds.apply(cmd)
        except CompanionError as exc:
            self.c.event("led_error", failsafe=True, error=str(exc))

    def score(self, ch: SlotChannel, obs: Any, alloc: Any, pos: np.ndarray, vel: np.ndarray) -> SlotScore | None:
        """Slot metrics from the LED command actually applied; on the true channel when the
        users are simulated, on the estimate otherwise (``scored_on``)."""
        c = self.c
        applied = c.leds.current if isinstance(c.leds, SimulationLedDriver) else None
        return self._evaluate(ch, alloc, pos, vel, applied)

    def _evaluate(self, ch: SlotChannel, alloc: Any, pos: np.ndarray, vel: np.ndarray,
                  applied: Any) -> SlotScore | None:
        from vlc.system import evaluate_slot

        c = self.c
        w = applied.precoder_a if applied is not None else np.asarray(alloc.precoder_a, float)
        mask = applied.led_mask if applied is not None else np.asarray(alloc.led_mask, bool)
        i_dc = applied.i_dc_a if applied is not None else float(alloc.i_dc_a)
        h_true = ch.h_true if ch.h_true is not None else ch.h_hat
        try:
            m = evaluate_slot(h_true, ch.h_hat, w, mask, i_dc, c.params, pos_m=pos, vel_m_s=vel,
                              prev_vel_m_s=self._prev_vel, order=alloc.sic_order,
                              noise_rel=getattr(ch, "noise_rel", None) if ch.h_true is not None else None)
        except (ValueError, TypeError) as exc:
            log.warning("slot scoring failed: %s", exc)
            return None
        return SlotScore(
            scored_on="truth" if ch.h_true is not None else "estimate",
            sum_rate_bit_s_hz=float(m.sum_rate_bit_s_hz),
            rates_bit_s_hz=np.asarray(m.rates_bit_s_hz, float).tolist(),
            p_led_w=float(m.p_led_w), p_cir_w=float(m.p_cir_w), p_prop_w=float(m.p_prop_w),
            p_tot_w=float(m.p_tot_w), ee_bit_j_hz=float(m.ee_bit_j_hz),
            feasible=bool(m.feasible), violation=np.asarray(m.violation, float).tolist())

    def record(self, rec: SlotRecord) -> None:
        c = self.c
        row = rec.row()
        c.slot_records.append(row)
        c.slots_journal.write(row)
        if c.transitions is not None:
            c.transitions.write(rec)
        if c.mqtt is not None:
            c.mqtt.publish("slot", {k: row.get(k) for k in MQTT_SLOT_KEYS})
        if c.on_slot is not None:
            c.on_slot(row)
