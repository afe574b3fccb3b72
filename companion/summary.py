"""``summary.json``: the mission figures of one flight, from its slot records, events,
workers, stream and link counters."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from companion.slot_record import FlightResult, pct, summarize

if TYPE_CHECKING:
    from companion.mission import Companion


def flight_summary(c: Companion, result: FlightResult) -> dict[str, Any]:
    stream = getattr(c, "stream", None)
    link = getattr(c, "link", None)
    sp = stream.interval_stats_ms() if stream is not None else {}
    dec, plan = c.slots.decider, c.slots.planner
    s = summarize(c.slot_records, c.events, params=c.params)
    s.update({
        "mission_complete": result.mission_complete,
        "landed_home": result.landed_home,
        "disarmed": result.disarmed,
        "home_error_m": result.home_error_m,
        "abort_reason": result.abort_reason,
        "slots": result.slots,
        "slots_planned": c.n_slots,
        "decision_ms_p50": pct(dec.decision_ms, 50), "decision_ms_p99": pct(dec.decision_ms, 99),
        "planner_ms_p50": pct(plan.planner_ms, 50), "planner_ms_p99": pct(plan.planner_ms, 99),
        "setpoint_rate_hz": sp.get("rate_hz", float("nan")),
        "setpoint_interval_ms_median": sp.get("median_ms", float("nan")),
        "setpoint_interval_ms_p99": sp.get("p99_ms", float("nan")),
        "setpoints_sent": stream.sent if stream is not None else 0,
        # tracking error over the mission's slots (take-off and landing legs excluded)
        **(stream.safety_stats(*_slot_window(c)) if stream is not None else {}),
        "failsafes": dict(c.failsafe_counts),
        # stalls of the companion's own event loop [mission s] (the queued input read after each)
        "own_stalls_s": list(c.failsafes.stalls),
        # the autopilot's parameters read at start-up (the guard flew with them)
        "autopilot_params": c.autopilot_params.as_dict() if c.autopilot_params is not None else None,
        "allocator_fallbacks": dict(dec.fallbacks),
        "policy": getattr(c.allocator, "name", "?"),
        "speedup": c.clock.speedup,
        "link": {"rx_packets": link.rx_packets, "tx_packets": link.tx_packets,
                 "rx_errors": link.rx_errors, "refused_clients": link.refused_clients}
        if link is not None else {},
    })
    if result.stop_reason:
        s["stop_reason"] = result.stop_reason
    # what the companion's last word did with the vehicle (companion.landing.secure)
    s["handed_over"] = getattr(c, "handed_over", None)
    ls = getattr(link, "lockstep", None) if link is not None else None
    if ls is not None:  # the lock-step clock: requests, answers, refusals by reason, why it ended
        s["lockstep_clock"] = ls.stats()
    if c.mqtt is not None:
        s["mqtt"] = c.mqtt.stats()
    if hasattr(c.users, "stats"):
        s["user_reports"] = c.users.stats()
    return s


def _slot_window(c: Companion) -> tuple[float, float]:
    recs = [getattr(r, "t_s", None) if not isinstance(r, dict) else r.get("t_s") for r in c.slot_records]
    ts = [float(t) for t in recs if isinstance(t, int | float)]
    if not ts:
        return (float("inf"), float("-inf"))
    return (min(ts), max(ts) + float(c.params.flight.slot_s))
