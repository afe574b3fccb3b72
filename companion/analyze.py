"""``uav-vlc analyze DIR``: re-read a flight's files, regenerate summary.json and plots.

Works from what is there: ``slots.parquet`` (or the crash-safe ``slots.jsonl``),
``events.jsonl`` and ``flight.tlog``. With a ``.tlog`` alone (a path to the file or a
directory holding only it) the flight part is rebuilt: track, speed and acceleration
from the vehicle's LOCAL_POSITION_NED, modes, arming, home error.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from companion.journal_check import Skipped, checked, event_problem, finite, slot_problem

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="flight directory (or a .tlog file)")
    p.add_argument("--no-plots", action="store_true", help="only regenerate summary.json")
    from companion.cli import out_dir

    p.add_argument("--out", type=out_dir, default=None, help="where to write (default: the flight directory)")


def _speedup_of(records: list[tuple[int, Any]], sysid: int | None) -> float:
    """The flight's speed-up (vehicle seconds per tlog wall second) when it is not known:
    the median over the autopilot's LOCAL_POSITION_NED of the vehicle time that passed in
    one wall second (a minority of injected frames does not move a median)."""
    pts = [(t_us / 1e6, m.time_boot_ms / 1000.0) for t_us, m in records
           if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1
           and (sysid is None or m.get_srcSystem() == sysid)]
    ratios = []
    j = 0
    for i in range(len(pts)):
        while j < len(pts) and pts[j][0] - pts[i][0] < 1.0:
            j += 1
        if j >= len(pts):
            break
        ratios.append((pts[j][1] - pts[i][1]) / (pts[j][0] - pts[i][0]))
    ratios = [r for r in ratios if math.isfinite(r) and r > 0]
    return float(np.median(ratios)) if ratios else 1.0


#: what an autopilot sends and the companion never does
_TELEMETRY = frozenset({"LOCAL_POSITION_NED", "HOME_POSITION", "SYS_STATUS", "BATTERY_STATUS",
                        "EXTENDED_SYS_STATE", "STATUSTEXT", "COMMAND_ACK"})


def _telemetry(m: Any) -> bool:
    t = m.get_type()
    return t in _TELEMETRY or (t == "HEARTBEAT" and m.type != 18)  # 18: MAV_TYPE_ONBOARD_CONTROLLER


def tlog_flight(path: Path, sysid: int | None = None, speedup: float | None = None,
                lockstep: bool = False) -> dict[str, Any]:
    """Flight figures from a .tlog: autopilot LOCAL_POSITION_NED track (ENU), modes, arming.

    The tlog holds every frame the companion received, those it refused included: each one
    goes through the same checks as in flight (:class:`~companion.vehicle.VehicleState`:
    the autopilot's own system and component, finite, physical bounds, plausible jumps on
    the mission clock = tlog time x ``speedup``, from events.jsonl or estimated; for a
    ``lockstep`` flight, whose tlog times are wall times unrelated to mission time, the
    vehicle's own clock: the newest time_boot_ms of the autopilot's positions); only the
    accepted positions make the track, and ``rejected`` counts the others by reason. The
    companion's own frames (the sender of its ONBOARD_CONTROLLER heartbeat, telemetry
    types excepted: the companion sends none) are skipped. The replay is silent: what the
    flight's messages said (mode changes, the autopilot's texts, refusals) was logged when
    they arrived, and is not logged again."""
    from companion.tlog import read_tlog
    from companion.vehicle import VehicleState

    records = list(read_tlog(path))
    k = 1.0 if lockstep else float(speedup) if speedup and speedup > 0 else _speedup_of(records, sysid)
    now = [0.0]
    st = VehicleState(target_system=sysid or 0, clock=lambda: now[0] * k, replay=True)  # silent
    vehicle_t = 0.0
    own: tuple[int, int] | None = None
    modes: list[tuple[float, str]] = []
    armed_any = False
    armed_last = False
    counts: dict[str, int] = {}
    for _t_us, m in records:
        typ = m.get_type()
        counts[typ] = counts.get(typ, 0) + 1
        src = (m.get_srcSystem(), m.get_srcComponent())
        if own is None and typ == "HEARTBEAT" and m.type == 18 and src[1] != 1:  # MAV_TYPE_ONBOARD_CONTROLLER
            own = src
        if src == own and not _telemetry(m):
            continue  # ours (a frame of another sender with our ids is checked like in flight)
        if not lockstep:
            now[0] = _t_us / 1e6
        elif typ == "LOCAL_POSITION_NED" and src[1] == 1 and (sysid is None or src[0] == sysid):
            tv = m.time_boot_ms / 1000.0
            if vehicle_t == 0.0 or 0.0 < tv - vehicle_t < 5.0:  # a forged time far ahead does not move it
                vehicle_t = tv
            now[0] = vehicle_t
        st.on_message(m)
        if typ == "HEARTBEAT" and st.flavor is not None and st.is_from_autopilot(m):
            name = st.flavor.mode_name(m.custom_mode)
            if not modes or modes[-1][1] != name:
                modes.append((_t_us / 1e6, name))
            armed_last = bool(m.base_mode & 128)
            armed_any |= armed_last
    flavor = st.flavor
    t = [s.t_s for s in st.history]
    pos = [s.pos_m for s in st.history]
    vel = [s.vel_m_s for s in st.history]
    ta = np.asarray(t)
    pa = np.asarray(pos).reshape(-1, 3)
    va = np.asarray(vel).reshape(-1, 3)
    out: dict[str, Any] = {"tlog_messages": int(sum(counts.values())), "message_types": len(counts),
                           "flavor": str(flavor.name) if flavor else None,
                           "modes": [name for _, name in modes], "armed_during_flight": armed_any,
                           "disarmed_at_end": not armed_last,
                           "rejected": st.rejections.as_dict(), "speedup": round(k, 3)}
    if len(ta) >= 2:
        order = np.argsort(ta, kind="stable")
        ta, pa, va = ta[order], pa[order], va[order]
        speed = np.linalg.norm(va, axis=1)
        acc = 0.0
        j = 0
        for i in range(len(ta)):
            while j < len(ta) and ta[j] - ta[i] < 0.2:
                j += 1
            if j >= len(ta):
                break
            acc = max(acc, float(np.linalg.norm(va[j] - va[i]) / (ta[j] - ta[i])))
        out.update({"flight_time_s": float(ta[-1] - ta[0]), "max_speed_m_s": float(speed.max()),
                    "max_accel_m_s2": acc, "max_altitude_m": float(pa[:, 2].max()),
                    "final_pos_enu_m": pa[-1].tolist(),
                    "home_error_m": float(np.linalg.norm(pa[-1]))})
    out["_track"] = pa
    return out


class NotAFlightLog(ValueError):
    """The path given to ``analyze`` holds no flight (one-line message)."""


def _read_slots(d: Path, skipped: dict[str, Skipped]) -> tuple[list[dict[str, Any]], str]:
    """Slot records of a flight directory and where they came from (Parquet when pyarrow
    is there and the file reads, else the JSON-lines journal, which holds the same records);
    records with bad values are skipped and counted in ``skipped``."""
    from companion.records import iter_journal

    pq_path = d / "slots.parquet"
    if pq_path.exists():
        try:
            import pyarrow.parquet as pq
        except ImportError:
            pass
        else:
            try:
                rows = pq.read_table(pq_path).to_pylist()
            except Exception as exc:  # a torn or foreign file: the journal has the same records
                log.warning("slots.parquet unreadable (%s: %s); reading slots.jsonl", type(exc).__name__,
                            str(exc)[:80])
            else:
                return checked(((i, r, "") for i, r in enumerate(rows, 1)), "slots.parquet",
                                slot_problem, skipped, "row"), "slots.parquet"
    if (d / "slots.jsonl").exists():
        return checked(iter_journal(d / "slots.jsonl"), "slots.jsonl", slot_problem, skipped), "slots.jsonl"
    return [], ""


def mission_state(slots: list[dict[str, Any]], events: list[dict[str, Any]]) -> dict[str, Any]:
    """``mission_complete`` and ``home_error_m`` from the logs themselves (for a flight
    without a summary.json): complete when every slot 0 .. L-1 was flown, L being a slot's
    index plus its ``slots_left``; the home error the companion measured at landing (its
    ``landed`` event)."""
    out: dict[str, Any] = {}
    if slots and "slots_left" in slots[0]:
        n = int(slots[0]["slot"]) + int(slots[0]["slots_left"])
        flown = {int(r["slot"]) for r in slots}
        out["mission_complete"] = len(flown) >= n and all(i in flown for i in range(n))
    landed = [e for e in events if e.get("event") == "landed" and e.get("home_error_m") is not None]
    if landed:
        out["home_error_m"] = float(landed[-1]["home_error_m"])
    return out


def _old_summary(d: Path) -> dict[str, Any]:
    """The flight's own summary.json, if it reads as a JSON object (else nothing, logged)."""
    p = d / "summary.json"
    if not p.exists():
        return {}
    try:
        old = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: not UTF-8, not JSON
        log.warning("summary.json unreadable (%s); regenerated from the records", type(exc).__name__)
        return {}
    if not isinstance(old, dict):
        log.warning("summary.json is not a JSON object; regenerated from the records")
        return {}
    return old


def analyze(path: str | Path, out: str | Path | None = None, plots: bool = True,
            report: dict[str, Any] | None = None) -> dict[str, Any]:
    """Regenerate ``summary.json`` (and plots) for a flight; returns the summary.

    Everything is read and checked before anything is written: a path that holds no
    flight (no slot records, no tlog with MAVLink messages in it) raises
    :class:`NotAFlightLog` and writes nothing. Records with bad values (a slot of 1e999 or
    null, a string for a number, NaN, a torn last line) are skipped and counted
    (``summary["skipped_records"]``); the good ones are analysed. ``report`` (optional)
    receives ``skipped`` (:class:`Skipped` by file) and ``failures`` (``{file: error}`` of
    what could not be written, each write guarded on its own)."""
    from companion.mission import summarize
    from companion.outputs import FinalWrites, atomic_write
    from companion.plots import plot_flight
    from companion.records import iter_journal, write_parquet

    p = Path(path)
    if p.is_file():
        d, tlog = p.parent, p
    else:
        d, tlog = p, p / "flight.tlog"
    if not d.exists():
        raise FileNotFoundError(f"no such flight directory: {str(d)!r}")
    skipped: dict[str, Skipped] = {}
    slots, source = ([], "") if p.is_file() else _read_slots(d, skipped)
    events = checked(iter_journal(d / "events.jsonl"), "events.jsonl", event_problem, skipped) \
        if not p.is_file() and (d / "events.jsonl").exists() else []
    fl: dict[str, Any] = {}
    if tlog.is_file():
        start = next((e for e in events if e.get("event") == "start"), {})
        fl = tlog_flight(tlog, speedup=start.get("speedup"), lockstep=bool(start.get("lockstep")))
        if not fl["tlog_messages"]:
            if p.is_file():
                raise NotAFlightLog(f"{str(p)!r} is not a flight log (no MAVLink messages in it); "
                                    f"give a flight directory or its flight.tlog")
            fl = {}
    if not slots and not fl:
        bad = f" ({'; '.join(sk.line() for sk in skipped.values())})" if skipped else ""
        raise NotAFlightLog(f"{str(p)!r} holds no flight: neither slot records (slots.jsonl, "
                            f"slots.parquet) nor a flight.tlog with MAVLink messages{bad}")
    summary: dict[str, Any] = dict(_old_summary(d)) if not p.is_file() else {}
    summary.update(summarize(slots, events))
    summary["slots"] = len(slots) if (slots or source) else None  # None: a tlog alone
    for k, v in mission_state(slots, events).items():
        summary.setdefault(k, v)
    track = np.zeros((0, 3))
    if fl:
        track = fl.pop("_track")
        summary["tlog"] = fl
        if not slots:  # flight part from the tlog alone
            for k in ("max_speed_m_s", "max_accel_m_s2", "home_error_m"):
                if k in fl:
                    summary[k] = fl[k]
        summary.setdefault("home_error_m", fl.get("home_error_m"))
    fs: dict[str, int] = {}
    for e in events:
        if e.get("event") in ("link_lost", "pilot_takeover", "low_battery", "planner_failure",
                              "allocator_fallback", "mode_lost_during_link_loss", "led_error"):
            fs[e["event"]] = fs.get(e["event"], 0) + 1
    if events:
        summary["failsafes"] = fs
    if not p.is_file() and (d / "transitions.jsonl").exists():
        summary["transitions"] = transitions_summary(d / "transitions.jsonl")
    summary["analyzed_from"] = str(d)
    summary["skipped_records"] = {name: sk.as_dict() for name, sk in skipped.items()}
    o = Path(out) if out else d
    o.mkdir(parents=True, exist_ok=True)
    final = FinalWrites()  # each file on its own; `run` says what failed, in one line
    if source == "slots.jsonl":
        final.run("slots.parquet", lambda: write_parquet(slots, o / "slots.parquet"))
    if plots:
        r_min = summary.get("r_min_bit_s_hz")
        fails: dict[str, str] = {}
        final.run("plots", lambda: plot_flight(o, slots, track, r_min if finite(r_min) else None, fails))
        final.failures.update(fails)
    text = json.dumps(_clean(summary), indent=2, sort_keys=True) + "\n"
    final.run("summary.json", lambda: atomic_write(o / "summary.json", text))
    if report is not None:
        report["skipped"] = skipped
        report["failures"] = final.failures
    return summary


def transitions_summary(path: Path) -> dict[str, Any]:
    """What the transition journal holds (companion/transitions.py): slots, those the policy
    itself decided, slots with measured power, corrupt lines; or why it cannot be read."""
    from companion.transitions import TransitionError, read_transitions

    try:
        head, slots, bad = read_transitions(path)
    except TransitionError as exc:
        return {"error": str(exc)}
    return {"slots": len(slots), "corrupt_lines": bad, "policy": (head.get("policy") or {}).get("name"),
            "decided_by_policy": sum(1 for x in slots if x.get("action_raw") is not None),
            "measured_power": sum(1 for x in slots if x.get("p_battery_w") is not None)}


# console lines of ``uav-vlc analyze``: key, label, format, unit
REPORT: tuple[tuple[str, str, str, str], ...] = (
    ("slots", "slots flown", "d", ""),
    ("mission_complete", "mission complete", "", ""),
    ("home_error_m", "home error", ".2f", "m"),
    ("feasible_slot_fraction", "feasible slots", ".1%", ""),
    ("mean_sum_rate_bit_s_hz", "mean sum rate", ".3f", "bit/s/Hz"),
    ("mean_power_w", "mean power", ".1f", "W"),
    ("mean_p_battery_w", "measured power", ".1f", "W"),
    ("energy_efficiency_bit_j_hz", "energy efficiency", ".4f", "bit/J/Hz"),
    ("max_speed_m_s", "max speed", ".2f", "m/s"),
    ("max_accel_m_s2", "max acceleration", ".2f", "m/s^2"),
)


def report_lines(s: dict[str, Any]) -> list[str]:
    """The summary's headline figures, rounded, with units (``unknown`` when absent)."""
    lines = []
    for key, label, fmt, unit in REPORT:
        v = s.get(key)
        if isinstance(v, bool) or v is None or not fmt:
            text = "unknown" if v is None else ("yes" if v is True else "no" if v is False else str(v))
        elif isinstance(v, int | float) and math.isfinite(v):
            text = format(v, fmt) + (f" {unit}" if unit else "")
        else:
            text = "unknown"
        lines.append(f"{label:18s} {text}")
    return lines


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def run(args: argparse.Namespace) -> int:
    """0 analysed (bad records skipped and said), 2 nothing to analyse or unreadable, 1 an
    output could not be written; every problem one line, never a traceback."""
    from companion.outputs import reason

    report: dict[str, Any] = {}
    try:
        s = analyze(args.path, args.out, plots=not args.no_plots, report=report)
    except (FileNotFoundError, ValueError) as exc:
        print(f"uav-vlc analyze: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable input, an output directory that cannot be made
        where = f" {exc.filename!r}" if exc.filename else ""
        print(f"uav-vlc analyze: cannot use{where}: {reason(exc)}", file=sys.stderr)
        return 2
    for sk in report.get("skipped", {}).values():
        print(f"uav-vlc analyze: {sk.line()}", file=sys.stderr)
    print("\n".join(report_lines(s)))
    failures = report.get("failures") or {}
    if failures:
        print("uav-vlc analyze: not written: " + "; ".join(
            f"{name} ({reason(text=err)})" for name, err in failures.items()), file=sys.stderr)
        return 1
    return 0
