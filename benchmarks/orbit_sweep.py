"""Sweep of the orbit demonstrator's circle (vlc.alloc.baselines.OrbitAllocator).

The learned allocators are initialised by cloning the orbit demonstrator, so its circle
sets how much propulsion power they can save: Zeng's rotorcraft needs 168.5 W to hover,
150.6 W at 4 m/s, 143.6 W at 5 m/s. A faster circle needs a wider one (the planner flies
at most 0.4 a_max = 2.4 m/s^2, and v^2 / r must stay about there) and a wider one needs a
higher one (every user inside the field of view). Each setting flies the validation tasks
(`vlc.alloc.train.validation_tasks`, which neither training nor any reported table
uses), one 60-slot mission each, float64 env; greedy on the same tasks for reference.

Usage: python benchmarks/orbit_sweep.py [--tasks 20] [--leds 10 20] [--out docs]
Writes docs/orbit_sweep.md and docs/orbit_sweep.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# (radius m, speed m/s): v^2 / r from 2.0 to 2.6 m/s^2; each with climbs of 2-8 m
CIRCLES = ((6.5, 4.0), (8.0, 4.5), (10.0, 4.5), (10.0, 5.0), (12.0, 5.0), (12.0, 5.5), (14.0, 6.0))
CLIMBS = (2.0, 4.0, 6.0, 8.0)


def main(argv: list[str] | None = None) -> int:
    from vlc.alloc.baselines import GreedyAllocator, OrbitAllocator
    from vlc.alloc.train import validation_tasks
    from vlc.experiments.evaluate import evaluate_allocators
    from vlc.params import physical

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--leds", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)

    when = f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC"
    lines = ["# Orbit demonstrator: circle sweep", "",
             f"Command: `python benchmarks/orbit_sweep.py --tasks {args.tasks} --leds "
             f"{' '.join(map(str, args.leds))}`; {when}; 2-core x86_64.", "",
             f"{args.tasks} validation tasks per N (`vlc.alloc.train.validation_tasks`: not the held-out "
             "stream of the reported tables), physical profile, one 60-slot mission each. dP_tot: mean "
             "P_tot against greedy's on the same tasks. Single deterministic evaluation per cell (no "
             "training seed is involved), so no interval.", ""]
    out: dict[str, object] = {}
    for n in args.leds:
        params = physical().with_(led={"n_leds": n})
        tasks = validation_tasks(params, args.tasks)

        def run(alloc: object, params: object = params, tasks: list = tasks) -> tuple[float, float]:
            r = evaluate_allocators([alloc] * len(tasks), params, tasks, seed=0).per_task  # type: ignore[list-item]
            return float(np.mean(r["feasible"])), float(np.mean(r["p_tot"]))

        gf, gp = run(GreedyAllocator(params))
        rows = []
        lines += [f"## N = {n}", "", f"greedy: feasible {gf:.3f}, P_tot {gp:.1f} W", "",
                  "| radius [m] | speed [m/s] | v^2/r [m/s^2] | climb [m] | feasible | P_tot [W] | dP_tot vs greedy |",
                  "|---:|---:|---:|---:|---:|---:|---:|"]
        for radius, speed in CIRCLES:
            for climb in CLIMBS:
                f, pt = run(OrbitAllocator(params, orbit_radius_m=radius, orbit_speed_m_s=speed,
                                           orbit_climb_m=climb))
                rows.append({"radius_m": radius, "speed_m_s": speed, "climb_m": climb,
                             "feasible": f, "p_tot_w": pt})
                lines.append(f"| {radius:g} | {speed:g} | {speed ** 2 / radius:.2f} | {climb:g} | {f:.3f} | "
                             f"{pt:.1f} | {100 * (pt / gp - 1):+.1f} % |")
                print(f"N={n} r={radius} v={speed} climb={climb}: feasible {f:.3f}, P_tot {pt:.1f} W", flush=True)
        out[f"n{n}"] = {"greedy": {"feasible": gf, "p_tot_w": gp}, "orbits": rows}
        lines.append("")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "orbit_sweep.json").write_text(json.dumps(out, indent=1))
    (args.out / "orbit_sweep.md").write_text("\n".join(lines))
    print(f"wrote {args.out / 'orbit_sweep.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
