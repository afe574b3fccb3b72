"""The field profile's goals (docs/field.md): the learned allocators after K updates on one earlier
sortie of the same task, against the tuned orbit, the simple adaptive heuristic and the bound.

Per N: 20 held-out tasks (`vlc.experiments.evaluate.held_out_tasks`, `--task-seed`, default 0:
`uav-vlc evaluate`'s stream, the bound's tasks), the protocol of `uav-vlc evaluate --adapt K` (vlc/experiments/adaptation.py): sortie 1
flown by the policy as it is, K updates on it, sortie 2 scored (the same CSI draws for every
allocator and K). Rows: the tuned orbit, the wind-aware orbit (`orbit-wind`, the field models'
demonstrator), orbit-fit (the weight/drag fit, K = 1), the informed
bound (docs/field_bound.json's, or docs/field_bound_seed<S>.json's, per-task numbers: same tasks
and draws; without the latter the share of G is against G of task seed 0), SAC fine-tuned by K SAC
updates and Meta-SAC adapted by K context steps, every training seed's model
(vlc/models/<algo>_field_n<N>_k4_s<S>.pt). Learned rows: mean over seeds of the per-seed task
means, 95 % interval over seeds and tasks (`hierarchical_ci`: with 3 seeds the t interval over
the seed means). Ratios and differences are paired over tasks within a seed.

Usage: python benchmarks/field_adapt.py [--profile field] [--leds 10 20] [--tasks 20] [--task-seed 0] [--seeds 1 2 3]
[--ks 0 1 5]
Writes docs/field_adapt.md and docs/field_adapt.json (docs/field_ambient_adapt.* with --profile field-ambient,
whose models are vlc/models/<algo>_field-ambient_n<N>_k4_s<S>.pt and whose bound is
docs/field_ambient_bound_seed<S>.json).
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


def finished(model: Path) -> bool:
    """A policy file whose training run finished (its record says so; a run still going or
    killed writes ``final: false``)."""
    rec = model.with_suffix(".json")
    return model.is_file() and rec.is_file() and json.loads(rec.read_text())["info"].get("final") is not False


def run_n(n: int, args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from vlc.alloc.policy import MODELS_DIR
    from vlc.experiments.evaluate import evaluate
    from vlc.params import profile

    torch.set_num_threads(1)
    p = profile(args.profile).with_(led={"n_leds": n})
    t0 = time.perf_counter()
    ts = args.task_seed
    rows: dict[str, list[dict[str, list[float]]]] = {
        "tuned orbit": [evaluate("orbit", p, args.tasks, ts).per_task],
        "wind-aware orbit": [evaluate("orbit-wind", p, args.tasks, ts).per_task],
        "orbit-fit (K = 1)": [evaluate("orbit-fit", p, args.tasks, ts, adapt=1).per_task],
    }
    g_ref = None
    from field_bound import bound_stem

    bound = ROOT / "docs" / f"{bound_stem(args.profile, ts)}.json"
    if not bound.is_file():  # G of task seed 0 as the reference
        bound = ROOT / "docs" / f"{bound_stem(args.profile, 0)}.json"
    if bound.is_file():
        bts = int(json.loads(bound.read_text())["results"][0].get("task_seed", 0))
        for r in json.loads(bound.read_text())["results"]:
            if r["n_leds"] == n and r["tasks"] == args.tasks:
                inf, orb = np.asarray(r["per_task"]["informed"]["p_tot"]), np.asarray(r["per_task"]["tuned orbit"]["p_tot"])
                g_ref = float(1.0 - inf.mean() / orb.mean())
                if bts == ts:  # the bound's tasks and draws
                    rows["informed (bound)"] = [r["per_task"]["informed"]]
    for algo in ("sac", "meta-sac"):
        for k in args.ks:
            runs = []
            for seed in args.seeds:
                f = MODELS_DIR / f"{algo}_{args.profile}_n{n}_k4_s{seed}.pt"
                if finished(f):
                    runs.append(evaluate(str(f), p, args.tasks, ts, adapt=k).per_task)
            if runs:
                rows[f"{algo} K = {k}"] = runs
        print(f"N={n}: {algo} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    effect = {seed: context_effect(f, p, args.tasks, ts, max(args.ks)) for seed in args.seeds
              if finished(f := MODELS_DIR / f"meta-sac_{args.profile}_n{n}_k4_s{seed}.pt")}
    return {"n_leds": n, "rows": rows, "context_effect": effect, "wall_s": time.perf_counter() - t0, "task_seed": ts, "g_ref": g_ref}


def context_effect(path: Path, p: Any, n_tasks: int, task_seed: int, k: int = 5) -> dict[str, float]:
    """How much the context moves a Meta-SAC policy, per held-out task: sortie 1 (as in
    `--adapt`), phi_k adapted on it; the reward model's support error at phi = 0 and phi_k
    (does the context identify the task?), the reward's variance within the sortie, and the
    actor's mean action at phi_k minus at phi = 0 on sortie 1's observations (does the policy
    act on it?), mean |.| per action entry in [-1, 1]."""
    import torch

    from vlc.alloc.adapt import context_agent, transitions
    from vlc.alloc.cavia import adapt_context
    from vlc.alloc.common import Batch
    from vlc.alloc.policy import load_policy
    from vlc.experiments.adaptation import SORTIE1_OFFSET
    from vlc.experiments.evaluate import evaluate_allocators, held_out_tasks

    pol = load_policy(path, p)
    tasks = held_out_tasks(p, n_tasks, task_seed)
    recs: list[list[dict[str, Any]]] = [[] for _ in tasks]
    evaluate_allocators([pol] * len(tasks), p, tasks, seed=task_seed + SORTIE1_OFFSET, records=recs)
    agent = context_agent(pol)
    n_obs = int(pol.actor.trunk[0].in_features) - len(pol.context)
    out: dict[str, list[float]] = {"phi_norm": [], "model_mse_phi0": [], "model_mse_phik": [], "reward_var": [],
                                   "action_shift": [], "action_shift_max": []}
    for t, r in zip(tasks, recs, strict=True):
        b = Batch(*(torch.as_tensor(x, dtype=torch.float32)
                    for x in transitions([r], pol.c, n_obs, pol.actor.n_act, feedback=bool(agent.n_fb))))
        phi = torch.as_tensor(adapt_context(agent, b, k, seed=int(t.seed % (2**31))))
        sup = b.map(lambda x: x[None])
        with torch.no_grad():
            shift = (agent.sac.actor.act_mean(agent.cat(b.obs, phi)) - agent.sac.actor.act_mean(
                agent.cat(b.obs, torch.zeros_like(phi)))).abs()
            out["model_mse_phi0"].append(float(agent.reward_loss(sup, torch.zeros(1, len(phi)))))
            out["model_mse_phik"].append(float(agent.reward_loss(sup, phi[None])))
        out["phi_norm"].append(float(phi.norm()))
        out["reward_var"].append(float(b.rew.var()))
        out["action_shift"].append(float(shift.mean()))
        out["action_shift_max"].append(float(shift.max()))
    return {key: float(np.mean(v)) for key, v in out.items()} | {"beta_mean": float(agent.beta.detach().mean())}


def summarise(res: dict[str, Any], seeds_wanted: int) -> tuple[list[str], dict[str, Any]]:
    from vlc.experiments.stats import bootstrap_ci, hierarchical_ci

    rows = res["rows"]
    orbit_p = np.asarray(rows["tuned orbit"][0]["p_tot"])
    orbit_f = float(np.mean(rows["tuned orbit"][0]["feasible"]))
    inf_p = np.asarray(rows["informed (bound)"][0]["p_tot"]) if "informed (bound)" in rows else None
    g = res.get("g_ref") if inf_p is None else 1.0 - inf_p.mean() / orbit_p.mean()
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
        if not (np.isnan(f_ci.low) or 0.0 <= f_ci.low <= f_ci.high <= 1.0):
            raise SystemExit(f"{name}: feasibility interval [{f_ci.low}, {f_ci.high}] leaves [0, 1]")
        closed = "-" if g is None or g <= 0 else f"{100 * (1 - r_ci.mean) / g:.0f} %"
        lines.append(f"| {name} | {len(runs)} | {_fmt(f_ci)} | {_fmt(p_ci, 1)} | {_fmt(r_ci, 4)} | {closed} |")
        out[name] = {"seeds": len(runs), "feasible": f_ci.to_dict(), "p_tot": p_ci.to_dict(),
                     "ratio_to_orbit": r_ci.to_dict(), "feasible_minus_orbit": f_ci.mean - orbit_f}
    where = "these tasks" if inf_p is not None else "task seed 0's tasks (docs/field_bound.md)"
    lines += ["", f"G (informed vs tuned orbit, {where}) = {100 * g:.2f} %." if g is not None else
              "G: docs/field_bound.json missing for these tasks.", ""]
    # the adaptation goals: K = 5 against K = 0, and against SAC fine-tuned with the same data and updates
    for a, b in (("meta-sac K = 1", "meta-sac K = 0"), ("meta-sac K = 5", "meta-sac K = 0"),
                 ("meta-sac K = 5", "sac K = 5"), ("sac K = 5", "sac K = 0"),
                 ("meta-sac K = 5", "wind-aware orbit"), ("meta-sac K = 5", "orbit-fit (K = 1)")):
        if a in rows and b in rows and len(rows[b]) in (1, len(rows[a])):
            other = rows[b] * len(rows[a]) if len(rows[b]) == 1 else rows[b]  # a one-run baseline: paired per seed
            d = hierarchical_ci([np.asarray(x["p_tot"]) - np.asarray(y["p_tot"]) for x, y in zip(rows[a], other, strict=True)])
            df = hierarchical_ci([np.asarray(x["feasible"]) - np.asarray(y["feasible"])
                                  for x, y in zip(rows[a], other, strict=True)])
            lines.append(f"- {a} minus {b}: P_tot {_fmt(d, 2)} W, feasible {_fmt(df, 4)} "
                         f"(paired over tasks, {len(rows[a])} seeds)")
            out[f"{a} - {b}"] = {"p_tot": d.to_dict(), "feasible": df.to_dict()}
    eff = res.get("context_effect") or {}
    if eff:
        lines += ["", f"What the context does (Meta-SAC, K = {max(int(k.split()[-1]) for k in rows if k.startswith('meta-sac'))} "
                  "context steps on sortie 1, per held-out task, mean over tasks):", "",
                  "| seed | beta | phi norm | reward-model MSE phi = 0 -> phi_K | reward variance | "
                  "mean / max action shift |", "|---:|---:|---:|---|---:|---|"]
        for seed, e in eff.items():
            lines.append(f"| {seed} | {e['beta_mean']:.2f} | {e['phi_norm']:.3f} | {e['model_mse_phi0']:.4f} -> "
                         f"{e['model_mse_phik']:.4f} | {e['reward_var']:.4f} | {e['action_shift']:.4f} / "
                         f"{e['action_shift_max']:.4f} |")
        out["context_effect"] = eff
    lines.append("")
    return lines, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="field", choices=("field", "field-ambient"))
    ap.add_argument("--leds", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--task-seed", type=int, default=0, help="held-out task stream (uav-vlc evaluate --seed)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--ks", type=int, nargs="+", default=[0, 1, 5])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    when = f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC"
    cmd = "python benchmarks/field_adapt.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [f"# Profile {args.profile}: adaptation between sorties", "", f"Command: `{cmd}`; {when}; 2-core x86_64 Linux.",
             "", "Protocol and reading: docs/field.md. Intervals 95 %: learned rows over training seeds and "
             "tasks, one-run rows over tasks (bootstrap).", f"Held-out task seed {args.task_seed}.", ""]
    out: dict[str, Any] = {"command": cmd, "date": when, "results": []}
    for n in args.leds:
        res = run_n(n, args)
        ls, summ = summarise(res, len(args.seeds))
        lines += ls
        out["results"].append({"n_leds": n, "summary": summ, "per_task": res["rows"], "wall_s": res["wall_s"]})
    args.out.mkdir(parents=True, exist_ok=True)
    name = args.profile.replace("-", "_") + "_adapt"
    (args.out / f"{name}.json").write_text(json.dumps(out, indent=1))
    (args.out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
