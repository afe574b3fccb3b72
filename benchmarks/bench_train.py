"""Training quality and speed of the learned allocators; the figures of docs/allocators.md.

    python benchmarks/bench_train.py curves    # Fig. 2 analogue from the committed runs' curves
    python benchmarks/bench_train.py quality   # EE as a fraction of the reference solver's
    python benchmarks/bench_train.py adapt     # the paper's protocol: k updates on unseen tasks, Meta-SAC vs SAC
    python benchmarks/bench_train.py inner     # inner step size / steps of Meta-SAC, measured
    python benchmarks/bench_train.py table     # greedy / orbit / oracle / SAC / Meta-SAC over seeds and tasks
    python benchmarks/bench_train.py sb3       # wall time to a return goal vs Stable-Baselines3 SAC
    python benchmarks/bench_train.py models    # vlc/models/README.md from the policy files' records
    python benchmarks/bench_train.py order     # first- vs second-order meta-gradient
    python benchmarks/bench_train.py modes     # full-W vs structured action, same SAC budget

Every evaluation is on held-out tasks (``vlc.alloc.train.heldout_tasks``: a seed stream no
training run draws). Results go to ``docs/figures/*.png`` and ``docs/bench_train_*.md``.
One torch thread; wall times are
indicative and the side-by-side ratios are what matter.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vlc.alloc.meta_sac import evaluate_on_tasks
from vlc.alloc.policy import MODELS_DIR, agent_from_policy, load_policy, model_path
from vlc.alloc.sac import SACConfig
from vlc.alloc.train import heldout_tasks
from vlc.params import profile

FIG = Path("docs/figures")
STAMP = "2-core x86_64, one torch thread"


def _params(name: str, n_leds: int) -> Any:
    return profile(name).with_(led={"n_leds": n_leds})


def _now() -> str:
    return f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC"


def _greedy_on(params: Any, tasks: list[Any]) -> dict[str, float]:
    from vlc.alloc.baselines import GreedyAllocator
    from vlc.experiments.evaluate import evaluate_allocators

    g = GreedyAllocator(params)
    res = evaluate_allocators([g] * len(tasks), params, tasks, seed=0)
    return {k: float(np.mean(v)) for k, v in res.per_task.items()}


# ----------------------------------------------------------------------------- curves
def curves(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIG.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, len(args.leds), figsize=(4.2 * len(args.leds), 6.5), squeeze=False)
    lines = ["# Learning curves (held-out tasks)", "", f"Command: `python benchmarks/bench_train.py curves`; {_now()}.", "",
             "Rows: the snapshot kept in each policy file (best validation return; star in the figure), "
             "re-evaluated when this file was written on the 32 held-out tasks with the current env; "
             "greedy on the same tasks.", "",
             "| N | allocator | slot-steps | episodes | wall [s] | return | feasible | power [W] | EE [bit/J/Hz] |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for j, n in enumerate(args.leds):
        params = _params(args.profile, n)
        for algo, color in (("meta-sac", "C0"), ("sac", "C1")):
            f = model_path(algo, params).with_suffix(".json")
            if not f.is_file():
                continue
            blob = json.loads(f.read_text())
            c = blob["curve"]
            ep = [r["episodes"] for r in c]
            axes[0, j].plot(ep, [r["power_w"] for r in c], color=color, label=algo)
            axes[1, j].plot(ep, [100 * r["feasible"] for r in c], color=color, label=algo)
            r = dict(blob["info"].get("eval") or c[-1])  # the snapshot in the policy file
            axes[1, j].plot([r["episodes"]], [100 * r["feasible"]], marker="*", color=color, ms=10)
            # re-evaluated now with the current env on the same held-out tasks (the curve itself
            # was measured during training)
            pol = load_policy(model_path(algo, params), params)
            ev = evaluate_on_tasks(pol.actor, params, heldout_tasks(params, 32), pol.action_mode,
                                   seed=20_261_213)
            r.update({k: float(v.mean()) for k, v in ev.items()})
            lines.append(f"| {n} | {algo} | {r['env_steps']} | {r['episodes']} | {r['wall_s']:.0f} | "
                         f"{r['return']:.2f} | {r['feasible']:.3f} | {r['power_w']:.1f} | {r['ee']:.4f} |")
        tasks = heldout_tasks(params, args.eval_tasks)
        g = _greedy_on(params, tasks)
        for ax, key, scale in ((axes[0, j], "p_tot", 1), (axes[1, j], "feasible", 100)):
            ax.axhline(g[key] * scale, color="C2", ls="--", label="greedy")
        lines.append(f"| {n} | greedy | - | - | - | - | {g['feasible']:.3f} | {g['p_tot']:.1f} | {g['ee']:.4f} |")
        axes[0, j].set_title(f"N = {n}, K = {params.comm.n_users}")
        axes[0, j].set_ylabel("mean P_tot [W]")
        axes[1, j].set_ylabel("feasible slots [%]")
        axes[1, j].set_xlabel("training episodes (missions)")
        axes[0, j].legend(fontsize=8)
    fig.suptitle(f"Held-out tasks ({args.eval_tasks}), profile {args.profile}\n{STAMP}", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIG / "learning_curves.png", dpi=110)
    Path("docs/bench_train_curves.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


# ----------------------------------------------------------------------------- quality
def quality(args: argparse.Namespace) -> None:
    from vlc.experiments.evaluate import evaluate_allocators, make_allocator

    lines = ["# Energy efficiency relative to the reference solver (held-out tasks)", "",
             f"Command: `python benchmarks/bench_train.py quality --tasks {args.tasks}`; {_now()}; {STAMP}.", "",
             "EE = slot mean of sum rate / P_tot; feasible = fraction of slots meeting C1-C9. "
             "The oracle solves each slot's SOCP with LED search on the estimated CSI and flies to "
             "its searched hover point (vlc.alloc.oracle). Same tasks and CSI draws for every allocator.", "",
             "| N | K | allocator | EE [bit/J/Hz] | EE / oracle EE | feasible | P_tot [W] | sum rate [bit/s/Hz] |",
             "|---:|---:|---|---:|---:|---:|---:|---:|"]
    out: dict[str, Any] = {}
    for n in args.leds:
        params = _params(args.profile, n)
        tasks = heldout_tasks(params, args.tasks)
        res = {}
        for spec in ("oracle", "meta-sac", "sac", "greedy"):
            try:
                allocs = ([make_allocator(spec, params) for _ in tasks] if spec == "oracle"
                          else [make_allocator(spec, params)] * len(tasks))
            except Exception as exc:  # a missing model: say so in the table
                print(f"N={n} {spec}: {exc}")
                continue
            t0 = time.perf_counter()
            r = evaluate_allocators(allocs, params, tasks, seed=0)
            res[spec] = {k: float(np.mean(v)) for k, v in r.per_task.items()}
            res[spec]["per_task_ee"] = r.per_task["ee"]
            print(f"N={n} {spec}: {res[spec]['ee']:.4f} feasible {res[spec]['feasible']:.3f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
        ref = res.get("oracle", {}).get("ee", math.nan)
        for spec, m in res.items():
            lines.append(f"| {n} | {params.comm.n_users} | {spec} | {m['ee']:.4f} | {m['ee'] / ref:.3f} | "
                         f"{m['feasible']:.3f} | {m['p_tot']:.1f} | {m['sum_rate']:.3f} |")
        out[str(n)] = res
    Path("docs/bench_train_quality.md").write_text("\n".join(lines) + "\n")
    Path("docs/bench_train_quality.json").write_text(json.dumps(out, indent=1))
    print("\n".join(lines))


# ----------------------------------------------------------------------------- adaptation
def _agent(path: Path, params: Any) -> Any:
    return agent_from_policy(load_policy(path, params))


def inner_sweep(args: argparse.Namespace) -> None:
    """The inner step size and number of inner steps, measured: from a trained agent, on
    unseen tasks, the relative parameter change of one inner update and the change of the
    task's mission return after k inner updates on the task's own data (D_ada)."""
    from vlc.alloc.meta_sac import MetaSACConfig, adaptation_data, inner_adapt

    params = _params(args.profile, args.n)
    path = Path(args.model) if args.model else model_path("sac", params)
    base = _agent(path, params)
    mode = load_policy(path, params).action_mode
    tasks = heldout_tasks(params, 200)[-args.tasks:]  # unseen: not in any training pool
    norm0 = float(torch.sqrt(sum((p.detach() ** 2).sum() for p in base.actor.parameters())))
    ks = (1, 3, 10)
    rows = []
    t0 = time.perf_counter()
    datas = [adaptation_data(base, t, params, missions=4, action_mode=mode, seed=i) for i, t in enumerate(tasks)]
    r0 = [float(evaluate_on_tasks(base.actor, params, [t], mode, seed=i + 99)["return"][0]) for i, t in enumerate(tasks)]
    for lr in args.lrs:
        cfg = MetaSACConfig(inner_lr=lr, inner_clip=args.clip, action_mode=mode, hidden=base.cfg.hidden)
        one = inner_adapt(base, datas[0], 1, cfg, seed=1)
        d = float(torch.sqrt(sum(((p.detach() - q.detach()) ** 2).sum() for p, q in zip(one.actor.parameters(),
                                                                                  base.actor.parameters(), strict=True))))
        gains = {}
        for k in ks:
            g = []
            for i, t in enumerate(tasks):
                a = inner_adapt(base, datas[i], k, cfg, seed=i + 1)
                g.append(float(evaluate_on_tasks(a.actor, params, [t], mode, seed=i + 99)["return"][0]) - r0[i])
            gains[k] = (statistics.mean(g), statistics.stdev(g) / math.sqrt(len(g)) if len(g) > 1 else 0.0)
        rows.append((lr, d, d / norm0, gains))
        print(f"inner_lr {lr:g}: |dphi| {d:.4f} ({100 * d / norm0:.3f} % of |phi| {norm0:.1f}); return gain "
              + ", ".join(f"k={k}: {m:+.2f} +- {e:.2f}" for k, (m, e) in gains.items())
              + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
    lines = ["# Inner update of Meta-SAC: step size and number of steps, measured", "",
             f"Command: `python benchmarks/bench_train.py inner --n {args.n} --tasks {args.tasks} "
             f"--lrs {' '.join(f'{x:g}' for x in args.lrs)} --clip {args.clip:g}`; {_now()}.", "",
             f"Agent: `{path.name}` (SAC on the task distribution, warm-started), actor norm {norm0:.1f}. "
             f"{len(tasks)} unseen tasks (the tail of 200 held-out tasks); D_ada = 4 missions of the task "
             "flown by the agent; k inner updates (SGD, gradient clipped to norm "
             f"{args.clip:g}) from the agent; gain = mission return after minus before (mean +- s.e. over tasks).", "",
             "| inner_lr | |d phi| after 1 step | relative | " + " | ".join(f"gain k={k}" for k in ks) + " |",
             "|---:|---:|---:|" + "---:|" * len(ks)]
    for lr, d, rel, gains in rows:
        lines.append(f"| {lr:g} | {d:.4f} | {100 * rel:.3f} % | "
                     + " | ".join(f"{m:+.2f} +- {e:.2f}" for m, e in gains.values()) + " |")
    Path("docs/bench_train_inner.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def adaptation(args: argparse.Namespace) -> None:
    """The paper's protocol: on unseen tasks, k inner updates from the task's own data, then
    evaluation; Meta-SAC vs SAC fine-tuned by the same k updates; every seed's model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vlc.alloc.meta_sac import MetaSACConfig, adapt

    params = _params(args.profile, args.n)
    ks = tuple(args.ks)
    tasks = heldout_tasks(params, 200)[-args.tasks:]  # unseen: not in any training pool
    res: dict[str, dict[int, dict[int, list[float]]]] = {}
    t0 = time.perf_counter()
    for algo in ("meta-sac", "sac"):
        for seed in args.seeds:
            f = MODELS_DIR / f"{model_path(algo, params).stem}_s{seed}.pt"
            if not f.is_file():
                print(f"missing {f.name}; skipped", flush=True)
                continue
            pol = load_policy(f, params)
            agent = agent_from_policy(pol)
            info_cfg = pol.meta.get("config", {})
            cfg = MetaSACConfig(inner_lr=args.inner_lr or info_cfg.get("inner_lr", 3e-2),
                                inner_clip=info_cfg.get("inner_clip", 10.0), action_mode=pol.action_mode,
                                hidden=pol.hidden)
            for i, t in enumerate(tasks):
                out = adapt(agent, t, params, ks, cfg, missions=4, seed=1000 * seed + i)
                for k, v in out.items():
                    res.setdefault(algo, {}).setdefault(k, {}).setdefault(seed, []).append(v["feasible"])
                    res[algo].setdefault(-k - 1, {}).setdefault(seed, []).append(v["return"])
            print(f"{algo} seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    from vlc.experiments.stats import hierarchical_ci

    lines = ["# Meta-adaptation on unseen tasks (the paper's protocol)", "",
             f"Command: `python benchmarks/bench_train.py adapt --n {args.n} --tasks {args.tasks} --ks "
             f"{' '.join(map(str, ks))} --seeds {' '.join(map(str, args.seeds))}`; {_now()}.", "",
             f"{len(tasks)} unseen tasks (the tail of 200 held-out tasks) x {len(args.seeds)} training seeds per "
             "algorithm. Per task: D_ada = 4 missions flown by the model before any update, then k inner updates "
             "(SGD at the model's inner_lr, clip, support batches of 32) from the model, then one mission with "
             "the deterministic adapted policy. SAC gets exactly the same k updates (fine-tuned). Mean over "
             "training seeds of the per-seed task means, with a 95 % interval over seeds and tasks "
             "(`vlc.experiments.stats.hierarchical_ci`: with 3 seeds the Student-t interval over the 3 seed "
             "means); n = seeds x tasks missions.", "",
             "| k | Meta-SAC feasible | SAC fine-tuned feasible | Meta-SAC return | SAC fine-tuned return |",
             "|---:|---|---|---|---|"]
    FIG.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    summary: dict[str, Any] = {}
    for algo in res:
        ys, lo, hi = [], [], []
        for k in ks:
            ci = hierarchical_ci(list(res[algo][k].values()))
            ys.append(ci.mean)
            lo.append(ci.low)
            hi.append(ci.high)
        summary[algo] = {"feasible": dict(zip(ks, zip(ys, lo, hi, strict=True), strict=True))}
        ax.errorbar([k + (0.15 if algo == "sac" else 0) for k in ks], ys,
                    yerr=[np.array(ys) - np.array(lo), np.array(hi) - np.array(ys)], marker="o", capsize=3,
                    label="Meta-SAC" if algo == "meta-sac" else "SAC fine-tuned")
    for k in ks:
        cells = []
        for metric_key in (k, -k - 1):
            for algo in ("meta-sac", "sac"):
                groups = list(res.get(algo, {}).get(metric_key, {}).values())
                if groups:
                    c = hierarchical_ci(groups)
                    cells.append(f"{c.mean:.3f} [{c.low:.3f}, {c.high:.3f}] "
                                 f"({len(groups)} seeds, n = {sum(map(len, groups))})")
                else:
                    cells.append("-")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    ax.set_xscale("symlog", linthresh=1)
    ax.set_xlabel("adaptation updates k on the new task")
    ax.set_ylabel("feasible-slot fraction (deterministic policy)")
    ax.set_title(f"Adaptation, {params.name} N = {args.n}, {len(tasks)} unseen tasks x {len(args.seeds)} seeds",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(FIG / "adaptation.png", dpi=110)
    Path("docs/bench_train_adapt.md").write_text("\n".join(lines) + "\n")
    Path("docs/bench_train_adapt.json").write_text(json.dumps({"per_seed": {a: {str(k): v for k, v in d.items()}
                                                                          for a, d in res.items()}}, indent=0))
    print("\n".join(lines))


def table(args: argparse.Namespace) -> None:
    """Feasible fraction / P_tot / EE of greedy, orbit, oracle, SAC and Meta-SAC (every seed's
    model) on held-out tasks (``vlc.experiments.evaluate.held_out_tasks``, the stream of
    ``uav-vlc evaluate`` that no training run draws); intervals over seeds and tasks, P_tot
    and EE paired with greedy over tasks."""
    from vlc.alloc.baselines import GreedyAllocator, OrbitAllocator
    from vlc.alloc.oracle import OracleAllocator
    from vlc.experiments.evaluate import evaluate_allocators, held_out_tasks
    from vlc.experiments.stats import bootstrap_ci, hierarchical_ci, mean_ci, ratio_ci

    out: dict[str, Any] = {}
    lines = ["# Allocators on held-out tasks", "",
             f"Command: `python benchmarks/bench_train.py table --profile {args.profile} --leds "
             f"{' '.join(map(str, args.leds))} --tasks {args.tasks} --seeds {' '.join(map(str, args.seeds))}"
             f"{' --no-oracle' if args.no_oracle else ''}`; {_now()}.", "",
             f"{args.tasks} held-out tasks per N (`vlc.experiments.evaluate.held_out_tasks`, seed 0: the stream "
             "`uav-vlc evaluate` uses, which no training run draws), one 60-slot mission each, float64 env. "
             "Learned rows: every training seed's model on the same tasks; the mean over seeds of the per-seed "
             "task means with a 95 % interval over training seeds and tasks (`vlc.experiments.stats.hierarchical_ci`: "
             "with 3 seeds the Student-t interval over the 3 seed means, each of which carries its tasks' noise) "
             "and, in brackets after 'seeds', the range of the per-seed feasible fractions. One-run rows (greedy, "
             "orbit, oracle: no training seed): a percentile-bootstrap interval over tasks for the feasible "
             "fraction (it stays in [0, 1]), t intervals for P_tot and EE. dP_tot: the difference to greedy "
             "paired over tasks, per seed, then over seeds as above; EE ratio: paired bootstrap over seeds x "
             "tasks pooled.", ""]
    for n in args.leds:
        params = _params(args.profile, n)
        tasks = held_out_tasks(params, args.tasks, 0)
        t0 = time.perf_counter()
        rows: dict[str, list[dict[str, list[float]]]] = {}
        cache = Path(f"docs/bench_train_table_{args.profile}_baselines.json")
        cached = json.loads(cache.read_text()) if cache.is_file() else {}
        key = f"n{n}_tasks{args.tasks}"
        if key in cached and not args.fresh:  # baselines do not depend on the models: reuse
            rows.update({k: [v] for k, v in cached[key].items() if k != "oracle" or not args.no_oracle})
        else:
            g = GreedyAllocator(params)
            rows["greedy"] = [evaluate_allocators([g] * len(tasks), params, tasks, seed=0).per_task]
            o = OrbitAllocator(params)
            rows["orbit"] = [evaluate_allocators([o] * len(tasks), params, tasks, seed=0).per_task]
            if not args.no_oracle:
                orc = [OracleAllocator(params) for _ in tasks]
                rows["oracle"] = [evaluate_allocators(orc, params, tasks, seed=0).per_task]
            cached[key] = {k: v[0] for k, v in rows.items()}
            cache.write_text(json.dumps(cached))
        if args.baselines_only:
            print(f"N={n}: baselines cached ({time.perf_counter() - t0:.0f} s)", flush=True)
            continue
        for algo in ("sac", "meta-sac"):
            for seed in args.seeds:
                f = MODELS_DIR / f"{model_path(algo, params).stem}_s{seed}.pt"
                if f.is_file():
                    pol = load_policy(f, params)
                    rows.setdefault(algo, []).append(evaluate_allocators([pol] * len(tasks), params, tasks,
                                                                         seed=0).per_task)
        print(f"N={n}: evaluated {', '.join(rows)} ({time.perf_counter() - t0:.0f} s)", flush=True)
        gp, ge = np.array(rows["greedy"][0]["p_tot"]), np.array(rows["greedy"][0]["ee"])
        lines += [f"## {params.name}, N = {n}, K = {params.comm.n_users}", "",
                  "| allocator | seeds | feasible | P_tot [W] | EE [bit/J/Hz] | dP_tot vs greedy [W] | "
                  "EE / greedy |", "|---|---:|---|---|---|---|---|"]
        out[n] = {}
        for name, runs in rows.items():
            ee = np.concatenate([r["ee"] for r in runs])
            if len(runs) > 1:  # over training seeds and tasks (t over the seed means below 5 seeds)
                f_ci, p_ci, e_ci = (hierarchical_ci([np.asarray(r[k]) for r in runs]) for k in ("feasible", "p_tot", "ee"))
            else:  # one run: a fraction's interval must stay in [0, 1] (percentile bootstrap)
                f_ci, p_ci, e_ci = bootstrap_ci(runs[0]["feasible"]), mean_ci(runs[0]["p_tot"]), mean_ci(ee)
            seed_means = [float(np.mean(r["feasible"])) for r in runs]
            spread = f" [{min(seed_means):.3f}, {max(seed_means):.3f}]" if len(runs) > 1 else ""
            if name == "greedy":
                dp, er = "-", "-"
                d_ci = r_ci = None
            else:
                diffs = [np.asarray(r["p_tot"]) - gp for r in runs]  # paired over tasks, per seed
                d_ci = hierarchical_ci(diffs) if len(runs) > 1 else mean_ci(diffs[0])
                r_ci = ratio_ci(ee, np.tile(ge, len(runs)), paired=True)
                dp = f"{d_ci.mean:+.1f} [{d_ci.low:+.1f}, {d_ci.high:+.1f}] ({100 * d_ci.mean / gp.mean():+.1f} %)"
                er = f"{r_ci.mean:.3f} [{r_ci.low:.3f}, {r_ci.high:.3f}]"
            lines.append(f"| {name} | {len(runs)}{spread} | {f_ci.mean:.3f} [{f_ci.low:.3f}, {f_ci.high:.3f}] | "
                         f"{p_ci.mean:.1f} [{p_ci.low:.1f}, {p_ci.high:.1f}] | "
                         f"{e_ci.mean:.5f} [{e_ci.low:.5f}, {e_ci.high:.5f}] | {dp} | {er} |")
            out[n][name] = {"feasible": f_ci.mean, "p_tot": p_ci.mean, "ee": e_ci.mean, "seeds": len(runs),
                            "seed_feasible": seed_means,
                            "dp_tot": None if d_ci is None else [d_ci.mean, d_ci.low, d_ci.high],
                            "ee_ratio": None if r_ci is None else [r_ci.mean, r_ci.low, r_ci.high]}
        lines.append("")
    if args.baselines_only:
        return
    tag = args.profile
    Path(f"docs/bench_train_table_{tag}.md").write_text("\n".join(lines) + "\n")
    Path(f"docs/bench_train_table_{tag}.json").write_text(json.dumps(out, indent=1))
    print("\n".join(lines))


def _mission_return(alloc: Any, params: Any, task: Any, seed: int) -> float:
    from vlc.env import UavVlcEnv

    env = UavVlcEnv(params)
    env.reset(seed=seed, options={"task": task})
    total, done = 0.0, False
    while not done:
        _, r, done, _, _ = env.step_allocation(alloc.decide(env.observation()))
        total += r
    return total


# ----------------------------------------------------------------------------- SB3
def sb3(args: argparse.Namespace) -> None:
    """Wall time to a held-out return goal: our SAC trainer vs Stable-Baselines3 SAC."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from vlc.alloc.sac import SACTrainer
    from vlc.env import UavVlcEnv

    params = _params(args.profile, args.n)
    tasks = heldout_tasks(params, args.eval_tasks)
    mode = args.action_mode
    goal = args.goal
    hist: dict[str, list[tuple[float, int, float]]] = {"ours": [], "sb3": []}

    # ours (or its earlier run, --reuse-ours, to give SB3 a longer budget)
    tr = SACTrainer(params, SACConfig(action_mode=mode), seed=0)
    t0 = time.perf_counter()
    spent_eval = 0.0
    next_eval = 0
    if args.reuse_ours:
        hist["ours"] = [tuple(x) for x in json.loads(Path("docs/bench_train_sb3.json").read_text())["ours"]]  # type: ignore[misc]
    while not args.reuse_ours and time.perf_counter() - t0 - spent_eval < args.budget:
        if tr.env_steps >= next_eval:
            te = time.perf_counter()
            r = float(evaluate_on_tasks(tr.agent.actor, params, tasks, mode, seed=1)["return"].mean())
            spent_eval += time.perf_counter() - te
            hist["ours"].append((time.perf_counter() - t0 - spent_eval, tr.env_steps, r))
            print(f"ours {hist['ours'][-1]}", flush=True)
            next_eval += args.eval_every
        tr.iteration()

    # SB3 on the Gymnasium env: its default SAC except the network size and gamma (set to ours)
    env = UavVlcEnv(params, action_mode=mode)
    model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [64, 64]}, gamma=0.9, seed=0, verbose=0, device="cpu")

    class Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.t0 = time.perf_counter()
            self.spent = 0.0
            self.next = 0

        def _on_step(self) -> bool:
            el = time.perf_counter() - self.t0 - self.spent
            if self.num_timesteps >= self.next:
                te = time.perf_counter()
                r = _sb3_return(model, params, tasks, mode)
                self.spent += time.perf_counter() - te
                hist["sb3"].append((el, self.num_timesteps, r))
                print(f"sb3 {hist['sb3'][-1]}", flush=True)
                self.next += args.sb3_eval_every
            return el < (args.sb3_budget or args.budget)

    model.learn(total_timesteps=10**8, callback=Eval())

    def first(h: list[tuple[float, int, float]]) -> float:
        return next((t for t, _, r in h if r >= goal), math.inf)

    t_ours, t_sb3 = first(hist["ours"]), first(hist["sb3"])
    sb3_budget = args.sb3_budget or args.budget
    best_sb3 = max(r for _, _, r in hist["sb3"])
    sb3_rate = hist["sb3"][-1][1] / max(hist["sb3"][-1][0], 1e-9)
    ours_rate = hist["ours"][-1][1] / max(hist["ours"][-1][0], 1e-9)
    ratio = (t_sb3 / t_ours) if math.isfinite(t_sb3) else math.inf
    lines = ["# Training wall time: this SAC vs Stable-Baselines3 SAC", "",
             f"Command: `python benchmarks/bench_train.py sb3 --n {args.n} --budget {args.budget} --goal {goal}"
             f"{' --sb3-budget ' + str(args.sb3_budget) if args.sb3_budget else ''}{' --reuse-ours' if args.reuse_ours else ''}`; "
             f"{_now()}; {STAMP}; both runs one after the other, one torch thread, the same env and tasks.", "",
             f"N = {args.n}, K = {params.comm.n_users}, action mode {mode}, networks 64x64. Goal: mean held-out "
             f"return >= {goal} ({args.eval_tasks} tasks, deterministic policy). Evaluation time is excluded.", "",
             "| trainer | slot-steps/s | time to goal [s] | best held-out return in budget |", "|---|---:|---:|---:|",
             f"| ours (batched torch env, {tr.cfg.n_envs} missions/step) | {ours_rate:.0f} | "
             f"{t_ours:.0f} | {max(r for _, _, r in hist['ours']):.2f} |",
             f"| Stable-Baselines3 SAC (Gymnasium env) | {sb3_rate:.0f} | "
             f"{'not reached in ' + str(sb3_budget) + ' s' if not math.isfinite(t_sb3) else f'{t_sb3:.0f}'} | {best_sb3:.2f} |",
             "", f"Ratio (SB3 time / ours): {'> ' + format(sb3_budget / t_ours, '.1f') if not math.isfinite(t_sb3) else format(ratio, '.1f')}.",
             "", "With --reuse-ours the first row is the earlier run of ours recorded in docs/bench_train_sb3.json."]
    Path("docs/bench_train_sb3.md").write_text("\n".join(lines) + "\n")
    Path("docs/bench_train_sb3.json").write_text(json.dumps(hist))
    print("\n".join(lines))


def _sb3_return(model: Any, params: Any, tasks: list[Any], mode: str) -> float:
    from vlc.env import UavVlcEnv

    env = UavVlcEnv(params, action_mode=mode)
    tot = []
    for i, t in enumerate(tasks):
        obs, _ = env.reset(seed=i, options={"task": t})
        done, s = False, 0.0
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, done, _, _ = env.step(a)
            s += r
        tot.append(s)
    return float(np.mean(tot))


# ----------------------------------------------------------------------------- first vs second order
def order(args: argparse.Namespace) -> None:
    """First- vs second-order MAML: time per meta-update and held-out return after equal steps."""
    from vlc.alloc.meta_sac import MetaSACConfig, MetaSACTrainer, meta_update

    params = _params(args.profile, args.n)
    tasks = heldout_tasks(params, args.eval_tasks)
    lines = ["# Meta-SAC: first- vs second-order meta-gradient", "",
             f"Command: `python benchmarks/bench_train.py order --n {args.n} --steps {args.steps}`; {_now()}; {STAMP}.", "",
             f"N = {args.n}, K = {params.comm.n_users}; the default MetaSACConfig except first_order; same seed, "
             f"same {args.steps} slot-steps each; held-out return of the deterministic policy on {args.eval_tasks} tasks.", "",
             "| gradient | ms per meta-update (median) | wall [s] | meta-updates | held-out return | feasible | P_tot [W] |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for fo in (True, False):
        cfg = MetaSACConfig(first_order=fo)
        tr = MetaSACTrainer(params, cfg, seed=0)
        t0 = time.perf_counter()
        while tr.env_steps < args.steps:
            tr.iteration()
        wall = time.perf_counter() - t0
        # time the meta-update alone on the trainer's own buffers
        ms = []
        for _ in range(30):
            pick = torch.randperm(cfg.n_tasks)[: cfg.meta_batch]
            sup = tr.buffers.sample(pick, cfg.support_size)
            qry = tr.buffers.sample(pick, cfg.query_size)
            te = time.perf_counter()
            meta_update(tr.agent, sup, qry, cfg)
            ms.append(1e3 * (time.perf_counter() - te))
        ev = evaluate_on_tasks(tr.agent.actor, params, tasks, cfg.action_mode, seed=1)
        lines.append(f"| {'first order' if fo else 'second order (torch.func)'} | {statistics.median(ms):.1f} | "
                     f"{wall:.0f} | {tr.updates} | {float(ev['return'].mean()):.2f} | "
                     f"{float(ev['feasible'].mean()):.3f} | {float(ev['power_w'].mean()):.1f} |")
        print(lines[-1], flush=True)
    Path("docs/bench_train_order.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


# ----------------------------------------------------------------------------- action modes
def modes(args: argparse.Namespace) -> None:
    """The paper's full-W action vs the structured one: SAC, same budget, same seed."""
    from vlc.alloc.sac import SACTrainer

    params = _params(args.profile, args.n)
    tasks = heldout_tasks(params, args.eval_tasks)
    lines = ["# Action modes: full W (the paper) vs structured (per-user SINR margins on matched beams)", "",
             f"Command: `python benchmarks/bench_train.py modes --n {args.n} --steps {args.steps}`; {_now()}; {STAMP}.", "",
             f"SAC with the default SACConfig, seed 0, {args.steps} slot-steps each; held-out return of the deterministic "
             f"policy on {args.eval_tasks} tasks (greedy on the same tasks for scale).", "",
             "| action mode | action size | wall [s] | held-out return | feasible | P_tot [W] | EE [bit/J/Hz] |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for mode in ("full", "structured"):
        tr = SACTrainer(params, SACConfig(action_mode=mode), seed=0)  # type: ignore[arg-type]
        t0 = time.perf_counter()
        while tr.env_steps < args.steps:
            tr.iteration()
        ev = evaluate_on_tasks(tr.agent.actor, params, tasks, mode, seed=1)
        lines.append(f"| {mode} | {tr.n_act} | {time.perf_counter() - t0:.0f} | {float(ev['return'].mean()):.2f} | "
                     f"{float(ev['feasible'].mean()):.3f} | {float(ev['power_w'].mean()):.1f} | {float(ev['ee'].mean()):.4f} |")
        print(lines[-1], flush=True)
    g = _greedy_on(params, tasks)
    lines.append(f"| greedy (reference) | - | - | - | {g['feasible']:.3f} | {g['p_tot']:.1f} | {g['ee']:.4f} |")
    Path("docs/bench_train_modes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


# ----------------------------------------------------------------------------- vlc/models/README.md
def models_readme(args: argparse.Namespace) -> None:
    """vlc/models/README.md from the policy files' own records (command, seed, budget, result);
    for every (algo, profile, N, K) the seed with the best validation return is copied to the
    default name ``<algo>_<profile>_n<N>_k<K>.pt`` (the file ``load_allocator`` and the demo use)."""
    import re
    import shutil

    groups: dict[str, list[tuple[int, Path, dict[str, Any]]]] = {}
    for f in sorted(MODELS_DIR.glob("*_s[0-9]*.json")):
        m = re.fullmatch(r"(.+)_s(\d+)", f.stem)
        if m is None or not f.with_suffix(".pt").is_file():
            continue
        info = json.loads(f.read_text())["info"]
        if info.get("final") is False:  # a run stopped before its budget (killed): not a model
            print(f"skipped {f.name}: its run did not finish", file=sys.stderr)
            continue
        groups.setdefault(m.group(1), []).append((int(m.group(2)), f, info))
    rows = []
    for base, runs in sorted(groups.items()):
        best = max(runs, key=lambda r: (r[2].get("eval") or {}).get("val_return", -math.inf))
        shutil.copyfile(best[1].with_suffix(".pt"), MODELS_DIR / f"{base}.pt")
        shutil.copyfile(best[1], MODELS_DIR / f"{base}.json")
        if best[1].with_suffix(".npz").is_file():  # the twin records the .pt's digest: same bytes, still current
            shutil.copyfile(best[1].with_suffix(".npz"), MODELS_DIR / f"{base}.npz")
        for seed, f, info in sorted(runs):
            ev = info.get("eval") or {}
            sel = f"{ev.get('env_steps', 0)}"
            mark = " (default)" if f == best[1] else ""
            cpu = f"{info['cpu_s']:.0f}" if info.get("cpu_s") is not None else "-"
            rows.append(f"| `{f.with_suffix('.pt').name}`{mark} | `{info['command']}` | {seed} | {info['env_steps']} | "
                        f"{info['updates']} | {info['wall_s']:.0f} | {cpu} | {sel} | {ev.get('return', float('nan')):.2f} | "
                        f"{ev.get('feasible', float('nan')):.3f} | {ev.get('power_w', float('nan')):.1f} | "
                        f"{ev.get('ee', float('nan')):.4f} |")
    total = sum(info["wall_s"] for runs in groups.values() for _s, _f, info in runs)
    ppo_rows, ppo_total = _ppo_models(MODELS_DIR)
    text = [
        "# Trained allocators", "",
        "Policy files written by `uav-vlc train` (vlc/alloc/train.py). Each `.pt` holds the actor,",
        "the twin critics and the warm-start clone (the trust region of meta-adaptation; stored as",
        "`\"actor\"` when the policy is its clone), the action mode, the parameters it was trained on",
        "and a format version; the `.npz` twin (actor only) is what the companion flies. Three training seeds per algorithm and",
        "configuration (`..._s<seed>.pt`); `vlc.alloc.policy.load_allocator(\"meta-sac\", params)` and",
        "the demo pick `<algo>_<profile>_n<N>_k<K>.pt`, a copy of the seed with the best return on the",
        "validation tasks (marked default below). The `.json` beside each file is its learning curve",
        "on the held-out tasks (evaluated during training) and the record below.", "",
        "Reproduce a file by running its command from the repository root (one torch thread, two",
        "runs at a time). Every run stops at its `--time-limit` of wall time (warm",
        "start included; the value is in each command); the recorded slot-steps say where it stopped. The",
        "slot-step and update counts of runs with the same command differ: the budget is wall time,",
        "not work. Wall times add",
        f"up to {total / 60:.0f} minutes for all the files here ({total / 120:.0f} minutes with two at a time).", "",
        "The field profile's runs (`--profile field`, docs/field.md) stop at their `--cpu-limit` of this",
        "process's CPU time instead (one core; warm start and evaluations included: the CPU column);",
        "they use the `orbit-residual` action and the",
        "wind-aware orbit as demonstrator, and their Meta-SAC is the context inner loop (vlc/alloc/cavia.py),",
        "whose held-out numbers are those of the second sortie, after k = 5 context steps on the first.", "",
        "| file | command | seed | slot-steps | updates | wall [s] | CPU [s] | selected at | held-out return | "
        "feasible | P_tot [W] | EE [bit/J/Hz] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *rows, "",
        "Held-out evaluation: the deterministic policy on 32 tasks of a seed stream no training run",
        "draws (`vlc.alloc.train.heldout_tasks`), one mission each, slot means. The policy file is the",
        "snapshot with the best return on separate validation tasks (`vlc.alloc.train.validation_tasks`),",
        "the warm-start clone (slot-step 0) included; 'selected at' is the slot-step of that snapshot.",
        "Action mode as in the command (`--action-mode common-beam`: greedy's common beam and admission on the",
        "policy's LED residuals and SINR margins; `structured` where no mode is given), 128x128 networks,",
        "warm start (behaviour cloning with two DAgger rounds)",
        "from the orbit demonstrator, or from greedy where the command says `--warm-start greedy`,",
        "first-order Meta-SAC (docs/allocators.md).", "",
        "## PPO (the paper's baseline, Stable-Baselines3)", "",
        "`python -m vlc.alloc.ppo` (vlc/alloc/ppo.py): SB3's PPO on the same MDP and the same common-beam",
        "action, 64x64 networks, SB3's defaults otherwise, no warm start; one torch thread, one run at a time,",
        "each with the wall-time budget of the SAC runs of its configuration above (240 s physical N = 10, 20;",
        "180 s otherwise), stopped after the first transition batch past it. The default",
        "`ppo_<profile>_n<N>_k<K>.zip` is a copy of the seed with the best validation return; the held-out",
        f"columns are the same 32 tasks as above. Wall times add up to {ppo_total / 60:.0f} minutes.", "",
        "| file | command | seed | slot-steps | wall [s] | held-out return | feasible | P_tot [W] | EE [bit/J/Hz] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|", *ppo_rows, "",
        "Regenerate this file (and the default copies) with `python benchmarks/bench_train.py models`.",
    ]
    (MODELS_DIR / "README.md").write_text("\n".join(text) + "\n")
    print("\n".join(text))


def _ppo_models(models_dir: Path) -> tuple[list[str], float]:
    """README rows of the PPO seed files (their own records, vlc/alloc/ppo.py) and their
    total wall time; copies each configuration's best-validation seed to the default name."""
    import re
    import shutil

    groups: dict[str, list[tuple[int, Path, dict[str, Any]]]] = {}
    for f in sorted(models_dir.glob("ppo_*_s[0-9]*.json")):
        m = re.fullmatch(r"(ppo_.+)_s(\d+)", f.stem)
        if m is None or not f.with_suffix(".zip").is_file():
            continue
        groups.setdefault(m.group(1), []).append((int(m.group(2)), f, json.loads(f.read_text())))
    rows: list[str] = []
    for base, runs in sorted(groups.items()):
        best = max(runs, key=lambda r: (r[2].get("eval") or {}).get("val_return", -math.inf))
        shutil.copyfile(best[1].with_suffix(".zip"), models_dir / f"{base}.zip")
        shutil.copyfile(best[1], models_dir / f"{base}.json")
        for seed, f, meta in sorted(runs):
            ev = meta.get("eval") or {}
            mark = " (default)" if f == best[1] else ""
            rows.append(f"| `{f.with_suffix('.zip').name}`{mark} | `{meta.get('command')}` | {seed} | "
                        f"{meta.get('total_steps')} | {meta.get('wall_s', float('nan')):.0f} | "
                        f"{ev.get('return', float('nan')):.2f} | {ev.get('feasible', float('nan')):.3f} | "
                        f"{ev.get('power_w', float('nan')):.1f} | {ev.get('ee', float('nan')):.4f} |")
    return rows, sum(float(meta.get("wall_s") or 0.0) for runs in groups.values() for _s, _f, meta in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("curves", "quality", "adapt", "inner", "table", "sb3", "models", "order", "modes"))
    ap.add_argument("--model", default=None, help="inner: policy file (default: the committed SAC model)")
    ap.add_argument("--lrs", type=float, nargs="+", default=[1e-3, 1e-2, 3e-2, 1e-1])
    ap.add_argument("--clip", type=float, default=10.0)
    ap.add_argument("--ks", type=int, nargs="+", default=[0, 1, 5, 20])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--inner-lr", type=float, default=None, help="adapt: override the models' inner_lr")
    ap.add_argument("--no-oracle", action="store_true", help="table: skip the (slow) reference solver")
    ap.add_argument("--baselines-only", action="store_true", help="table: evaluate and cache greedy/orbit/oracle")
    ap.add_argument("--fresh", action="store_true", help="table: re-evaluate the cached baselines")
    ap.add_argument("--steps", type=int, default=60_000, help="order: slot-steps per variant")
    ap.add_argument("--profile", default="physical")
    ap.add_argument("--leds", type=int, nargs="+", default=[1, 10, 20])
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--tasks", type=int, default=8)
    ap.add_argument("--eval-tasks", type=int, default=16)
    ap.add_argument("--updates", type=int, default=60)
    ap.add_argument("--eval-every", type=int, default=10)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--budget", type=float, default=300.0, help="sb3: seconds per trainer")
    ap.add_argument("--goal", type=float, default=-70.0, help="sb3: held-out return goal")
    ap.add_argument("--sb3-eval-every", type=int, default=2000)
    ap.add_argument("--sb3-budget", type=float, default=None, help="sb3: seconds for SB3 (default --budget)")
    ap.add_argument("--reuse-ours", action="store_true", help="sb3: take our run from docs/bench_train_sb3.json")
    ap.add_argument("--action-mode", default="structured")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from vlc._backend import tune_allocator_for_batches

    tune_allocator_for_batches()
    {"curves": curves, "quality": quality, "adapt": adaptation, "inner": inner_sweep, "table": table,
     "sb3": sb3, "models": models_readme,
     "order": order, "modes": modes}[args.what](args)


if __name__ == "__main__":
    main()
