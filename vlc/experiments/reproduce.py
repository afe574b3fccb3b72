"""``uav-vlc reproduce``: regenerate the paper's Table I and Figs. 2-5 with one command.

    uav-vlc reproduce --preset smoke --out results/smoke     # CI: checks the pipeline only
    uav-vlc reproduce --preset full --out results/full        # docs/results.md

What runs (each one an independent, cached run; see :mod:`vlc.experiments.cache`):

1. Training: PPO (Stable-Baselines3, :mod:`vlc.alloc.ppo`) for every profile and N at the
   profile's nominal K. Meta-SAC and SAC are the committed models (``vlc/models/``, trained by
   ``uav-vlc train``); when a committed model is missing its cells say so.
2. Evaluation (:mod:`vlc.experiments.evaluate`) on the same held-out tasks for every
   policy (paired comparisons):
   - Table I: EE of Meta-SAC, SAC, PPO, random, greedy and the oracle at N = 1, 10, 20;
   - Fig. 3: P_tot vs K; Fig. 4: sum rate vs P_max; Fig. 5: EE vs R_min, each for
     N = 1, 10, 20. K changes the policy's input size, so learned policies appear in Fig. 3
     only at their K; for P_max and R_min the committed policies are evaluated on the
     shifted configuration (neither enters the observation, so the policy acts as trained
     and only the scoring changes). Greedy and the oracle re-solve every configuration.
3. Fig. 2: convergence (mean P_tot per slot vs training episodes) from the training
   histories (committed models' metadata; PPO's from step 1) with greedy as a flat band.
4. ``results.json``, ``results.md`` (ours beside the paper's printed numbers, with the
   training seeds and tasks behind every table, 95 % intervals that fit each quantity
   (:mod:`vlc.experiments.stats`), every EE claim under both readings with the bound
   arithmetic of :mod:`vlc.experiments.claims`, and wall time) and PNG figures under
   ``figures/``. A smoke run says so in its header and above every table.

Modules: :mod:`~vlc.experiments.presets` (what runs), :mod:`~vlc.experiments.runs` (one
run, its cache key, the plan), :mod:`~vlc.experiments.tables` (assembly),
:mod:`~vlc.experiments.report` (results.md, figures); this module is the command.

Runs go to a local process pool (``--workers``, default 2) or a Ray cluster (``--ray
ADDRESS``, optional extra). A rerun with the same configuration does no work.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from vlc.experiments.presets import (  # noqa: F401  (re-exported: the command's vocabulary)
    LEARNED,
    PAPER_HEADLINES,
    PAPER_TABLE1,
    PRESETS,
    PROFILES,
    TABLE_POLICIES,
    Preset,
    preset_params,
)
from vlc.experiments.report import make_figures, render_markdown
from vlc.experiments.runs import code_digest, execute, plan_evals
from vlc.experiments.tables import assemble, pinned


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=sorted(PRESETS), default="smoke", help="size of the reproduction")
    parser.add_argument("--out", required=True, type=Path, help="output directory (cache, models, figures)")
    parser.add_argument("--profiles", nargs="+", choices=PROFILES, default=None,
                        help="profiles to run (default: both)")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes (0: in-process)")
    parser.add_argument("--ray", metavar="ADDRESS", default=None,
                        help="run on a Ray cluster: auto, HOST:PORT or ray://HOST:PORT (docs/cluster.md); needs the "
                             "ray extra")
    parser.add_argument("--tasks", type=int, default=None, help="override the preset's tasks per run")
    parser.add_argument("--oracle-tasks", type=int, default=None, help="override the preset's oracle tasks")
    parser.add_argument("--ppo-steps", type=int, default=None, help="override the preset's PPO steps")
    parser.add_argument("--no-oracle-sweeps", action="store_true", help="oracle only in Table I")
    parser.add_argument("--models", type=Path, default=None, metavar="DIR",
                        help="committed models directory (default: the repository's vlc/models/)")
    parser.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                        help="start no new run after this many seconds; write the report from the runs done")
    parser.add_argument("--publish", type=Path, default=None, metavar="DIR",
                        help="also copy results.json, results.md and the figures into DIR (docs: the committed "
                             "reproduction)")
    parser.add_argument("--render-only", action="store_true",
                        help="run nothing: redraw the figures and rewrite results.md from --out's results.json "
                             "(a change of layout; with --publish, copy them too)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _machine() -> str:
    import os
    import platform

    return f"{os.cpu_count()}-core {platform.machine()} {platform.system()}, Python {platform.python_version()}"


def _no_dirs(command: str | None) -> str | None:
    """A provenance command with its output paths reduced to file names (a report names no
    directory of the machine it ran on)."""
    import re

    return None if command is None else re.sub(r"(--out\s+)\S*/([^/\s]+)", r"\1\2", command)


def no_absolute_paths(command: str) -> str:
    """A command line with every absolute path reduced to ``<dir>/<name>``: a report names
    no directory of the machine it ran on."""
    import re

    return re.sub(r"(?<![\w.~-])/(?:[^\s/]+/)*([^\s/]+)", r"<dir>/\1", command)


def publish(out: Path, dest: Path) -> list[Path]:
    """Copy a reproduction's results.json, results.md and figures/*.png from ``out`` into
    ``dest`` (figures into ``dest/figures``, where results.md's links point); returns the
    files written."""
    import shutil

    written = []
    (dest / "figures").mkdir(parents=True, exist_ok=True)
    for name in ("results.json", "results.md"):
        shutil.copyfile(out / name, dest / name)
        written.append(dest / name)
    for png in sorted((out / "figures").glob("*.png")):
        shutil.copyfile(png, dest / "figures" / png.name)
        written.append(dest / "figures" / png.name)
    return written


def render_only(out: Path) -> dict[str, Any]:
    """Redraw the figures and rewrite results.md from ``out/results.json`` without running
    anything (the numbers, the command and the wall time stay those of the run)."""
    report = json.loads((out / "results.json").read_text())
    report["figures"] = make_figures(report, out)
    text = json.dumps(report, indent=1, default=str)
    (out / "results.json").write_text(text)
    (out / "results.md").write_text(render_markdown(json.loads(text)))
    return report


def summarise_warnings(results: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """The warnings the runs collected (:func:`vlc.experiments.runs.execute`), grouped into
    one line: a model evaluated with other parameters than it was trained with is the rule
    in the P_max and R_min sweeps (Figs. 4, 5), so it is counted, not repeated."""
    import re

    # model files by name only: a report names no directory of the machine it ran on
    msgs = [re.sub(r"\S*/([^/\s]+\.(?:pt|pth|zip|npz))", r"\1", w)
            for r in results if r for w in r.get("warnings", [])]
    if not msgs:
        return None
    other = [m for m in msgs if "trained with other parameters" in m]
    fields = sorted({f for m in other for f in re.findall(r"([a-z_]+\.[a-z_0-9]+)", m.split("(", 1)[-1])})
    rest = sorted(set(msgs) - set(other))
    parts = []
    if other:
        parts.append(f"{len(other)} runs evaluated a model trained with other parameters"
                     + (f" ({', '.join(fields)})" if fields else "")
                     + " and used it anyway (expected: the sweeps and the preset's mission length change them)")
    parts += rest[:5] + ([f"... and {len(rest) - 5} more"] if len(rest) > 5 else [])
    return {"count": len(msgs), "summary": "; ".join(parts), "messages": msgs}


def reproduce(preset: Preset, out: Path, *, workers: int = 2, ray_address: str | None = None,
              progress: bool = True, command: str = "", clock: Any = None, now: str = "",
              time_budget_s: float | None = None, models_dir: Path | None = None) -> dict[str, Any]:
    """Run the whole reproduction into ``out``; returns the report (also in results.json).

    time_budget_s (needs ``clock``): once exceeded no new run starts; the report is written
    from the runs done (the others are listed as skipped; a rerun continues from the cache).
    """
    from vlc.alloc.policy import MODELS_DIR
    from vlc.experiments.cache import ResultCache, config_hash, run_all

    models_dir = MODELS_DIR if models_dir is None else Path(models_dir)

    t0 = clock() if clock else math.nan
    out.mkdir(parents=True, exist_ok=True)
    cache = ResultCache(out / "cache")
    totals = {"executed": 0, "cached": 0, "failed": 0, "skipped": 0}
    failed: dict[str, str] = {}

    def should_stop() -> bool:
        return bool(time_budget_s is not None and clock is not None and clock() - t0 > time_budget_s)

    def tally(st: Any) -> None:
        totals["executed"] += st.executed
        totals["cached"] += st.cached
        totals["failed"] += st.failed
        totals["skipped"] += st.skipped
        failed.update(st.errors)

    # 1. PPO training (where no committed model exists: one seed, the preset's steps)
    from vlc.alloc.ppo import PPOConfig
    from vlc.experiments.runs import committed_models, model_inputs

    ppo_cfg = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(PPOConfig()).items()}
    train_cfgs, train_keys = [], []
    reused: dict[tuple[str, int], list[Path]] = {}
    if "ppo" in preset.table_policies:
        for prof in preset.profiles:
            for n in preset.leds:
                params = preset_params(prof, preset, n_leds=n)
                committed = committed_models("ppo", params, models_dir)
                if preset.reuse_committed_ppo and committed:
                    reused[(prof, n)] = committed
                    continue
                stem = f"ppo_{prof}_n{n}_k{params.comm.n_users}_s{preset.ppo_steps}"
                train_cfgs.append({"kind": "train_ppo", "params": params.to_dict(), "steps": preset.ppo_steps,
                                   "seed": preset.seed, "ppo": ppo_cfg, "code": code_digest("ppo"), "name": stem})
                train_keys.append((prof, n))
    models_out = out / "models"
    train_res, st = run_all(train_cfgs, execute, cache, workers=workers, ray_address=ray_address,
                            progress=progress, desc="train PPO", should_stop=should_stop,
                            artefact_dir=models_out)
    tally(st)
    ppo_runs: dict[tuple[str, int], dict[str, Any]] = {
        k: {**r, "path": str(models_out / f"{r['name']}.zip"), "paths": [str(models_out / f"{r['name']}.zip")]}
        for k, r in zip(train_keys, train_res, strict=True) if r is not None}
    for k, paths in reused.items():
        meta = paths[0].with_suffix(".json")
        blob = json.loads(meta.read_text()) if meta.exists() else {}
        ppo_runs[k] = {"path": str(paths[0]), "paths": [str(p) for p in paths], "history": blob.get("history") or None,
                       "committed": True, "total_steps": blob.get("total_steps"), "command": blob.get("command"),
                       "seeds": len(paths)}
    ppo_models = {k: list(r["paths"]) for k, r in ppo_runs.items()}

    # 2. evaluations
    jobs, notes = plan_evals(preset, ppo_models, models_dir)
    # slow runs first so the pool stays busy at the end
    order = sorted(range(len(jobs)), key=lambda i: (jobs[i].label != "oracle", jobs[i].label not in (*LEARNED, "ppo")))
    cfgs = [jobs[i].config() for i in order]
    res_sorted, st = run_all(cfgs, execute, cache, workers=workers, ray_address=ray_address,
                             progress=progress, desc="evaluate", should_stop=should_stop, inputs=model_inputs)
    tally(st)
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    for pos, i in enumerate(order):
        results[i] = res_sorted[pos]
    not_run = [f"{j.profile}: {j.label} N={j.params.led.n_leds} ({j.group}{'' if j.x is None else f' = {j.x:g}'})"
               for j, r in zip(jobs, results, strict=True)
               if r is None and config_hash(j.config()) not in failed]

    report: dict[str, Any] = {
        "preset": {**asdict(preset), "profiles": list(preset.profiles)},
        "command": command, "date": now, "machine": _machine(), "workers": workers if ray_address is None else f"ray {ray_address}",
        "notes": notes, "failed": failed, "not_run": not_run,
        "paper": {"table1": PAPER_TABLE1, "headlines": {k: v[0] for k, v in PAPER_HEADLINES.items()}},
        "ppo": {f"{p}|{n}": {"path": Path(r["path"]).name, "command": _no_dirs(r.get("command")),
                             **{k: r.get(k) for k in ("wall_s", "committed", "total_steps", "seeds")}}
                for (p, n), r in ppo_runs.items()},
        "profiles": assemble(preset, jobs, results, ppo_runs, models_dir),
        "pins": pinned(jobs, results),
    }
    report["warnings"] = summarise_warnings(results)
    report["runs"] = totals
    # what the runs cost, cached ones included (each run records its own time): a rerun from
    # the cache reports its own short wall time, this stays the cost of the whole reproduction
    own = {config_hash(c): float(r.get("wall_s") or 0.0)
           for c, r in zip([*train_cfgs, *cfgs], [*train_res, *res_sorted], strict=True) if r}
    report["runs_own_s"] = sum(own.values())  # a config shared by a table and a sweep, once
    report["wall_s"] = (clock() - t0) if clock else math.nan
    report["figures"] = make_figures(report, out)
    text = json.dumps(report, indent=1, default=str)
    (out / "results.json").write_text(text)
    # rendered from what results.json holds, so that the file can be rendered again from it
    (out / "results.md").write_text(render_markdown(json.loads(text)))
    return report


def run(args: argparse.Namespace) -> int:
    import datetime
    import shlex
    import time

    from vlc.experiments.cache import SweepError

    if args.render_only:
        try:
            render_only(args.out)
            written = publish(args.out, args.publish) if args.publish is not None else []
        except (OSError, ValueError, KeyError) as exc:
            print(f"uav-vlc reproduce: --render-only needs a results.json from a run in --out {args.out}: {exc}",
                  file=sys.stderr)
            return 2
        print(f"reproduce: rewrote {args.out / 'results.md'} and the figures from {args.out / 'results.json'}"
              + (f"; published {len(written)} files into {args.publish}" if written else ""))
        return 0
    preset = PRESETS[args.preset]
    changes: dict[str, Any] = {}
    if args.profiles:
        changes["profiles"] = tuple(args.profiles)
    if args.tasks is not None:
        changes["tasks"] = args.tasks
    if args.oracle_tasks is not None:
        changes["oracle_tasks"] = args.oracle_tasks
    if args.ppo_steps is not None:
        changes["ppo_steps"] = args.ppo_steps
    if args.no_oracle_sweeps:
        changes["oracle_in_sweeps"] = False
    preset = replace(preset, **changes)
    if args.models is not None and not args.models.is_dir():
        print(f"uav-vlc reproduce: --models {args.models} is not a directory", file=sys.stderr)
        return 2
    if preset.tasks < 2 or preset.oracle_tasks < 1:
        print(f"uav-vlc reproduce: need --tasks >= 2 and --oracle-tasks >= 1, got {preset.tasks}, "
              f"{preset.oracle_tasks}", file=sys.stderr)
        return 2
    if args.workers < 0:
        print(f"uav-vlc reproduce: --workers must be >= 0, got {args.workers}", file=sys.stderr)
        return 2
    if args.ray is not None:
        from vlc.experiments.cluster import ClusterError, parse_address

        try:
            parse_address(args.ray)
        except ClusterError as exc:
            print(f"uav-vlc reproduce: {exc}", file=sys.stderr)
            return 2
    command = no_absolute_paths(
        "uav-vlc reproduce " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if len(sys.argv) > 2
        else f"uav-vlc reproduce --preset {args.preset} --out {args.out}")
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    try:
        report = reproduce(preset, args.out, workers=args.workers, ray_address=args.ray,
                           progress=not args.no_progress, command=command, clock=time.perf_counter, now=now,
                           time_budget_s=args.time_budget,
                           models_dir=args.models.resolve() if args.models is not None else None)
    except SweepError as exc:  # no cluster, a lost cluster, a full disk, Ctrl-C: the finished runs are kept
        print(f"uav-vlc reproduce: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # the report itself (results.json, .md, figures) cannot be written
        print(f"uav-vlc reproduce: cannot write the report into {args.out}: {exc}; the runs are kept in "
              f"{args.out / 'cache'} (rerun the same command to write it)", file=sys.stderr)
        return 1
    if args.publish is not None:
        try:
            written = publish(args.out, args.publish)
        except OSError as exc:
            print(f"uav-vlc reproduce: --publish {args.publish}: {exc}", file=sys.stderr)
            return 2
        print(f"reproduce: published {len(written)} files into {args.publish}")
    if report.get("warnings"):
        print(f"reproduce: warnings: {report['warnings']['summary']} (all in results.json)", file=sys.stderr)
    r = report["runs"]
    print(f"reproduce: {r['executed']} runs executed, {r['cached']} cached, {r['failed']} failed, "
          f"{r['skipped']} skipped, "
          f"{report['wall_s']:.0f} s; wrote {args.out / 'results.md'}, {args.out / 'results.json'}, "
          f"{sum(len(v) for v in report['figures'].values())} figures")
    if r["failed"]:
        print(f"uav-vlc reproduce: {r['failed']} runs failed (each with its reason in results.json, 'failed'); "
              "the report lacks them: rerun the same command to retry only these", file=sys.stderr)
        return 1
    return 0
