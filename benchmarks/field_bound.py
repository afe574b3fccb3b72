"""The field profile's bound (docs/field.md): how much an allocator told the hidden conditions
could save over the best fixed orbit, before any learning.

Per N: every circle of :func:`vlc.alloc.orbit_search.orbit_grid` (hover included) is flown on
the field profile's *training* tasks (a stream of the training distribution that no reported
table draws) with greedy's LEDs and split; the **tuned orbit** is the circle of best mean
return there (the uninformed fixed heuristic, as benchmarks/orbit_sweep.py tunes the physical
one). The **wind-aware orbit** picks, per bin of the autopilot's wind estimate (observable),
the circle of best mean return of the training tasks in that bin. The **informed** allocator
is told each held-out task's conditions: it flies every circle on that task in the MDP with
its true conditions (CSI draws of a tuning seed, not the scoring one), keeps the best, and
splits the power robustly for the task's true CSI-error bound and noise instead of the design
ones (the circle is searched with that split too: on ``field-ambient`` a darker sortie lets the
split reach users from wider circles).
All are then scored like `uav-vlc evaluate` (held-out tasks, the same CSI draws for every
allocator). G = 1 - P_tot(informed) / P_tot(tuned orbit), paired over tasks.

Usage: python benchmarks/field_bound.py [--profile field] [--leds 10 20] [--train-tasks 60] [--tasks 20]
[--task-seed 0] [--out docs]
Writes docs/field_bound.md and docs/field_bound.json (``field_bound_seed<S>.*`` for a task seed S other
than 0: `uav-vlc evaluate --seed S`'s tasks and CSI draws; ``<profile>_bound*`` for another profile).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TUNE_SEED = 20_200_020  # the training-distribution stream the orbit is tuned on
WIND_BINS = (0.0, 2.0, 4.0, 6.0, 8.0, np.inf)
CLIMBS = (0.0, 3.0, 6.0, 9.0)


def bound_stem(profile_name: str, task_seed: int) -> str:
    """The file stem of the bound of ``profile_name`` on task seed ``task_seed`` in docs/:
    <profile>_bound[_seed<S>] (field_bound_seed2020, field_ambient_bound)."""
    return profile_name.replace("-", "_") + "_bound" + ("" if task_seed == 0 else f"_seed{task_seed}")


def tuning_tasks(params, n):  # type: ignore[no-untyped-def]
    from vlc.env import sample_tasks

    return sample_tasks(np.random.default_rng(TUNE_SEED), params, n)


def wind_bin(task) -> int:  # type: ignore[no-untyped-def]
    c = task.conditions
    est = float(np.hypot(*np.add(c.wind_mean_m_s, c.wind_estimate_error_m_s)))
    return int(np.searchsorted(WIND_BINS, est, side="right") - 1)


def label(choice) -> str:  # type: ignore[no-untyped-def]
    circle, margin = choice
    return circle.label() + ("" if margin == 0 else f", margin {margin:g} dB")


def run_n(n: int, args: argparse.Namespace) -> dict:  # type: ignore[type-arg]
    import torch

    from vlc.alloc.baselines import GreedyAllocator
    from vlc.alloc.orbit_search import (
        ResidualAllocator,
        WindAwareOrbit,
        actions_for,
        full_action,
        margin_raw,
        orbit_grid,
        search,
    )
    from vlc.env.orbit import margin_floor_db
    from vlc.experiments.evaluate import evaluate_allocators, held_out_tasks
    from vlc.experiments.stats import bootstrap_ci, ratio_ci
    from vlc.params import profile

    torch.set_num_threads(1)
    p = profile(args.profile).with_(led={"n_leds": n})
    circles = orbit_grid(p, climbs=CLIMBS)
    floor = margin_floor_db(p)
    margins = [m for m in args.margins if m >= floor - 1e-9]
    train = tuning_tasks(p, args.train_tasks)
    held = held_out_tasks(p, args.tasks, args.task_seed)
    t0 = time.perf_counter()
    # the uninformed heuristics choose a fixed margin too (every entry of --margins on every circle)
    tr_by_m = [search(p, train, actions_for(p, circles, np.full(len(train), margin_raw(m, floor))), seed=1)
               for m in margins]
    tr = {k: np.concatenate([r[k] for r in tr_by_m], 1) for k in tr_by_m[0]}
    choices = [(c, m) for m in margins for c in circles]  # the column order of tr
    tuned = int(np.argmax(tr["return"].mean(0)))
    bins = np.array([wind_bin(t) for t in train])
    by_bin = {}
    for b in range(len(WIND_BINS) - 1):
        sel = bins == b
        by_bin[b] = int(np.argmax(tr["return"][sel].mean(0))) if sel.any() else tuned
    table = tuple((float(WIND_BINS[b + 1]), choices[by_bin[b]][0]) for b in range(len(WIND_BINS) - 1))
    table_margin = [margin_raw(choices[by_bin[b]][1], floor) for b in range(len(WIND_BINS) - 1)]
    told = [p.with_(optics={"csi_error_rel": t.conditions.csi_error_rel},
                    comm={"noise_var_a2": p.comm.noise_var_a2 * t.conditions.noise_rel}) for t in held]
    acts = actions_for(p, circles, np.zeros(1))
    # told params carry the true noise as their sigma^2: the task's own ratio is then 1
    # (else the environment would scale the noise twice); CSI draws of the informed's own seeds
    pick = np.array([int(np.argmax(search(pt, [replace(t, conditions=replace(t.conditions, noise_rel=1.0))], acts,
                                          seed=101 + 1000 * i)["return"][0]))
                     for i, (pt, t) in enumerate(zip(told, held, strict=True))])
    search_s = time.perf_counter() - t0

    def score(allocs: list) -> dict:  # type: ignore[type-arg]
        return evaluate_allocators(allocs, p, held, seed=args.task_seed).per_task

    rows = {
        "greedy": score([GreedyAllocator(p)] * len(held)),
        "tuned orbit": score([ResidualAllocator(p, full_action(choices[tuned][0], p, margin_raw(choices[tuned][1], floor)),
                                                "tuned orbit")] * len(held)),
        "wind-aware orbit": score([WindAwareOrbit(p, table, table_margin)] * len(held)),
        "informed (circle only)": score([ResidualAllocator(p, full_action(circles[i], p)) for i in pick]),
        "informed": score([ResidualAllocator(pt, full_action(circles[i], p)) for pt, i in zip(told, pick, strict=True)]),
    }
    base = rows["tuned orbit"]
    summ = {}
    for name, r in rows.items():
        ratio = ratio_ci(r["p_tot"], base["p_tot"], paired=True) if name != "tuned orbit" else None
        summ[name] = {"feasible": bootstrap_ci(r["feasible"], seed=0).to_dict(),
                      "p_tot": bootstrap_ci(r["p_tot"], seed=0).to_dict(),
                      "p_prop": float(np.mean(r["p_prop"])), "p_led": float(np.mean(r["p_led"])),
                      "ratio_to_tuned": None if ratio is None else ratio.to_dict()}
    g = 1.0 - np.mean(rows["informed"]["p_tot"]) / np.mean(base["p_tot"])
    return {"n_leds": n, "circles": len(circles), "train_tasks": len(train), "tasks": len(held),
            "task_seed": int(args.task_seed),
            "margins_db": margins,
            "tuned": label(choices[tuned]), "tuned_circle": choices[tuned][0].__dict__,
            "tuned_margin_db": choices[tuned][1],
            "wind_aware": {f"{WIND_BINS[b]:g}-{WIND_BINS[b + 1]:g} m/s": label(choices[i]) for b, i in by_bin.items()},
            "wind_aware_table": [[u if math.isfinite(u) else None, c.__dict__] for u, c in table],
            "wind_aware_margins_db": [choices[by_bin[b]][1] for b in range(len(WIND_BINS) - 1)],
            "informed_picks": [circles[i].label() for i in pick], "search_s": search_s,
            "G": float(g), "rows": summ, "per_task": rows}


def main(argv: list[str] | None = None) -> int:
    from vlc.experiments.stats import fmt_interval

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="field", choices=("field", "field-ambient"))
    ap.add_argument("--leds", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--train-tasks", type=int, default=60)
    ap.add_argument("--margins", type=float, nargs="+", default=None,
                    help="SINR margins [dB] the tuned and wind-aware orbits choose from (default: 0 on field, "
                         "0 -3 -6 -10 -15 -20 on field-ambient; those below the profile's margin floor are dropped)")
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--task-seed", type=int, default=0, help="held-out task stream (uav-vlc evaluate --seed)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    if args.margins is None:
        args.margins = [0.0] if args.profile == "field" else [0.0, -3.0, -6.0, -10.0, -15.0, -20.0]
    stem = bound_stem(args.profile, args.task_seed)
    when = f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC"
    out = {"command": "python benchmarks/field_bound.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "date": when, "results": [run_n(n, args) for n in args.leds]}
    lines = [f"# Profile {args.profile}: the bound before learning", "",
             f"Command: `{out['command']}`; {when}; 2-core x86_64 Linux.", "",
             "See docs/field.md for the conditions and the protocol. Intervals: 95 % bootstrap over the "
             f"{args.tasks} held-out tasks of task seed {args.task_seed} (no training seed is involved; the ratio to the tuned orbit is paired).", ""]
    for r in out["results"]:
        lines += [f"## N = {r['n_leds']}", "",
                  f"{r['circles']} circles on {r['train_tasks']} training tasks; tuned orbit: **{r['tuned']}**. "
                  f"Wind-aware orbit (per wind-estimate bin): "
                  + "; ".join(f"{k}: {v}" for k, v in r["wind_aware"].items()) + ".", "",
                  "| allocator | feasible | P_tot [W] | P_prop [W] | P_led [W] | P_tot / tuned orbit |",
                  "|---|---|---|---:|---:|---|"]
        for name, s in r["rows"].items():
            ratio = "1" if s["ratio_to_tuned"] is None else fmt_interval(s["ratio_to_tuned"], 4)
            lines.append(f"| {name} | {fmt_interval(s['feasible'], 3)} | {fmt_interval(s['p_tot'], 4)} | "
                         f"{s['p_prop']:.1f} | {s['p_led']:.2f} | {ratio} |")
        lines += ["", f"**G = {100 * r['G']:.2f} %** (informed against the tuned orbit).", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(out, indent=1))
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
