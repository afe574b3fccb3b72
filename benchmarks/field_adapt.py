"""The field profile's goals (docs/field.md): the learned allocators after K updates on one earlier
sortie of the same task, against the tuned orbit, the simple adaptive heuristic and the bound.

Per N: 20 held-out tasks (`vlc.experiments.evaluate.held_out_tasks`, seed 0: `uav-vlc evaluate`'s
stream), the protocol of `uav-vlc evaluate --adapt K` (vlc/experiments/adaptation.py): sortie 1
flown by the policy as it is, K updates on it, sortie 2 scored (the same CSI draws for every
allocator and K). Rows: the tuned orbit, orbit-fit (the weight/drag fit, K = 1), the informed
bound (docs/field_bound.json's per-task numbers, same tasks and draws), SAC fine-tuned by K SAC
updates and Meta-SAC adapted by K context steps, every training seed's model
(vlc/models/<algo>_field_n<N>_k4_s<S>.pt). Learned rows: mean over seeds of the per-seed task
means, 95 % interval over seeds and tasks (`hierarchical_ci`: with 3 seeds the t interval over
the seed means). Ratios and differences are paired over tasks within a seed.

Usage: python benchmarks/field_adapt.py [--leds 10 20] [--tasks 20] [--seeds 1 2 3] [--ks 0 1 5]
Writes docs/field_adapt.md and docs/field_adapt.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _fmt(iv: Any, d: int = 3) -> str:
    return f"{iv.mean:.{d}f} [{iv.low:.{d}f}, {iv.high:.{d}f}]"


def run_n(n: int, args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from vlc.alloc.policy import MODELS_DIR
    from vlc.experiments.evaluate import evaluate
    from vlc.params import profile

    torch.set_num_threads(1)
    p = profile("field").with_(led={"n_leds": n})
    t0 = time.perf_counter()
    rows: dict[str, list[dict[str, list[float]]]] = {
        "tuned orbit": [evaluate("orbit", p, args.tasks, 0).per_task],
        "orbit-fit (K = 1)": [evaluate("orbit-fit", p, args.tasks, 0, adapt=1).per_task],
    }
    bound = ROOT / "docs" / "field_bound.json"
    if bound.is_file():
        for r in json.loads(bound.read_text())["results"]:
            if r["n_leds"] == n and r["tasks"] == args.tasks:
                rows["wind-aware orbit"] = [r["per_task"]["wind-aware orbit"]]
                rows["informed (bound)"] = [r["per_task"]["informed"]]
    for algo in ("sac", "meta-sac"):
        for k in args.ks:
            runs = []
            for seed in args.seeds:
                f = MODELS_DIR / f"{algo}_field_n{n}_k4_s{seed}.pt"
                if f.is_file():
                    runs.append(evaluate(str(f), p, args.tasks, 0, adapt=k).per_task)
            if runs:
                rows[f"{algo} K = {k}"] = runs
        print(f"N={n}: {algo} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    return {"n_leds": n, "rows": rows, "wall_s": time.perf_counter() - t0}


def summarise(res: dict[str, Any], seeds_wanted: int) -> tuple[list[str], dict[str, Any]]:
    from vlc.experiments.stats import bootstrap_ci, hierarchical_ci

    rows = res["rows"]
    orbit_p = np.asarray(rows["tuned orbit"][0]["p_tot"])
    orbit_f = float(np.mean(rows["tuned orbit"][0]["feasible"]))
    inf_p = np.asarray(rows["informed (bound)"][0]["p_tot"]) if "informed (bound)" in rows else None
    g = None if inf_p is None else 1.0 - inf_p.mean() / orbit_p.mean()
    lines = [f"## N = {res['n_leds']}", "",
             "| allocator | seeds | feasible | P_tot [W] | P_tot / tuned orbit | share of G closed |",
             "|---|---:|---|---|---|---|"]
    out: dict[str, Any] = {"G": g}
    for name, runs in rows.items():
        ratios = [np.asarray(r["p_tot"]) / orbit_p for r in runs]  # per task, paired with the orbit
        if len(runs) > 1:
            f_ci = hierarchical_ci([np.asarray(r["feasible"]) for r in runs])
            p_ci = hierarchical_ci([np.asarray(r["p_tot"]) for r in runs])
            r_ci = hierarchical_ci(ratios)
        else:
            f_ci, p_ci, r_ci = (bootstrap_ci(runs[0]["feasible"]), bootstrap_ci(runs[0]["p_tot"]),
                                bootstrap_ci(ratios[0]))
        closed = "-" if g is None or g <= 0 else f"{100 * (1 - r_ci.mean) / g:.0f} %"
        lines.append(f"| {name} | {len(runs)} | {_fmt(f_ci)} | {_fmt(p_ci, 1)} | {_fmt(r_ci, 4)} | {closed} |")
        out[name] = {"seeds": len(runs), "feasible": f_ci.to_dict(), "p_tot": p_ci.to_dict(),
                     "ratio_to_orbit": r_ci.to_dict(), "feasible_minus_orbit": f_ci.mean - orbit_f}
    lines += ["", f"G (informed vs tuned orbit, these tasks) = {100 * g:.2f} %." if g is not None else
              "G: docs/field_bound.json missing for these tasks.", ""]
    # the adaptation goals: K = 5 against K = 0, and against SAC fine-tuned with the same data and updates
    for a, b in (("meta-sac K = 5", "meta-sac K = 0"), ("meta-sac K = 5", "sac K = 5"), ("sac K = 5", "sac K = 0")):
        if a in rows and b in rows and len(rows[a]) == len(rows[b]):
            d = hierarchical_ci([np.asarray(x["p_tot"]) - np.asarray(y["p_tot"]) for x, y in zip(rows[a], rows[b], strict=True)])
            df = hierarchical_ci([np.asarray(x["feasible"]) - np.asarray(y["feasible"])
                                  for x, y in zip(rows[a], rows[b], strict=True)])
            lines.append(f"- {a} minus {b}: P_tot {_fmt(d, 2)} W, feasible {_fmt(df, 4)} "
                         f"(paired over tasks, {len(rows[a])} seeds)")
            out[f"{a} - {b}"] = {"p_tot": d.to_dict(), "feasible": df.to_dict()}
    lines.append("")
    return lines, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leds", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--ks", type=int, nargs="+", default=[0, 1, 5])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    when = f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC"
    cmd = "python benchmarks/field_adapt.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = ["# Field profile: adaptation between sorties", "", f"Command: `{cmd}`; {when}; 2-core x86_64 Linux.",
             "", "Protocol and reading: docs/field.md. Intervals 95 %: learned rows over training seeds and "
             "tasks, one-run rows over tasks (bootstrap).", ""]
    out: dict[str, Any] = {"command": cmd, "date": when, "results": []}
    for n in args.leds:
        res = run_n(n, args)
        ls, summ = summarise(res, len(args.seeds))
        lines += ls
        out["results"].append({"n_leds": n, "summary": summ, "per_task": res["rows"], "wall_s": res["wall_s"]})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "field_adapt.json").write_text(json.dumps(out, indent=1))
    (args.out / "field_adapt.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
