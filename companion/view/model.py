"""What the operator's page shows: a flight's records, and its state at any mission time.

Both sources (:mod:`~companion.view.folder`, :mod:`~companion.view.broker`) feed one
:class:`FlightModel` with records stamped with *mission time* (the companion's clock,
``t_s`` in its journals and MQTT payloads): slot records, events, vehicle positions,
heartbeats and setpoints (from the tlog) or link-health samples (from MQTT). The model
keeps them in time order and answers :meth:`FlightModel.state_at` (the ``/api/state``
record, live or for the replay slider) and :meth:`FlightModel.history` (the track and the
per-slot series the page draws).

Everything that comes in is read defensively: a field that is missing, of the wrong type,
non-finite or too long is ``None`` on the page (shown as "-"), never an error; a record
without a usable slot number or time is skipped and counted (``skipped``). Fields other
branches of the project may add to the slot record (e.g. a battery-measured power) are
ignored unless named here.
"""

from __future__ import annotations

import bisect
import math
from array import array
from collections import Counter
from typing import Any

#: failsafe events of journals written before events carried ``"failsafe": true``
FAILSAFE_KINDS = frozenset({
    "allocator_fallback", "planner_failure", "led_error", "handover_failed", "stop_requested",
    "link_lost", "mode_lost_during_link_loss", "pilot_takeover", "mode_lost_to_own_stall",
    "low_battery", "mode_retake_failed"})
MAX_LEDS = 256
MAX_USERS = 256
MAX_PLAN_NODES = 2000
MAX_TEXT = 80
#: stored samples before the older half is thinned to every second one
MAX_TRACK = 400_000
MAX_EVENTS = 20_000
MAX_SLOTS = 200_000
#: track points sent to the page with the history (evenly thinned)
HISTORY_TRACK_POINTS = 4000
#: track points per ``append`` message at most (thinned)
APPEND_TRACK_POINTS = 200
RECENT_EVENTS = 6


# ----------------------------------------------------------------------------- defensive reads
def num(v: Any) -> float | None:
    """A finite number as float, else None (bools are not numbers here)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def nums(v: Any, max_len: int) -> list[float | None] | None:
    if not isinstance(v, list) or len(v) > max_len:
        return None
    return [num(x) for x in v]


def vec3(v: Any) -> list[float] | None:
    if not isinstance(v, list | tuple) or len(v) != 3:
        return None
    xs = [num(x) for x in v]
    return None if any(x is None for x in xs) else xs  # type: ignore[return-value]


def text(v: Any) -> str | None:
    return v[:MAX_TEXT] if isinstance(v, str) else None


def count(v: Any) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def slot_entry(rec: dict[str, Any]) -> dict[str, Any] | None:
    """A slot record (``slots.jsonl`` line or MQTT ``slot`` payload) in the page's form;
    None without a slot number and a finite time."""
    slot, t = count(rec.get("slot")), num(rec.get("t_s"))
    if slot is None or t is None:
        return None
    mask = rec.get("led_mask")
    mask = ([bool(x) for x in mask] if isinstance(mask, list) and len(mask) <= MAX_LEDS
            and all(isinstance(x, bool | int) for x in mask) else None)
    up = nums(rec.get("user_pos_m"), 3 * MAX_USERS)
    plan = rec.get("plan_m")
    plan = ([p for p in (vec3(x) for x in plan) if p is not None]
            if isinstance(plan, list) and len(plan) <= MAX_PLAN_NODES else None)
    feasible = rec.get("feasible")
    return {
        "slot": slot, "t_s": t, "wall_unix_s": num(rec.get("wall_unix_s")), "mode": text(rec.get("mode")),
        "position_m": [num(rec.get(k)) for k in ("x_m", "y_m", "z_m")],
        "velocity_m_s": [num(rec.get(k)) for k in ("vx_m_s", "vy_m_s", "vz_m_s")],
        "n_active": count(rec.get("n_active")), "i_dc_a": num(rec.get("i_dc_a")), "led_mask": mask,
        "led_swing_a": nums(rec.get("led_swing_a"), MAX_LEDS),
        "rates_bit_s_hz": nums(rec.get("rates_bit_s_hz"), MAX_USERS),
        "user_pos_m": [up[i:i + 3] for i in range(0, len(up) // 3 * 3, 3)] if up else None,
        "sum_rate_bit_s_hz": num(rec.get("sum_rate_bit_s_hz")),
        "p_prop_w": num(rec.get("p_prop_w")), "p_led_w": num(rec.get("p_led_w")),
        "p_cir_w": num(rec.get("p_cir_w")), "p_tot_w": num(rec.get("p_tot_w")),
        "ee_bit_j_hz": num(rec.get("ee_bit_j_hz")),
        "feasible": feasible if isinstance(feasible, bool) else None,
        "allocator": text(rec.get("allocator")), "fallback": text(rec.get("fallback")),
        "planner_status": text(rec.get("planner_status")), "battery_pct": num(rec.get("battery_pct")),
        "decision_ms": num(rec.get("decision_ms")), "planner_ms": num(rec.get("planner_ms")),
        "rejected_frames": count(rec.get("rejected_frames")), "plan_m": plan,
    }


def mission_entry(info: Any) -> dict[str, Any]:
    """The static mission figures (``start`` event's ``mission``, MQTT ``mission``)."""
    if not isinstance(info, dict):
        return {}
    out: dict[str, Any] = {}
    for k, top in (("n_leds", MAX_LEDS), ("n_users", MAX_USERS), ("n_slots", 10**7)):
        if (n := count(info.get(k))) is not None and n <= top:
            out[k] = n
    for k in ("slot_s", "r_min_bit_s_hz", "p_max_w", "v_max_m_s", "a_max_m_s2", "led_i_low_a",
              "led_i_dc0_a", "led_i_high_a", "led_tilt_deg", "dimming_eta", "speedup"):
        if (x := num(info.get(k))) is not None:
            out[k] = x
    for k in ("box_min_m", "box_max_m", "home_m"):
        if (p := vec3(info.get(k))) is not None:
            out[k] = p
    if (name := text(info.get("policy"))) is not None:
        out["policy"] = name
    if isinstance(info.get("lockstep"), bool):
        out["lockstep"] = info["lockstep"]
    return out


class Series:
    """Values stamped with mission time, kept in time order (a late stamp is moved up to the
    newest); ``at(t)`` is the newest value at or before ``t``."""

    def __init__(self) -> None:
        self.t = array("d")
        self.v: list[Any] = []
        self.epoch = 0  # counts the thinnings (indices change)

    def add(self, t: float, v: Any) -> None:
        if self.t and t < self.t[-1]:
            t = self.t[-1]
        self.t.append(t)
        self.v.append(v)
        if len(self.t) > MAX_TRACK:
            half = len(self.t) // 2
            self.t = self.t[:half:2] + self.t[half:]
            self.v = self.v[:half:2] + self.v[half:]
            self.epoch += 1

    def index_at(self, t: float) -> int:
        return bisect.bisect_right(self.t, t) - 1

    def at(self, t: float) -> Any:
        i = self.index_at(t)
        return self.v[i] if i >= 0 else None

    def __len__(self) -> int:
        return len(self.t)


def _times_in(times: array, t0: float, t1: float) -> int:
    """How many stamps in (t0, t1]."""
    return bisect.bisect_right(times, t1) - bisect.bisect_right(times, t0)


def _append_stamp(times: array, t: float) -> None:
    times.append(max(t, times[-1]) if times else t)
    if len(times) > MAX_TRACK:
        del times[:len(times) // 2]


class FlightModel:
    """One flight's records on mission time (a new flight :meth:`reset` s it)."""

    def __init__(self) -> None:
        self.revision = 0
        self.skipped: Counter[str] = Counter()  # "where: reason" -> records skipped
        self.reset()

    def reset(self) -> None:
        self.revision += 1
        self.mission: dict[str, Any] = {}
        self.track = Series()  # (x, y, z, vx, vy, vz) ENU
        self.slot_t = array("d")
        self.slots: list[dict[str, Any]] = []
        self.event_t = array("d")
        self.events: list[dict[str, Any]] = []
        self.failsafes = Series()  # failsafe kinds
        self.phase = Series()
        self.vehicle = Series()  # {"mode", "armed", "battery_pct"}
        self.link = Series()  # MQTT link-health samples
        self.heartbeat_t = array("d")  # tlog: the autopilot's heartbeats
        self.setpoint_t = array("d")  # tlog: our SET_POSITION_TARGET_LOCAL_NED
        self.t_first, self.t_last = math.inf, -math.inf
        self.ended_t: float | None = None
        self.summary: dict[str, Any] | None = None
        self.companion_status = ""  # MQTT "online" / "offline"
        self.trims = 0  # slots or events dropped from the front (indices change)

    # --- feeding -------------------------------------------------------------------------
    def _seen(self, t: float) -> None:
        self.t_first = min(self.t_first, t)
        self.t_last = max(self.t_last, t)

    def skip(self, where: str, reason: str) -> None:
        self.skipped[f"{where}: {reason}"] += 1

    def on_mission(self, info: Any) -> None:
        self.mission.update(mission_entry(info))

    def on_event(self, rec: dict[str, Any], where: str = "event") -> bool:
        t, kind = num(rec.get("t_s")), text(rec.get("event"))
        if t is None or kind is None:
            self.skip(where, "no t_s or event")
            return False
        if kind == "start" and isinstance(rec.get("mission"), dict):
            self.on_mission(rec["mission"])
        detail = {k: v for k, v in rec.items() if k not in ("t_s", "wall_unix_s", "event", "phase", "slot")}
        ev = {"t_s": t, "event": kind, "text": _event_text(kind, detail)}
        if len(self.events) >= MAX_EVENTS:
            del self.events[:MAX_EVENTS // 2]
            del self.event_t[:MAX_EVENTS // 2]
            self.trims += 1
        _append_stamp(self.event_t, t)
        self.events.append(ev)
        if rec.get("failsafe") is True or kind in FAILSAFE_KINDS:
            self.failsafes.add(t, kind)
        if kind == "phase" and (p := text(rec.get("phase_new"))):
            self.on_phase(t, p)
        self._seen(t)
        return True

    def on_slot(self, rec: dict[str, Any], where: str = "slot") -> bool:
        e = slot_entry(rec)
        if e is None:
            self.skip(where, "no slot or t_s")
            return False
        if len(self.slots) >= MAX_SLOTS:
            del self.slots[:MAX_SLOTS // 2]
            del self.slot_t[:MAX_SLOTS // 2]
            self.trims += 1
        _append_stamp(self.slot_t, e["t_s"])
        self.slots.append(e)
        self._seen(e["t_s"])
        return True

    def on_position(self, t: float, pos: Any, vel: Any) -> None:
        p, v = vec3(list(pos)), vec3(list(vel))
        if p is None:
            return
        self.track.add(t, (*p, *(v or (0.0, 0.0, 0.0))))
        self._seen(t)

    def on_phase(self, t: float, phase: str) -> None:
        if self.phase.at(math.inf) != phase:
            self.phase.add(t, phase)

    def on_vehicle(self, t: float, mode: Any, armed: Any, battery_pct: Any) -> None:
        v = {"mode": text(mode), "armed": armed if isinstance(armed, bool) else None,
             "battery_pct": num(battery_pct)}
        if self.vehicle.at(math.inf) != v:
            self.vehicle.add(t, v)

    def on_link(self, t: float, heartbeat_age_s: Any, setpoint_rate_hz: Any, rejected_frames: Any,
                link_ok: Any) -> None:
        self.link.add(t, {"heartbeat_age_s": num(heartbeat_age_s), "setpoint_rate_hz": num(setpoint_rate_hz),
                          "rejected_frames": count(rejected_frames),
                          "link_ok": link_ok if isinstance(link_ok, bool) else None})
        self._seen(t)

    def on_heartbeat(self, t: float) -> None:
        _append_stamp(self.heartbeat_t, t)

    def on_setpoint(self, t: float) -> None:
        _append_stamp(self.setpoint_t, t)

    def end(self, summary: dict[str, Any] | None) -> None:
        """The flight is over (``summary.json`` written, or the companion went offline)."""
        if self.ended_t is None:
            self.ended_t = self.t_last if math.isfinite(self.t_last) else 0.0
        if summary is not None:
            self.summary = summary

    # --- reading -------------------------------------------------------------------------
    def slot_at(self, t: float) -> dict[str, Any] | None:
        i = bisect.bisect_right(self.slot_t, t) - 1
        return self.slots[i] if i >= 0 else None

    def state_at(self, t: float | None = None) -> dict[str, Any]:
        """The ``/api/state`` record at mission time ``t`` (default: the newest data)."""
        if t is None or not math.isfinite(t):
            t = self.t_last if math.isfinite(self.t_last) else 0.0
        m = self.mission
        s = self.slot_at(t)
        ended = self.ended_t is not None and t >= self.ended_t
        phase = self.phase.at(t) or ("landed" if ended else "connecting")
        veh = self.vehicle.at(t) or {}
        i = self.track.index_at(t)
        pos: list[Any] | None
        vel: list[Any] | None
        if i >= 0:
            x, y, z, vx, vy, vz = self.track.v[i]
            pos, vel = [x, y, z], [vx, vy, vz]
        else:
            pos = s["position_m"] if s else None
            vel = s["velocity_m_s"] if s else None
        fs = Counter(self.failsafes.v[:self.failsafes.index_at(t) + 1])
        j = self.failsafes.index_at(t)
        last_fs = {"event": self.failsafes.v[j], "t_s": self.failsafes.t[j],
                   "age_s": round(t - self.failsafes.t[j], 3)} if j >= 0 else None
        k = bisect.bisect_right(self.event_t, t)
        n_slots = m.get("n_slots")
        slot_s = m.get("slot_s", 1.0)
        in_mission = phase in ("mission", "paused")
        return {
            "t_s": round(t, 3),
            "slot": s["slot"] if s else None,
            "slot_number": s["slot"] + 1 if s else None,  # as the console and the plots count
            "n_slots": n_slots,
            "phase": phase,
            "ended": ended,
            "mode": veh.get("mode") or (s["mode"] if s else None),
            "armed": veh.get("armed"),
            "battery_pct": veh.get("battery_pct") if veh.get("battery_pct") is not None
            else (s["battery_pct"] if s else None),
            "position_m": pos,
            "velocity_m_s": vel,
            "plan_m": s["plan_m"] if s and in_mission else None,
            "plan_t0_s": s["t_s"] + slot_s if s and in_mission else None,
            "users": self._users(s),
            "leds": self._leds(s, off=ended),
            "power_w": {"propulsion": _get(s, "p_prop_w"), "leds": _get(s, "p_led_w"),
                        "circuit": _get(s, "p_cir_w"), "total": _get(s, "p_tot_w")},
            "ee_bit_j_hz": _get(s, "ee_bit_j_hz"),
            "sum_rate_bit_s_hz": _get(s, "sum_rate_bit_s_hz"),
            "feasible": _get(s, "feasible"),
            "allocator": _get(s, "allocator"),
            "fallback": _get(s, "fallback"),
            "link": self._link(t, s),
            "failsafes": dict(fs),
            "last_failsafe": last_fs,
            "events": self.events[max(0, k - RECENT_EVENTS):k][::-1],
            "companion_status": self.companion_status or None,
        }

    def _users(self, s: dict[str, Any] | None) -> list[dict[str, Any]]:
        if s is None or s["rates_bit_s_hz"] is None:
            return []
        r_min = self.mission.get("r_min_bit_s_hz")
        if r_min is None and self.summary is not None:
            r_min = num(self.summary.get("r_min_bit_s_hz"))
        pos = s["user_pos_m"] or []
        out = []
        for k, r in enumerate(s["rates_bit_s_hz"]):
            served = None if r is None or r_min is None else r >= r_min
            out.append({"user": k, "rate_bit_s_hz": r, "r_min_bit_s_hz": r_min, "served": served,
                        "position_m": pos[k] if k < len(pos) else None})
        return out

    def _leds(self, s: dict[str, Any] | None, off: bool) -> list[dict[str, Any]]:
        m = self.mission
        mask = (s or {}).get("led_mask") or []
        n = m.get("n_leds", len(mask))
        swing = (s or {}).get("led_swing_a") or []
        i_dc = (s or {}).get("i_dc_a")
        i_l, i_0 = m.get("led_i_low_a", 0.0), m.get("led_i_dc0_a")
        out = []
        for j in range(min(n, MAX_LEDS)):
            on = bool(j < len(mask) and mask[j]) and not off
            level = ((i_dc - i_l) / (i_0 - i_l) if on and i_dc is not None and i_0 is not None
                     and i_0 > i_l else None)
            out.append({"led": j, "on": on, "i_dc_a": i_dc if on else 0.0,
                        "swing_a": (swing[j] if j < len(swing) else None) if on else 0.0,
                        "level": round(level, 4) if level is not None else (None if on else 0.0)})
        return out

    def _link(self, t: float, s: dict[str, Any] | None) -> dict[str, Any]:
        out: dict[str, Any] = {"heartbeat_age_s": None, "setpoint_rate_hz": None, "rejected_frames": None,
                               "link_ok": None}
        sample = self.link.at(t)
        if sample is not None:
            out.update(sample)
            age = sample["heartbeat_age_s"]
            if age is not None:  # the age grows between samples
                out["heartbeat_age_s"] = age + max(0.0, t - self.link.t[self.link.index_at(t)])
        if self.heartbeat_t:
            i = bisect.bisect_right(self.heartbeat_t, t) - 1
            out["heartbeat_age_s"] = t - self.heartbeat_t[i] if i >= 0 else None
        if self.setpoint_t:
            out["setpoint_rate_hz"] = float(_times_in(self.setpoint_t, t - 1.0, t))  # per mission second
        if out["rejected_frames"] is None and s is not None:
            out["rejected_frames"] = s["rejected_frames"]
        if self.summary is not None and self.ended_t is not None and t >= self.ended_t:
            out["rejected_frames"] = _summary_rejected(self.summary, out["rejected_frames"])
        for k in ("heartbeat_age_s", "setpoint_rate_hz"):
            if out[k] is not None:
                out[k] = round(out[k], 3)
        return out

    def history(self) -> dict[str, Any]:
        """Everything the page draws over time: the mission, the track (thinned to
        :data:`HISTORY_TRACK_POINTS`), the per-slot series and the events."""
        return {"revision": self.revision, "mission": self.mission,
                "t_first_s": self.t_first if math.isfinite(self.t_first) else None,
                "t_last_s": self.t_last if math.isfinite(self.t_last) else None,
                "ended_t_s": self.ended_t,
                "track": _track_rows(self.track, 0, HISTORY_TRACK_POINTS),
                "slots": [_slot_row(e) for e in self.slots], "events": self.events,
                "skipped": dict(self.skipped), "cursor": self.cursor()}

    def cursor(self) -> tuple[int, int, int, int, int]:
        """Where a client is: (flight, thinnings and trims, track, slots, events)."""
        return (self.revision, self.track.epoch + self.trims, len(self.track), len(self.slots),
                len(self.events))

    def appended(self, cursor: tuple[int, int, int, int, int]) -> dict[str, Any] | None:
        """What was added since ``cursor`` (None: nothing; ``{"reset": True}``: a new flight
        or thinned series: fetch the history again)."""
        rev, epoch, nt, ns, ne = cursor
        if (rev, epoch) != self.cursor()[:2]:
            return {"reset": True}
        if (nt, ns, ne) == (len(self.track), len(self.slots), len(self.events)):
            return None
        return {"track": _track_rows(self.track, nt, APPEND_TRACK_POINTS),
                "slots": [_slot_row(e) for e in self.slots[ns:]], "events": self.events[ne:],
                "mission": self.mission, "ended_t_s": self.ended_t}


def _get(s: dict[str, Any] | None, k: str) -> Any:
    return s.get(k) if s is not None else None


def _track_rows(track: Series, start: int, max_points: int) -> list[list[float]]:
    """[t, x, y, z] rows from index ``start``, evenly thinned to ``max_points`` (the last kept)."""
    n = len(track) - start
    if n <= 0:
        return []
    step = max(1, math.ceil(n / max_points))
    idx = list(range(start, len(track), step))
    if idx[-1] != len(track) - 1:
        idx.append(len(track) - 1)
    return [[round(track.t[i], 3), *(round(c, 3) for c in track.v[i][:3])] for i in idx]


def _slot_row(e: dict[str, Any]) -> dict[str, Any]:
    """A slot's figures for the charts (no plan, no users' positions)."""
    keys = ("slot", "t_s", "p_prop_w", "p_led_w", "p_cir_w", "p_tot_w", "ee_bit_j_hz",
            "sum_rate_bit_s_hz", "feasible", "n_active", "rates_bit_s_hz")
    return {k: e[k] for k in keys}


def _summary_rejected(summary: dict[str, Any], default: int | None) -> int | None:
    """Frames refused over the whole flight from ``summary.json`` (link + telemetry, the
    ``before_autopilot`` ones left out as in flight), else ``default``."""
    rej = summary.get("rejections")
    if not isinstance(rej, dict):
        return default
    total = 0
    for part in ("link", "telemetry"):
        d = rej.get(part)
        if isinstance(d, dict):
            total += sum(v for k, v in d.items() if count(v) is not None and k != "before_autopilot")
    return total


def _event_text(kind: str, detail: dict[str, Any]) -> str:
    """One short line for the banner: the event and its first few scalar details."""
    if kind == "phase" and isinstance(detail.get("phase_new"), str):
        return f"phase {detail['phase_new']}"[:MAX_TEXT]
    parts = [kind.replace("_", " ")]
    for k, v in detail.items():
        if k in ("failsafe", "mission", "values") or isinstance(v, dict | list):
            continue
        if isinstance(v, float):
            v = f"{v:.3g}"
        parts.append(f"{k} {v}")
        if len(parts) > 3:
            break
    return " · ".join(str(p) for p in parts)[:MAX_TEXT]
