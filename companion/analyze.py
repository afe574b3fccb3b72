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
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="flight directory (or a .tlog file)")
    p.add_argument("--no-plots", action="store_true", help="only regenerate summary.json")
    p.add_argument("--out", default=None, help="where to write (default: the flight directory)")


def tlog_flight(path: Path, sysid: int | None = None) -> dict[str, Any]:
    """Flight figures from a .tlog: autopilot LOCAL_POSITION_NED track (ENU), modes, arming."""
    from companion.frames import ned_to_enu
    from companion.tlog import read_tlog
    from companion.vehicle import flavor_of

    t, pos, vel = [], [], []
    modes: list[tuple[float, str]] = []
    flavor = None
    armed_any = False
    armed_last = False
    counts: dict[str, int] = {}
    for _t_us, m in read_tlog(path):
        typ = m.get_type()
        counts[typ] = counts.get(typ, 0) + 1
        if m.get_srcComponent() != 1:  # the autopilot (component 1) only
            continue
        if sysid is not None and m.get_srcSystem() != sysid:
            continue
        if typ == "HEARTBEAT" and m.autopilot in (3, 12):
            if flavor is None:
                flavor = flavor_of(m.autopilot)
                sysid = m.get_srcSystem()
            name = flavor.mode_name(m.custom_mode)
            if not modes or modes[-1][1] != name:
                modes.append((_t_us / 1e6, name))
            armed_last = bool(m.base_mode & 128)
            armed_any |= armed_last
        elif typ == "LOCAL_POSITION_NED":
            t.append(m.time_boot_ms / 1000.0)
            pos.append(ned_to_enu([m.x, m.y, m.z]))
            vel.append(ned_to_enu([m.vx, m.vy, m.vz]))
    ta = np.asarray(t)
    pa = np.asarray(pos).reshape(-1, 3)
    va = np.asarray(vel).reshape(-1, 3)
    out: dict[str, Any] = {"tlog_messages": int(sum(counts.values())), "message_types": len(counts),
                           "flavor": str(flavor.name) if flavor else None,
                           "modes": [name for _, name in modes], "armed_during_flight": armed_any,
                           "disarmed_at_end": not armed_last}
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


def analyze(path: str | Path, out: str | Path | None = None, plots: bool = True) -> dict[str, Any]:
    """Regenerate ``summary.json`` (and plots) for a flight; returns the summary."""
    from companion.mission import summarize
    from companion.plots import plot_flight
    from companion.records import read_journal, write_parquet

    p = Path(path)
    if p.is_file():
        d, tlog = p.parent, p
    else:
        d, tlog = p, p / "flight.tlog"
    if not d.exists():
        raise FileNotFoundError(f"no such flight directory: {str(d)!r}")
    o = Path(out) if out else d
    o.mkdir(parents=True, exist_ok=True)
    slots: list[dict[str, Any]] = []
    if (d / "slots.parquet").exists() and not p.is_file():
        import pyarrow.parquet as pq

        slots = pq.read_table(d / "slots.parquet").to_pylist()
    elif (d / "slots.jsonl").exists() and not p.is_file():
        slots = read_journal(d / "slots.jsonl")
        if slots:
            write_parquet(slots, o / "slots.parquet")
    events = read_journal(d / "events.jsonl") if not p.is_file() else []
    old: dict[str, Any] = {}
    if (d / "summary.json").exists() and not p.is_file():
        try:
            old = json.loads((d / "summary.json").read_text())
        except json.JSONDecodeError:
            old = {}
    summary: dict[str, Any] = dict(old)
    summary.update(summarize(slots, events))
    summary["slots"] = len(slots)
    track = np.zeros((0, 3))
    if tlog.exists():
        fl = tlog_flight(tlog)
        track = fl.pop("_track")
        summary["tlog"] = fl
        if not slots:  # flight part from the tlog alone
            for k in ("max_speed_m_s", "max_accel_m_s2", "home_error_m"):
                if k in fl:
                    summary[k] = fl[k]
    elif not slots:
        raise FileNotFoundError(f"{str(d)!r} holds neither slot records nor a flight.tlog")
    fs: dict[str, int] = {}
    for e in events:
        if e.get("event") in ("link_lost", "pilot_takeover", "low_battery", "planner_failure",
                              "allocator_fallback", "mode_lost_during_link_loss", "led_error"):
            fs[e["event"]] = fs.get(e["event"], 0) + 1
    if events:
        summary["failsafes"] = fs
    summary["analyzed_from"] = str(d)
    (o / "summary.json").write_text(json.dumps(_clean(summary), indent=2, sort_keys=True) + "\n")
    if plots:
        r_min = summary.get("r_min_bit_s_hz")
        plot_flight(o, slots, track, r_min if isinstance(r_min, int | float) else None)
    return summary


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
    try:
        s = analyze(args.path, args.out, plots=not args.no_plots)
    except (FileNotFoundError, ValueError) as exc:
        print(f"uav-vlc analyze: {exc}")
        return 2
    keys = ("slots", "mission_complete", "home_error_m", "feasible_slot_fraction",
            "mean_sum_rate_bit_s_hz", "mean_power_w", "max_speed_m_s", "max_accel_m_s2")
    for k in keys:
        if k in s:
            print(f"{k:28s} {s[k]}")
    return 0
