"""The report of a reproduction: results.md (ours beside the paper's printed numbers) and
the PNG figures."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vlc.experiments.claim_index import claim_index, derivations
from vlc.experiments.presets import PAPER_HEADLINES, PAPER_TABLE1
from vlc.experiments.tables import trend


def _fmt(s: dict[str, Any] | None, digits: int = 3) -> str:
    from vlc.experiments.stats import fmt_interval

    return fmt_interval(s, digits)


def _pct(s: dict[str, Any] | None) -> str:
    from vlc.experiments.stats import no_interval_text

    if s and s.get("reason"):
        return "undefined (reference 0)"
    if not s or not math.isfinite(s.get("mean", math.nan)):
        return "n/a"
    lo, hi = s.get("low", math.nan), s.get("high", math.nan)
    band = f" [{lo:+.1f}, {hi:+.1f}]" if math.isfinite(lo) and math.isfinite(hi) \
        else f" ({no_interval_text(int(s.get('n', 0)))})"
    return f"{s['mean']:+.1f} %{band}"


def is_smoke(report: dict[str, Any]) -> bool:
    return report["preset"]["name"] == "smoke"


def smoke_tag(report: dict[str, Any]) -> list[str]:
    """The warning every table of a smoke run carries (empty for other presets)."""
    if not is_smoke(report):
        return []
    pre = report["preset"]
    return [f"*Smoke run ({pre['n_slots'] or 'profile'}-slot missions, {pre['tasks']} tasks per cell): "
            "these numbers mean nothing.*", ""]


def _seeds_text(cells: Sequence[dict[str, Any] | None], labels: Sequence[str]) -> str:
    """'meta-sac 1 (single seed), sac 3' for the learned policies among ``labels``."""
    per: dict[str, int] = {}
    for lab, c in zip(labels, cells, strict=True):
        if c and c.get("n_seeds"):
            per[lab] = max(per.get(lab, 0), int(c["n_seeds"]))
    if not per:
        return "no learned policy"
    return ", ".join(f"{k} {v}" + (" (single seed)" if v == 1 else "") for k, v in per.items())


def _basis(table1: dict[str, Any], leds: Sequence[int]) -> str:
    """How many tasks and training seeds stand behind each cell of a Table I layout."""
    cells, labels = [], []
    tasks: dict[str, set[int]] = {}
    for pol, row in table1.items():
        for n in leds:
            c = row.get(str(n))
            if c:
                cells.append(c)
                labels.append(pol)
                tasks.setdefault(pol, set()).add(int(c["n_tasks"]))
    by_count: dict[str, list[str]] = {}
    for pol, ts in tasks.items():
        by_count.setdefault("/".join(str(t) for t in sorted(ts)), []).append(pol)
    t_text = "; ".join(f"{k} task{'' if k == '1' else 's'}: {', '.join(v)}" for k, v in by_count.items()) or "no runs"
    return f"Behind each cell: {t_text}; training seeds: {_seeds_text(cells, labels)}."


def make_figures(report: dict[str, Any], out_dir: Path) -> dict[str, list[str]]:
    """Write the PNGs; returns profile -> list of relative paths."""
    from vlc.experiments.figures import (
        N_COLORS,
        POLICY_MARKERS,
        POLICY_STYLES,
        Series,
        plot_convergence,
        plot_series,
        plot_table_bars,
    )

    made: dict[str, list[str]] = {}
    fig_dir = out_dir / "figures"
    for prof, d in report["profiles"].items():
        files: list[str] = []
        note = f"profile {prof}; mean and 95 % interval over held-out tasks; preset {report['preset']['name']}"
        if is_smoke(report):
            note += " (SMOKE RUN: these numbers mean nothing)"
        # Table I bars
        leds = report["preset"]["leds"]
        rows: dict[str, dict[int, tuple[float, float, float]]] = {}
        for pol, row in d["table1"].items():
            rows[pol] = {}
            for n in leds:
                cell = row.get(str(n))
                if cell:
                    e = cell["ee"]
                    rows[pol][n] = (e["mean"], e["low"], e["high"])
        paper_rows: dict[str, Sequence[float]] = dict(PAPER_TABLE1) if list(leds) == [1, 10, 20] else {}
        p = plot_table_bars(rows, paper_rows, leds, ylabel="EE [bit/J/Hz]",
                            title=f"Table I: average EE ({prof} profile); stars: paper's printed values",
                            path=fig_dir / f"table1_ee_{prof}.png", note=note)
        files.append(str(p.relative_to(out_dir)))
        # Fig. 2 convergence
        conv = d["fig2"]["curves"]
        g = conv.get("greedy")
        p = plot_convergence({k: conv.get(k) or [] for k in ("meta-sac", "sac", "ppo")},
                             greedy=(g["mean"], g["low"], g["high"]) if g else None,
                             greedy_feasible=d["fig2"].get("greedy_feasible"),
                             title=f"Fig. 2: convergence, N = {d['fig2']['n_leds']} ({prof})",
                             path=fig_dir / f"fig2_convergence_{prof}.png",
                             note=f"profile {prof}; SAC/Meta-SAC: held-out evaluation during uav-vlc "
                             "train; PPO: training rollouts; greedy: this evaluation")
        files.append(str(p.relative_to(out_dir)))
        # Figs. 3-5
        spec = {"users": ("Fig. 3: P_tot vs K", "K (users)", "P_tot [W]", "fig3_ptot_vs_k"),
                "p_max": ("Fig. 4: sum rate vs P_max", "P_max [W]", "sum rate [bit/s/Hz]", "fig4_rate_vs_pmax"),
                "r_min": ("Fig. 5: EE vs R_min", "R_min [bit/s/Hz]", "EE [bit/J/Hz]", "fig5_ee_vs_rmin")}
        for which, (title, xl, yl, stem) in spec.items():
            sw = d["sweeps"][which]
            series = []
            for key, pts in sw["curves"].items():
                pol, n = key.split("|")
                m = sw["metric"]
                series.append(Series(label=f"{pol} N={n}", x=[q["x"] for q in pts],
                                     mean=[q[m]["mean"] for q in pts], low=[q[m]["low"] for q in pts],
                                     high=[q[m]["high"] for q in pts], color=N_COLORS.get(int(n)),
                                     linestyle=POLICY_STYLES.get(pol, "-"), marker=POLICY_MARKERS.get(pol, "o")))
            p = plot_series(series, xlabel=xl, ylabel=yl, title=f"{title} ({prof})",
                            path=fig_dir / f"{stem}_{prof}.png", note=note)
            files.append(str(p.relative_to(out_dir)))
        made[prof] = files
    return made


def _condense(notes: Sequence[str]) -> list[str]:
    """Group "prof: no X model for N=n, K=k (group)" notes by profile and policy."""
    import re

    groups: dict[str, list[str]] = {}
    for note in notes:
        m = re.match(r"(\w+): no (\S+) model for (N=\d+, K=\d+) \((.*)\)$", note)
        if not m:
            groups.setdefault(note, [])
            continue
        groups.setdefault(f"{m.group(1)}: no {m.group(2)} model", []).append(f"{m.group(3)} ({m.group(4)})")
    return [k if not v else f"{k} for " + "; ".join(sorted(set(v))) for k, v in groups.items()]



def _table1_beside_paper(table1: dict[str, Any], leds: Sequence[int], key: str) -> list[str]:
    """Rows of Table I: our ``key`` per policy and N beside the paper's printed value."""
    out = []
    for pol, row in table1.items():
        paper = PAPER_TABLE1.get(pol)
        cells = []
        for n in leds:
            cell = row.get(str(n))
            pv = paper[(1, 10, 20).index(n)] if paper and n in (1, 10, 20) else None
            cells += [_fmt(cell[key]) if cell else "n/a", f"{pv:g}" if pv is not None else "-"]
        out.append(f"| {pol} | " + " | ".join(cells) + " |")
    return out


def _ppo_header(report: dict[str, Any]) -> str:
    """What the PPO rows are: the committed models' own step counts, or trained here."""
    ppo = report.get("ppo") or {}
    steps = sorted({int(v["total_steps"]) for v in ppo.values() if v.get("committed") and v.get("total_steps")})
    trained = [k for k, v in ppo.items() if not v.get("committed")]
    parts = []
    if steps:
        parts.append("committed models, " + " / ".join(f"{s // 1000}k" if s % 1000 == 0 else str(s) for s in steps)
                     + " training steps (per model below)")
    if trained:
        parts.append(f"{len(trained)} trained here for {report['preset']['ppo_steps']} steps, seed "
                     f"{report['preset']['seed']}")
    return "; ".join(parts) or "no PPO models"


def _claims_lines(report: dict[str, Any], prof: str, d: dict[str, Any]) -> list[str]:
    """The paper's claims under both EE readings, with the bound arithmetic."""
    pre = report["preset"]
    cl = d.get("claims")
    if not cl:
        return []
    leds = pre["leds"]
    lines = ["### The paper's claims under both EE readings", "", *smoke_tag(report)]
    lines += ["Readings: **EE** = sum rate / P_tot with propulsion (DESIGN 3.4); **EE_tx** = sum rate / "
              "(P_led + P_cir), transmit side only.", "",
              "| claim (paper) | reading | " + " | ".join(pre["table_policies"]) + " |",
              "|---|---|" + "---|" * len(pre["table_policies"])]
    for key, label in (("ee", "EE (with propulsion)"), ("ee_tx", "EE_tx (transmit only)")):
        lines.append(f"| EE grows with N = {' -> '.join(str(n) for n in leds)} (Table I: 2.37 -> 3.41 -> 4.93 for "
                     f"Meta-SAC) | {label} | " + " | ".join(
                         cl["ee_trend"].get(pol, {}).get(key, {}).get("trend", "n/a")
                         for pol in pre["table_policies"]) + " |")
    for key, label in (("ee_n10_vs_n1", "EE (with propulsion)"), ("ee_tx_n10_vs_n1", "EE_tx (transmit only)")):
        lines.append(f"| EE, N = 10 vs N = 1: {PAPER_HEADLINES['ee_n10_vs_n1'][0]:+g} % (abstract) | {label} | "
                     + " | ".join(_pct(d["headlines"][pol].get(key)) for pol in pre["table_policies"]) + " |")
    sw = d["sweeps"]["r_min"]
    for key, label in (("ee", "EE (with propulsion)"), ("ee_tx", "EE_tx (transmit only)")):
        cells = []
        for pol in pre["table_policies"]:
            pts = sw["curves"].get(f"{pol}|10")
            cells.append(trend([q.get(key) for q in pts]).replace("rises", "rises with R_min")
                         .replace("falls", "falls with R_min") if pts else "-")
        lines.append(f"| Fig. 5: the higher R_min, the lower the EE (N = 10) | {label} | " + " | ".join(cells) + " |")
    lines += ["", "The EE_tx floor of feasible slots and the largest possible power cut: section \"Derivations\"."]
    return [*lines, ""]


def _pins_lines(report: dict[str, Any]) -> list[str]:
    """The pinned runs (results.json ``pins``) that tests/vlc/experiments/test_pinned_results.py
    recomputes."""
    pins = report.get("pins") or []
    if not pins:
        return []
    lines = ["## Pinned runs", "", *smoke_tag(report),
             "Each evaluated once more on its own held-out tasks (separate runs: the environment draws the CSI "
             "noise of a batch of tasks together, so they are not the first tasks of Table I); their per-task "
             "values are in results.json (`pins`). `tests/vlc/experiments/test_pinned_results.py` recomputes them, "
             "and the physical Table I cells of greedy and Meta-SAC at N = 10 (all tasks and seeds), and requires "
             "agreement within 1e-6 relative per value: the evaluation is deterministic (same parameters, model "
             "file, task seed and task count give the same numbers), 1e-6 leaves room for float32 rounding of the "
             "policy network on another CPU, while only changing which tasks fly in one batch (which changes the "
             "CSI-noise draws) already moved per-task P_tot by 7e-5 to 5e-3 and EE by 3e-3 to 0.13 relative.", "",
             "| profile | policy | N | model | tasks | EE | EE_tx | P_tot [W] | feasible slots |", "|---|---|---|---|---|---|---|---|---|"]
    for p in pins:
        s = p["summary"]
        lines.append(f"| {p['profile']} | {p['policy']} | {p['n_leds']} | {p['model'] or '-'} | {p['tasks']} | "
                     f"{_fmt(s['ee'])} | {_fmt(s['ee_tx'])} | {_fmt(s['p_tot'], 4)} | {_fmt(s['feasible'], 2)} |")
    return [*lines, ""]


def render_markdown(report: dict[str, Any]) -> str:
    """results.md: every number of ours beside the paper's."""
    from vlc.experiments.stats import MIN_N_BOOT

    pre = report["preset"]
    smoke = is_smoke(report)
    lines = [f"# Reproduction results (preset `{pre['name']}`{', SMOKE RUN' if smoke else ''})", ""]
    if smoke:
        lines += [f"> **Smoke run.** {pre['n_slots']}-slot missions and {pre['tasks']} tasks per cell: this preset "
                  "checks that the pipeline runs end to end. **Its numbers mean nothing**; read `--preset full`.", ""]
    lines += [
        f"- command: `{report['command']}`",
        f"- date: {report['date']} ; machine: {report['machine']}",
        f"- wall time: {report['wall_s']:.0f} s ; runs: {report['runs']['executed']} executed, "
        f"{report['runs']['cached']} from cache, {report['runs']['failed']} failed, "
        f"{report['runs'].get('skipped', 0)} skipped (time budget) ; workers: {report['workers']}"
        + (f" ; the runs' own times summed (cached ones included): {report['runs_own_s']:.0f} s"
           if report.get("runs_own_s") else ""),
        f"- held-out task seed: {pre['seed']} (stream `SeedSequence(({pre['seed']}, EVAL_STREAM))`), "
        f"{pre['tasks']} tasks per Table I run, {pre['sweep_tasks']} per sweep run, oracle "
        f"{pre['oracle_tasks']} ({', '.join(f'{k}: {v}' for k, v in pre['oracle_tasks_by_profile'].items()) or 'all profiles'}) "
        f"in Table I and {pre['oracle_sweep_tasks']} in sweeps; L = {pre['n_slots'] or 'profile'} slots",
        f"- PPO: {_ppo_header(report)}",
        "- training seeds: one model file per seed (`<algo>_<profile>_n<N>_k<K>[_s<seed>].pt`); every table says how "
        "many stand behind it, and \"single seed\" where the interval cannot hold seed-to-seed variance",
        "- intervals (95 %): percentile bootstrap over tasks for means (it stays inside the quantity's range), "
        "hierarchical bootstrap (seeds, then tasks within a seed) where a policy has several training seeds; "
        f"paired percentile bootstrap (2000 resamples) over tasks for % changes; fewer than {MIN_N_BOOT} tasks: "
        "no interval (\"n = 3, no interval\")",
        "- EE = sum rate / P_tot [bit/J/Hz] (P_tot includes propulsion); EE_tx = sum rate / (P_led + P_cir); "
        "every EE claim is shown under both readings",
        f"- sweeps (Figs. 3-5): {', '.join(pre['sweep_policies'])} at N = {', '.join(map(str, pre['leds']))} ("
        + (f"the oracle in the {', '.join(pre['oracle_sweep_profiles'])} profile only"
           if pre['oracle_sweep_profiles'] and pre['oracle_in_sweeps'] else "no oracle in the sweeps")
        + "); a learned policy's input size "
        "is fixed by its K, so it appears in Fig. 3 only at its K; in Figs. 4, 5 the committed Meta-SAC flies the "
        "shifted P_max / R_min as trained (neither enters its observation), without adaptation; greedy and the "
        "oracle re-solve every configuration",
        "- oracle: `OracleAllocator` with a reduced hover search per profile: " + "; ".join(
            f"{k}: {', '.join(f'{a}={b}' for a, b in v.get('hover_kwargs', {}).items())}, re-planned after "
            f"{v.get('replan_m', 'n/a'):g} m" for k, v in pre['oracle_kwargs'].items()),
        "- regenerate (also after retraining the models in vlc/models/): `uav-vlc reproduce --preset full --out "
        "runs/full --publish docs` rewrites docs/results.json, docs/results.md and docs/figures; with the same "
        "`--out` only the runs whose configuration, model file or code changed are redone",
        "",
    ]
    if report.get("warnings"):
        lines += [f"- warnings during the runs: {report['warnings']['summary']}", ""]
    if report.get("notes"):
        lines += ["Runs that could not be planned (no model):", ""] + [f"- {n}" for n in _condense(report["notes"])] + [""]
    if report.get("not_run"):
        lines += ["Runs not done (time budget; a rerun continues from the cache):", ""] + [
            f"- {n}" for n in report["not_run"]] + [""]
    ppo = report.get("ppo") or {}
    if ppo:
        lines += ["PPO models:", ""] + [
            f"- {k.replace('|', ', N=')}: {'committed ' if v.get('committed') else 'trained here '}"
            f"`{Path(v['path']).name}`" + (f", {v['total_steps']} steps" if v.get("total_steps") else "")
            + (f" (`{v['command']}`)" if v.get("command") else "") for k, v in ppo.items()] + [""]
    if report.get("failed"):
        lines += ["Runs that failed:", ""] + [f"- {k}: {v}" for k, v in report["failed"].items()] + [""]
    lines += [*claim_index(report, smoke_tag(report), lambda d: _basis(d["table1"], pre["leds"])), *derivations(report, smoke_tag(report)), *_pins_lines(report)]
    for prof, d in report["profiles"].items():
        nom = d["nominal"]
        leds = pre["leds"]
        basis = _basis(d["table1"], leds)
        lines += [f"## Profile `{prof}` (K = {nom['n_users']}, P_max = {nom['p_max_w']:g} W, "
                  f"R_min = {nom['r_min_bit_s_hz']:g} bit/s/Hz, L = {nom['n_slots']})", ""]
        for key, title in (("ee", "### Table I: average EE (with propulsion)"),
                           ("ee_tx", "Table I with EE_tx = sum rate / (P_led + P_cir) (propulsion excluded), the "
                                     "same runs, beside the paper's Table I:")):
            label = {"ee": "EE", "ee_tx": "EE_tx"}[key]
            lines += [title, "", *smoke_tag(report), basis, "",
                      "| scheme | " + " | ".join(f"N={n} ours {label} | N={n} paper" for n in leds) + " |",
                      "|---|" + "---|---|" * len(leds),
                      *_table1_beside_paper(d["table1"], leds, key), ""]
        lines += [
            "Same runs, other metrics (mean [95 % interval]):",
            "",
            *smoke_tag(report),
            "| scheme | N | tasks x seeds | sum rate [bit/s/Hz] | P_tot [W] | P_led+P_cir [W] | EE_tx [bit/J/Hz] | feasible slots | users at R_min | decide() median ms |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for pol, row in d["table1"].items():
            for n in leds:
                cell = row.get(str(n))
                if not cell:
                    continue
                lat = cell.get("latency_ms") or {}
                seeds = cell.get("n_seeds", 0)
                ts = f"{cell['n_tasks']} x {seeds}" + (" (single seed)" if seeds == 1 else "") if seeds \
                    else f"{cell['n_tasks']} (no training)"
                lines.append(f"| {pol} | {n} | {ts} | {_fmt(cell['sum_rate'])} | {_fmt(cell['p_tot'], 4)} | "
                             f"{_fmt(cell['p_tx'])} | {_fmt(cell['ee_tx'])} | {_fmt(cell['feasible'], 2)} | "
                             f"{_fmt(cell['qos'], 2)} | {lat.get('median', math.nan):.3f} |")
        lines += [
            "",
            "### Headline comparisons (ours: % change, paired over the same tasks; paper's printed value)",
            "",
            *smoke_tag(report),
            basis + " The % change intervals are over tasks.",
            "",
            "| comparison | paper | " + " | ".join(pre["table_policies"]) + " |",
            "|---|---|" + "---|" * len(pre["table_policies"]),
        ]
        for key, hkey, reading in (("rate_n10_vs_n1", "rate_n10_vs_n1", ""),
                                   ("ee_n10_vs_n1", "ee_n10_vs_n1", " [EE with propulsion]"),
                                   ("ee_tx_n10_vs_n1", "ee_n10_vs_n1", " [EE_tx, transmit only]"),
                                   ("power_n10_vs_n1", "power_n10_vs_n1", "")):
            pv, desc = PAPER_HEADLINES[hkey]
            lines.append(f"| {desc}{reading} | {pv:+g} % | " + " | ".join(
                _pct(d["headlines"][pol].get(key)) for pol in pre["table_policies"]) + " |")
        pv, desc = PAPER_HEADLINES["power_meta_vs_sac"]
        lines.append(f"| {desc}, N = 10 | {pv:+g} % | " + _pct(d["power_meta_vs_sac"].get("10"))
                     + " (Meta-SAC vs SAC)" + " |" * len(pre["table_policies"]))
        for key, k in (("power_n10_vs_n1_k10", 10), ("power_n10_vs_n1_k30", 30)):
            pv, desc = PAPER_HEADLINES[key]
            vals = [_pct(d["fig3_comparisons"].get(f"{pol}_k{k}")) if pol in pre["sweep_policies"] else "-"
                    for pol in pre["table_policies"]]
            lines.append(f"| {desc} | {pv:+g} % | " + " | ".join(vals) + " |")
        lines += ["", *_claims_lines(report, prof, d)]
        lines += ["### Figures", ""]
        for f in report["figures"].get(prof, []):
            lines.append(f"![{Path(f).stem}]({f})")
            lines.append("")
        for which, label in (("users", "Fig. 3 (P_tot vs K)"), ("p_max", "Fig. 4 (sum rate vs P_max)"),
                             ("r_min", "Fig. 5 (EE vs R_min)")):
            sw = d["sweeps"][which]
            m = sw["metric"]
            pts_all = [q for pts in sw["curves"].values() for q in pts]
            t_counts = "/".join(str(t) for t in sorted({int(q.get("n_tasks", 0)) for q in pts_all})) or "0"
            s_counts = sorted({int(q.get("n_seeds", 0)) for q in pts_all if q.get("n_seeds")})
            s_text = ("training seeds " + "/".join(map(str, s_counts)) + (" (single seed)" if s_counts == [1] else "")) \
                if s_counts else "no learned policy"
            for mm in (m, *sw.get("also", [])):
                reading = {"ee": " (with propulsion)", "ee_tx": " (EE_tx, transmit only)"}.get(mm, "")
                lines += [
                    f"{label}: {mm}{reading}, mean [95 % interval] (feasible-slot fraction)",
                    "",
                    *smoke_tag(report),
                    f"Behind each point: {t_counts} tasks; {s_text}.",
                    "",
                    "| policy, N | " + " | ".join(f"{x:g}" for x in sw["x"]) + " |",
                    "|---|" + "---|" * len(sw["x"]),
                ]
                for key, pts in sw["curves"].items():
                    at = {q["x"]: q for q in pts}
                    lines.append(f"| {key.replace('|', ', N=')} | " + " | ".join(
                        f"{_fmt(at[x].get(mm))} ({at[x]['feasible']:.2f})" if x in at else "-"
                        for x in sw["x"]) + " |")
                lines.append("")
        conv = d["fig2"]["curves"]
        lines += ["Fig. 2 data (mean P_tot per slot over the last 10 % of training; one training run each):", ""]
        lines += smoke_tag(report)
        for algo in ("meta-sac", "sac", "ppo"):
            hist = conv.get(algo)
            if hist:
                tail = hist[-max(1, len(hist) // 10):]
                lines.append(f"- {algo}: {sum(h['p_tot_w'] for h in tail) / len(tail):.4g} W "
                             f"after {hist[-1].get('episodes', len(hist)):g} episodes")
            else:
                lines.append(f"- {algo}: no training history available")
        if conv.get("greedy"):
            lines.append(f"- greedy (evaluation): {_fmt(conv['greedy'], 4)} W")
        lines.append("")
    return "\n".join(lines)


#: results.json keys that measure the run (times, command, date, machine), not its results
RUN_KEYS = frozenset({"wall_s", "latency_ms", "date", "command", "machine", "workers", "runs_own_s", "figures", "runs"})


def metrics_of(report: Any) -> Any:
    """A results.json without what measures the run: what two runs of one configuration share."""
    if isinstance(report, dict):
        return {k: metrics_of(v) for k, v in report.items() if k not in RUN_KEYS}
    if isinstance(report, list):
        return [metrics_of(v) for v in report]
    return report


def value_count(x: Any) -> int:
    """How many values (leaves) a results.json part holds: what a comparison compares."""
    if isinstance(x, dict):
        return sum(value_count(v) for v in x.values())
    if isinstance(x, list):
        return sum(value_count(v) for v in x)
    return 1


def metric_differences(a: Any, b: Any) -> list[str]:
    """Every place where two reports' metrics differ, as `path: a != b` (empty when equal)."""
    return _differences(metrics_of(a), metrics_of(b), "")


def _differences(a: Any, b: Any, where: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            at = f"{where}.{k}" if where else str(k)
            if k not in a or k not in b:
                out.append(f"{at}: only in {'the second' if k not in a else 'the first'}")
            else:
                out += _differences(a[k], b[k], at)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} entries != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, f"{where}[{i}]")]
    both_nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    return [] if a == b or both_nan else [f"{where}: {a!r} != {b!r}"]
