"""Assembly: the evaluation results of a reproduction as Table I, the headline comparisons
and the data of Figs. 2-5 (results.json's ``profiles`` part)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from vlc.experiments.presets import LEARNED, Preset, preset_params, sweep_values
from vlc.experiments.runs import EvalJob, committed_model, model_history
from vlc.params import profile

#: per-task metrics that are fractions (of slots, of users); every other one (rates, powers,
#: EE, the home error) is a nonnegative quantity
FRACTION_METRICS = frozenset({"feasible", "qos"})


def metric_range(metric: str) -> tuple[float, float]:
    """The range a per-task metric of :func:`vlc.experiments.evaluate.evaluate` cannot leave."""
    return (0.0, 1.0) if metric in FRACTION_METRICS else (0.0, math.inf)


def within_range(summary: dict[str, Any], metric: str) -> dict[str, Any]:
    """A seed-level interval cut to the range its metric cannot leave.

    With 3 or 4 training seeds :func:`vlc.experiments.stats.hierarchical_ci` is the Student-t
    interval over the seed means, which crosses 0 when the seeds disagree (a fraction of
    [-0.16, 0.42]); the true mean lies inside the range, so the cut interval covers it whenever
    the t interval does. The bootstrap intervals never leave the range and are unchanged.
    """
    lo, hi = metric_range(metric)
    low, high = max(summary["low"], lo), min(summary["high"], hi)
    if (low, high) == (summary["low"], summary["high"]) or not (math.isfinite(low) and math.isfinite(high)):
        return summary
    return {**summary, "low": low, "high": high, "half_width": 0.5 * (high - low),
            "method": f"{summary['method']} (cut to the quantity's range)"}


def merge_seeds(label: str, runs: list[dict[str, Any]], seed: int = 0) -> dict[str, Any]:
    """One result from the runs of one configuration, one run per training seed's model.

    Learned policies: ``n_seeds`` models; the summary of each metric is the hierarchical
    bootstrap over seeds and tasks (one seed: the task bootstrap, "single seed"), and
    ``per_task`` is the mean over seeds of each task (same held-out tasks for every seed),
    which the paired % changes use. Other policies: the single run, ``n_seeds`` = 0.
    """
    from vlc.experiments.stats import hierarchical_ci

    learned = label in (*LEARNED, "ppo")
    first = dict(runs[0])
    if not learned:
        return {**first, "n_seeds": 0}
    if len(runs) == 1:
        summary = {k: {**v, "n_seeds": 1, "method": f"{v.get('method', 'bootstrap')} (single seed)"}
                   for k, v in first["summary"].items()}
        return {**first, "summary": summary, "n_seeds": 1}
    if any(r["task_seeds"] != first["task_seeds"] for r in runs):
        raise ValueError(f"{label}: the runs of one configuration flew different tasks")
    summary = {k: within_range(hierarchical_ci([r["per_task"][k] for r in runs], seed=seed).to_dict(), k)
               for k in first["per_task"]}
    for k in first["summary"]:
        summary.setdefault(k, first["summary"][k])  # e.g. at_home (not a per-task metric)
    per_task = {k: [sum(r["per_task"][k][i] for r in runs) / len(runs) for i in range(len(first["task_seeds"]))]
                for k in first["per_task"]}
    return {**first, "summary": summary, "per_task": per_task, "n_seeds": len(runs),
            "wall_s": sum(float(r.get("wall_s") or 0.0) for r in runs),
            "warnings": [w for r in runs for w in r.get("warnings", [])]}


def _summ(res: dict[str, Any] | None, metric: str) -> dict[str, float] | None:
    if res is None:
        return None
    return res["summary"].get(metric)


def _ratio(a: dict[str, Any] | None, b: dict[str, Any] | None, metric: str, seed: int) -> dict[str, float] | None:
    """Percentage change of mean(metric) from b to a, paired by task, with a bootstrap CI."""
    from vlc.experiments.stats import percent_change, ratio_ci

    if a is None or b is None:
        return None
    xa, xb = a["per_task"][metric], b["per_task"][metric]
    paired = a["task_seeds"] == b["task_seeds"]
    if not paired:
        n = min(len(xa), len(xb))
        xa, xb = xa[:n], xb[:n]
        paired = a["task_seeds"][:n] == b["task_seeds"][:n]
    iv = percent_change(ratio_ci(xa, xb, paired=paired, seed=seed))
    seeds = max(int(a.get("n_seeds", 0)), int(b.get("n_seeds", 0)))
    out: dict[str, Any] = {**iv.to_dict(), "paired": paired, "n_seeds": seeds}
    if not math.isfinite(iv.mean):
        out["reason"] = "the reference mean is 0 (no rate at all): a % change is undefined"
    return out


def assemble(preset: Preset, jobs: list[EvalJob], results: list[dict[str, Any] | None],
             ppo_runs: dict[tuple[str, int], dict[str, Any]],
             models_dir: Path | None = None) -> dict[str, Any]:
    """results.json's ``profiles`` part: Table I, headlines, Fig. 2-5 data per profile."""
    out: dict[str, Any] = {}
    grouped: dict[tuple[str, str, str, int, float | None], list[dict[str, Any]]] = {}
    models: dict[tuple[str, str, str, int, float | None], list[dict[str, str]]] = {}
    for job, res in zip(jobs, results, strict=True):
        if res is not None:
            key = (job.profile, job.group, job.label, job.params.led.n_leds, job.x)
            grouped.setdefault(key, []).append(res)
            if job.digest:  # the model files behind a learned policy's cell, in seed order
                models.setdefault(key, []).append({"file": Path(job.spec).name, "digest": job.digest})
    by = {key: merge_seeds(key[2], runs, preset.seed) for key, runs in grouped.items()}
    for prof in preset.profiles:
        base = profile(prof)
        k0 = base.comm.n_users
        table: dict[str, dict[str, Any]] = {}
        for label in preset.table_policies:
            row: dict[str, Any] = {}
            for n in preset.leds:
                res = by.get((prof, "table", label, n, None))
                row[str(n)] = None if res is None else {
                    m: res["summary"][m] for m in ("ee", "ee_tx", "sum_rate", "p_tot", "p_tx", "feasible", "qos")
                } | {"latency_ms": res.get("latency_ms"), "n_tasks": res["n_tasks"], "wall_s": res.get("wall_s"),
                     "n_seeds": res.get("n_seeds", 0), "n_slots": res.get("n_slots"),
                     "models": models.get((prof, "table", label, n, None), [])}
            table[label] = row
        heads: dict[str, Any] = {}
        for label in preset.table_policies:
            r1, r10 = by.get((prof, "table", label, 1, None)), by.get((prof, "table", label, 10, None))
            heads[label] = {
                "rate_n10_vs_n1": _ratio(r10, r1, "sum_rate", preset.seed),
                "ee_n10_vs_n1": _ratio(r10, r1, "ee", preset.seed),
                "ee_tx_n10_vs_n1": _ratio(r10, r1, "ee_tx", preset.seed),
                "power_n10_vs_n1": _ratio(r10, r1, "p_tot", preset.seed),
            }
        meta_sac = {str(n): _ratio(by.get((prof, "table", "meta-sac", n, None)),
                                   by.get((prof, "table", "sac", n, None)), "p_tot", preset.seed)
                    for n in preset.leds}
        # Fig. 3 comparisons at K = 10 and 30 (where swept)
        fig3_cmp: dict[str, Any] = {}
        for pol in preset.sweep_policies:
            for k in (10, 30):
                fig3_cmp[f"{pol}_k{k}"] = _ratio(by.get((prof, "users", pol, 10, float(k))),
                                                 by.get((prof, "users", pol, 1, float(k))), "p_tot", preset.seed)
        sweeps: dict[str, Any] = {}
        for which, metric in (("users", "p_tot"), ("p_max", "sum_rate"), ("r_min", "ee")):
            also = ("ee_tx",) if metric == "ee" else ()  # Fig. 5 under both EE readings
            xs = sweep_values(prof, preset, which)
            curves: dict[str, Any] = {}
            for pol in preset.sweep_policies:
                for n in preset.leds:
                    pts = []
                    for x in xs:
                        res = by.get((prof, which, pol, n, x))
                        if res is not None:
                            pts.append({"x": x, metric: res["summary"][metric],
                                        **{m: res["summary"][m] for m in also},
                                        "feasible": res["summary"]["feasible"]["mean"],
                                        "n_tasks": res["n_tasks"], "n_seeds": res.get("n_seeds", 0)})
                    if pts:
                        curves[f"{pol}|{n}"] = pts
            sweeps[which] = {"metric": metric, "also": list(also), "x": xs, "curves": curves}
        conv: dict[str, Any] = {}
        n_conv = 10 if 10 in preset.leds else preset.leds[0]
        p_conv = preset_params(prof, preset, n_leds=n_conv)
        for algo in LEARNED:
            conv[algo] = model_history(committed_model(algo, p_conv, models_dir))
        ppo = ppo_runs.get((prof, n_conv))
        conv["ppo"] = ppo.get("history") if ppo else None
        g = by.get((prof, "table", "greedy", n_conv, None))
        conv["greedy"] = _summ(g, "p_tot")
        g_feas = _summ(g, "feasible")
        out[prof] = {
            "nominal": {"n_users": k0, "p_max_w": base.comm.p_max_w, "r_min_bit_s_hz": base.comm.r_min_bit_s_hz,
                        "n_slots": preset.n_slots or base.flight.n_slots, "params": base.to_dict()},
            "table1": table, "headlines": heads, "power_meta_vs_sac": meta_sac, "fig3_comparisons": fig3_cmp,
            "sweeps": sweeps, "fig2": {"n_leds": n_conv, "curves": conv,
                                       "greedy_feasible": g_feas["mean"] if g_feas else None},
            "claims": claims(prof, preset, table),
        }
    return out


def trend(values: list[dict[str, Any] | None]) -> str:
    """"rises" / "falls" with N when the means are monotone, "not monotone" otherwise;
    "(intervals overlap)" when neighbouring intervals overlap or are missing."""
    if any(v is None or not math.isfinite(float(v.get("mean", math.nan))) for v in values) or len(values) < 2:
        return "n/a"
    m = [float(v["mean"]) for v in values if v is not None]
    if all(b > a for a, b in itertools.pairwise(m)):
        word = "rises"
    elif all(b < a for a, b in itertools.pairwise(m)):
        word = "falls"
    else:
        word = "not monotone"
    sep = all(v is not None and math.isfinite(float(v.get("low", math.nan))) for v in values) and all(
        a["high"] < b["low"] or b["high"] < a["low"] for a, b in itertools.pairwise(values)
        if a is not None and b is not None)
    return word if sep else f"{word} (intervals overlap or missing)"


def claims(prof: str, preset: Preset, table: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The claim-by-claim arithmetic of a profile: EE's trend with N under both readings,
    the EE_tx floor of feasible slots and which cells fall below it, the largest P_tot cut."""
    from vlc.experiments.claims import (
        PAPER_V_MAX_PRINTED_M_S,
        below_floor,
        ee_tx_floor,
        max_power_cut,
        printed_rotor,
    )
    from vlc.experiments.presets import PAPER_TABLE1

    base = preset_params(prof, preset)
    floor = ee_tx_floor(base)
    ee_trend = {pol: {key: {"values": [(row.get(str(n)) or {}).get(key) for n in preset.leds],
                         "trend": trend([(row.get(str(n)) or {}).get(key) for n in preset.leds])}
                   for key in ("ee", "ee_tx")} for pol, row in table.items()}
    ours_below = [f"{pol} N={n}" for pol, row in table.items() for n in preset.leds
                  if row.get(str(n)) and row[str(n)]["ee_tx"]["mean"] < floor]
    cuts: dict[str, Any] = {}
    p10 = preset_params(prof, preset, n_leds=10)
    readings: tuple[tuple[str, dict[str, Any]], ...] = (
        ("model", {}),
        ("printed_rotor_vmax20", {"rotor": printed_rotor(p10), "v_max_m_s": PAPER_V_MAX_PRINTED_M_S}))
    for name, kw in readings:
        if name != "model" and prof != "paper":
            continue
        c = max_power_cut(p10, **kw)
        cuts[name] = {"hover_w": c.hover_w, "cruise_w": c.cruise_w, "cruise_speed_m_s": c.cruise_speed_m_s,
                      "p_tx_min_w": c.p_tx_min_w, "p_tx_max_w": c.p_tx_max_w, "cut": c.cut,
                      "propulsion_cut": c.propulsion_cut}
    return {"ee_tx_floor": floor, "paper_table1_below_floor": [list(e) for e in below_floor(PAPER_TABLE1, floor)],
            "ours_below_floor": ours_below, "ee_trend": ee_trend, "max_power_cut_n10": cuts}


PIN_METRICS = ("ee", "ee_tx", "sum_rate", "p_tot", "p_tx", "feasible", "qos")


def pinned(jobs: list[EvalJob], results: list[dict[str, Any] | None]) -> list[dict[str, Any]]:
    """results.json's ``pins``: each pinned run (:attr:`Preset.pins`) with everything needed
    to recompute it (parameters, policy, model file and its digest, task seed) and its
    per-task values and summaries."""
    out = []
    for job, res in zip(jobs, results, strict=True):
        if job.group != "pin" or res is None:
            continue
        model = Path(job.spec).name if job.digest else None
        out.append({"profile": job.profile, "policy": job.label, "n_leds": job.params.led.n_leds,
                    "model": model, "model_digest": job.digest or None, "tasks": job.tasks, "seed": job.seed,
                    "params": job.params.to_dict(), "task_seeds": res["task_seeds"], "n_slots": res["n_slots"],
                    "per_task": {m: res["per_task"][m] for m in PIN_METRICS},
                    "summary": {m: res["summary"][m] for m in PIN_METRICS}})
    return out
