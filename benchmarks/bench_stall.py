"""The longest stop of the companion after which the mission still resumes.

``uav-vlc fly`` flies the bundled mock (its own process, wall time at speed-up 2, the
autopilot parameters docs/deploy.md sets) and is stopped mid-mission (SIGSTOP ... SIGCONT,
as a frozen process or a starved machine would stop it) for a range of durations; for each
flavour and duration: did the mission resume and complete, which failsafes fired, and the
vehicle's end from its own telemetry (a second MAVLink client). Writes the table to
docs/bench_stall.md between the benchmark markers.

    python benchmarks/bench_stall.py [--stops 1,2,4,8,16,32] [--flavors px4,ardupilot]
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import os
import platform
import re
import signal
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEEDUP = 2.0
SLOTS = 10
AFTER_SLOTS = 3


async def one(flavor: str, stop_mission_s: float) -> dict:
    import numpy as np

    from tests.companion.fly_process import fly_process

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        async with fly_process(tmp, flavor, capture=False, lockstep=False, speedup=SPEEDUP,
                               mock_args=["--deploy-params"], slots=SLOTS) as f:
            await f.wait_slots(AFTER_SLOTS, timeout_s=300)
            os.kill(f.proc.pid, signal.SIGSTOP)
            await asyncio.sleep(stop_mission_s / SPEEDUP)
            os.kill(f.proc.pid, signal.SIGCONT)
            code = await f.wait_exit(600.0)
            st = f.gcs.state
            for _ in range(100):  # the autopilot may still be landing the vehicle
                if not st.armed:
                    break
                await asyncio.sleep(0.1)
            end = {"armed": st.armed, "mode": st.mode_name,
                   "home_error_m": round(float(np.linalg.norm(st.pos_m - st.home_enu_m)), 2)}
        s = json.loads((f.out / "summary.json").read_text()) if (f.out / "summary.json").exists() else {}
    return {"flavor": flavor, "stop_s": stop_mission_s, "exit": code, "complete": s.get("mission_complete"),
            "slots": s.get("slots"), "own_stall_max_s": max(s.get("own_stalls_s") or [0.0]),
            "failsafes": s.get("failsafes", {}), "end": end}


def table(rows: list[dict]) -> str:
    out = ["| flavour | stop [mission s] | mission resumed and completed | exit | failsafes | vehicle at the end (own telemetry) |",
           "| --- | ---: | :---: | ---: | --- | --- |"]
    for r in rows:
        fs = ", ".join(f"{k} {v}" for k, v in sorted(r["failsafes"].items())) or "none"
        e = r["end"]
        out.append(f"| {r['flavor']} | {r['stop_s']:g} | {'yes' if r['complete'] else 'no'} | {r['exit']} | {fs} | "
                   f"{'armed' if e['armed'] else 'disarmed'}, {e['mode']}, {e['home_error_m']} m from home |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--stops", default="1,2,4,8,16,32", help="stops of the companion [mission s]")
    ap.add_argument("--flavors", default="px4,ardupilot")
    args = ap.parse_args()
    rows = []
    for flavor in args.flavors.split(","):
        for stop in (float(x) for x in args.stops.split(",")):
            r = asyncio.run(one(flavor, stop))
            print(json.dumps(r), flush=True)
            rows.append(r)
    longest = {fl: max((r["stop_s"] for r in rows if r["flavor"] == fl and r["complete"]), default=None)
               for fl in args.flavors.split(",")}
    body = (f"Command: `python benchmarks/bench_stall.py --stops {args.stops} --flavors {args.flavors}`  \n"
            f"Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; machine: {os.cpu_count()} cores "
            f"({platform.machine()}), Python {platform.python_version()}. Mock and companion on wall time at "
            f"speed-up {SPEEDUP:g}, {SLOTS} slots, the stop after slot {AFTER_SLOTS}, docs/deploy.md's "
            "parameters.\n\n" + table(rows) + "\n\nLongest stop after which the mission resumed: "
            + ", ".join(f"{fl} {v:g} s" if v is not None else f"{fl} none" for fl, v in longest.items()) + ".\n")
    doc = ROOT / "docs" / "bench_stall.md"
    text = doc.read_text() if doc.exists() else "# Stops of the companion mid-mission\n\n<!-- bench:start -->\n<!-- bench:end -->\n"
    text = re.sub(r"<!-- bench:start -->.*<!-- bench:end -->", "<!-- bench:start -->\n" + body + "<!-- bench:end -->",
                  text, flags=re.S)
    doc.write_text(text)
    print(f"wrote {doc}")


if __name__ == "__main__":
    main()
