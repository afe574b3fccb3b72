"""Feasibility study of P1 (DESIGN 3.5): how often can the UAV serve every user at R_min?

For random tasks (``vlc.env.sample_task``: hotspot centre within ``hotspot_center_max_m``
of home, K users uniform in a disc of radius ``hotspot_radius_m``), the oracle
(``vlc.alloc.oracle.search_hover``: position grid + compass refinement, LED set with swap
search, SIC order weakest-first) looks for the best hover position. The criterion is the
*robust* noise margin there (``noise_margin_db(..., robust=True)``): every allocator decides
on the estimated CSI, so a slot counts as feasible only if C1 holds for every true channel
within the CSI error bound |h - h_hat| <= delta |h| (E4). Reported per configuration: the
fraction of tasks with a robust margin >= 0, the fraction feasible with perfect CSI (for
reference), the median transmit power of the perfect-CSI solutions, and the median robust
and perfect-CSI noise margins (dB) at the position found.

Sweeps (each around the profile's defaults, for N = 1, 10, 20): K, R_min, hotspot radius,
LED tilt (N = 10, 20), and the SIC rule (explicit weakest-first order vs. the model's
"ascending effective gain" rule). The ``paper`` profile's normalised noise is chosen from
the robust noise margin: P1 at a position is robustly feasible for sigma^2 <= s*^2
sigma_ref^2 as long as the robust problem stays noise-limited, so the sigma^2 that makes
90 % of tasks feasible is sigma_ref^2 times the 10th percentile of s*^2, and we take half of
it (3 dB of slack). With imperfect CSI the interference a user cannot cancel grows with K:
the study also sweeps K at the paper's R_min and reports, per K, whether the robust margin
still grows 1:1 as the noise falls (noise-limited: a noise level exists) or saturates
(interference-limited: no noise level makes P1 robustly feasible).

Usage:  python benchmarks/feasibility.py [--tasks 20] [--seed 2026] [--out docs] [--quick]
Writes docs/feasibility.json, docs/feasibility.md and docs/feasibility_*.png.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vlc.alloc.oracle import noise_margin_db, search_hover  # noqa: E402
from vlc.channel import led_directions, los_gain  # noqa: E402
from vlc.dimming import hybrid_dimming  # noqa: E402
from vlc.env import sample_task  # noqa: E402
from vlc.params import SystemParams, profile  # noqa: E402

N_VALUES = (1, 10, 20)
COLORS = {1: "tab:blue", 10: "tab:orange", 20: "tab:green"}


@dataclass
class Config:
    sweep: str
    value: float
    n_leds: int
    params: SystemParams
    consistent_order: bool = False


def _with(p: SystemParams, n: int, **groups: dict[str, Any]) -> SystemParams:
    led = dict(groups.pop("led", {}))
    led["n_leds"] = n
    return p.with_(led=led, **groups)


def physical_configs(base: SystemParams) -> list[Config]:
    out: list[Config] = []
    k0, r0 = base.comm.n_users, base.comm.r_min_bit_s_hz
    h0, t0 = base.task.hotspot_radius_m, base.optics.led_tilt_deg
    for n in N_VALUES:
        for k in sorted({1, 2, 3, 4, 6, 8, k0}):
            out.append(Config("K", k, n, _with(base, n, comm={"n_users": k})))
        for r in sorted({0.25, 0.5, 1.0, 1.5, 2.0, r0}):
            out.append(Config("R_min", r, n, _with(base, n, comm={"r_min_bit_s_hz": r})))
        for hr in sorted({5.0, 10.0, 15.0, 20.0, h0}):
            out.append(Config("hotspot_radius_m", hr, n, _with(base, n, task={"hotspot_radius_m": hr})))
        if n > 1:
            for tilt in sorted({15.0, 30.0, 45.0, t0}):
                out.append(Config("led_tilt_deg", tilt, n, _with(base, n, optics={"led_tilt_deg": tilt})))
        out.append(Config("sic_rule", 1.0, n, _with(base, n), consistent_order=True))
    return out


def run_config(cfg: Config, n_tasks: int, seed: int) -> dict[str, Any]:
    """Feasible fraction, powers and margins over ``n_tasks`` seeded tasks."""
    rng = np.random.default_rng(seed)  # the same task seeds for every configuration
    feas_nominal, p_tx, margins, nominal, alt = [], [], [], [], []
    for _ in range(n_tasks):
        task = sample_task(rng, cfg.params)
        hv = search_hover(task.user_pos0_m, cfg.params, consistent_order=cfg.consistent_order)
        r = hv.result
        feas_nominal.append(bool(r.feasible))
        if r.feasible:
            p_tx.append(r.p_tx_w)
        h = los_gain(hv.position_m, task.user_pos0_m,
                     led_directions(cfg.params.led.n_leds, cfg.params.optics.led_tilt_deg),
                     cfg.params.optics)
        nominal.append(noise_margin_db(h, r.led_mask, r.order, cfg.params,
                                       consistent_order=cfg.consistent_order))
        margins.append(noise_margin_db(h, r.led_mask, r.order, cfg.params,
                                       consistent_order=cfg.consistent_order, robust=True))
        alt.append(float(hv.position_m[2]))
    m = np.array(margins, float)
    mn = np.array(nominal, float)
    ok = np.nan_to_num(m, nan=-math.inf) >= 0.0
    return {
        "sweep": cfg.sweep, "value": cfg.value, "n_leds": cfg.n_leds,
        "consistent_order": cfg.consistent_order, "n_tasks": n_tasks,
        "feasible_fraction": float(np.mean(ok)),  # robust margin >= 0 (the criterion)
        "feasible_fraction_perfect_csi": float(np.mean(feas_nominal)),
        "median_p_tx_w": float(np.median(p_tx)) if p_tx else None,
        "median_margin_db": _median(m),
        "median_margin_perfect_csi_db": _median(mn),
        "margins_db": [None if not math.isfinite(x) else round(float(x), 3) for x in m],
        "median_altitude_m": float(np.median(alt)),
    }


def _median(x: np.ndarray) -> float | None:
    f = x[np.isfinite(x)]
    return float(np.median(f)) if len(f) else None


def _paper_margins(p: SystemParams, n: int, n_tasks: int, seed: int) -> list[float]:
    """Robust noise margins [dB] of the paper profile at the oracle's best hover points."""
    rng = np.random.default_rng(seed)
    dirs = led_directions(n, p.optics.led_tilt_deg)
    return [_oracle_point_margin(sample_task(rng, p).user_pos0_m, p, dirs) for _ in range(n_tasks)]


def _oracle_point_margin(users: np.ndarray, p: SystemParams, dirs: np.ndarray) -> float:
    """Robust noise margin [dB] at the oracle's hover search's position, LED set and order."""
    hv = search_hover(users, p, grid_xy=3, grid_z=3, refine_iters=8)
    h = los_gain(hv.position_m, users, dirs, p.optics)
    return float(noise_margin_db(h, hv.result.led_mask, hv.result.order, p, robust=True))


def _paper_margins_two_points(p: SystemParams, n: int, n_tasks: int, seed: int) -> dict[str, list[float]]:
    """Robust noise margins [dB] at two hover candidates per task: the oracle's search (which
    minimises the nominal transmit power, so it can end where the robust margin is poor) and
    greedy's hover point (above the users' centroid, all of them inside 90 % of the field of
    view) with greedy's LED set and SIC order; P1 is robustly feasible at a task's best hover
    point if either margin is >= 0."""
    from vlc.alloc.baselines import GreedyAllocator, hover_point
    from vlc.alloc.types import Observation

    rng = np.random.default_rng(seed)
    dirs = led_directions(n, p.optics.led_tilt_deg)
    greedy = GreedyAllocator(p)
    oracle, at_greedy = [], []
    for _ in range(n_tasks):
        task = sample_task(rng, p)
        oracle.append(_oracle_point_margin(task.user_pos0_m, p, dirs))
        q = hover_point(task.user_pos0_m, p)
        hg = los_gain(q, task.user_pos0_m, dirs, p.optics)
        a = greedy.decide(Observation(csi_hat=hg, uav_pos_m=q, uav_vel_m_s=np.zeros(3), slots_left=p.flight.n_slots,
                                      user_pos_m=task.user_pos0_m))
        at_greedy.append(noise_margin_db(hg, a.led_mask, a.sic_order, p, robust=True))
    best = np.maximum(_margins(oracle), _margins(at_greedy))
    return {"oracle_point_db": [round(float(x), 3) for x in oracle],
            "greedy_point_db": [round(float(x), 3) for x in at_greedy],
            "best_db": [round(float(x), 3) for x in best]}


def _margins(values: Any) -> np.ndarray:
    """Margins [dB] as floats, a task without any allocation (NaN) as -inf."""
    return np.nan_to_num(np.array(values, float), nan=-math.inf)


def paper_check_two_points(sigma2: float, n_tasks: int, seed: int, log: Any) -> dict[str, Any]:
    """The chosen sigma^2 checked at the better of two hover candidates per task (the oracle's
    and greedy's, :func:`_paper_margins_two_points`): feasible fraction and the headroom, the
    10th percentile of the best margins (how far the noise could rise with 90 % of the tasks
    still robustly feasible)."""
    base = profile("paper")
    out: dict[str, Any] = {"two_point_margins": {}, "two_point_feasible_fraction": {}, "two_point_q10_db": {}}
    for n in N_VALUES:
        t0 = time.perf_counter()
        m = _paper_margins_two_points(_with(base, n, comm={"noise_var_a2": sigma2}), n, n_tasks, seed)
        best = np.sort(_margins(m["best_db"]))
        out["two_point_margins"][n] = m
        out["two_point_feasible_fraction"][n] = float(np.mean(best >= 0))
        out["two_point_q10_db"][n] = float(best[len(best) - math.ceil(0.9 * len(best))])
        log(f"paper N={n} at sigma^2={sigma2:g}, best of oracle's and greedy's hover point: "
            f"{100 * out['two_point_feasible_fraction'][n]:.0f} % feasible, 10th percentile margin "
            f"{out['two_point_q10_db'][n]:.1f} dB ({time.perf_counter() - t0:.0f} s)")
    return out


def paper_noise(n_tasks: int, seed: int, log: Any) -> dict[str, Any]:
    """Robust noise margins of the paper profile at a reference noise; the chosen sigma^2,
    checked by re-solving at it; and a K sweep telling noise- from interference-limited."""
    base = profile("paper")
    ref = 1e-24  # A^2: every task is infeasible here, so the search maximises the margin
    out: dict[str, Any] = {"reference_noise_a2": ref, "per_n": {}, "k_sweep": {}}
    for n in N_VALUES:
        t0 = time.perf_counter()
        margins = _paper_margins(_with(base, n, comm={"noise_var_a2": ref}), n, n_tasks, seed)
        out["per_n"][n] = [round(float(x), 3) for x in margins]
        log(f"paper N={n}: median robust margin {np.nanmedian(margins):.1f} dB at sigma^2={ref:g} "
            f"({time.perf_counter() - t0:.0f} s)")
    def q10_noise(margins: list[float], at: float) -> float:
        """sigma^2 at which >= 90 % of the tasks have a margin >= 3 dB (one significant digit,
        rounded down); 0 when more than 10 % have none (the search found no allocation)."""
        m = np.sort(_margins(margins))
        q = float(m[len(m) - math.ceil(0.9 * len(m))])  # ceil(0.9 n) tasks are >= q
        if not math.isfinite(q):
            return 0.0
        s2 = at * 10 ** (q / 10) / 2.0
        expo = math.floor(math.log10(s2))
        return math.floor(s2 / 10**expo) * 10**expo

    # stage 1: extrapolated from the reference noise. The search there maximises a negative
    # margin and can end at other positions than at a feasible noise, so the guess is only
    # a starting point.
    first = q10_noise(out["per_n"][10], ref)
    out["first_guess_noise_a2"] = first
    if first <= 0:
        raise SystemExit("paper profile: more than 10 % of the tasks have no allocation at sigma_ref^2; "
                         "no noise level makes 90 % feasible")
    # stage 2: re-solved 40 dB below the guess, where the margins are those of feasible
    # allocations; the chosen sigma^2 from their 10th percentile
    low = first / 1e4
    m_low = _paper_margins(_with(base, 10, comm={"noise_var_a2": low}), 10, n_tasks, seed)
    out["margins_n10_at_low_db"] = [round(float(x), 3) for x in m_low]
    out["low_noise_a2"] = low
    sigma2 = q10_noise(m_low, low)
    if sigma2 <= 0:
        raise SystemExit(f"paper profile: more than 10 % of the tasks have no allocation even at "
                         f"sigma^2 = {low:g} A^2 (margins {out['margins_n10_at_low_db']})")
    out["chosen_noise_a2"] = sigma2
    shift = 10 * math.log10(sigma2 / ref)
    out["feasible_fraction_at_chosen"] = {
        n: float(np.mean(_margins(v) >= shift)) for n, v in out["per_n"].items()}
    # the choice checked: solve again at the chosen noise, every N
    out["checked_feasible_fraction"] = {}
    for n in N_VALUES:
        check = _paper_margins(_with(base, n, comm={"noise_var_a2": sigma2}), n, n_tasks, seed)
        out["checked_feasible_fraction"][n] = float(np.mean(_margins(check) >= 0))
        if n == 10:
            out["checked_margins_n10_db"] = [round(float(x), 3) for x in check]
    log(f"paper: first guess sigma^2 {first:g}, chosen {sigma2:g}; re-solved at it, feasible "
        + ", ".join(f"N={n} {v:.2f}" for n, v in out["checked_feasible_fraction"].items()))
    out.update(paper_check_two_points(sigma2, n_tasks, seed, log))
    # noise- or interference-limited: the margin's growth when the noise falls 20 dB
    for k in (4, 10, 20, 30):
        a = _paper_margins(_with(base, 10, comm={"n_users": k, "noise_var_a2": ref}), 10, min(n_tasks, 3), seed)
        b = _paper_margins(_with(base, 10, comm={"n_users": k, "noise_var_a2": ref / 100}), 10,
                           min(n_tasks, 3), seed)
        out["k_sweep"][k] = {"margin_ref_db": [round(float(x), 2) for x in a],
                             "margin_ref_minus_20db": [round(float(x), 2) for x in b],
                             "growth_db": float(np.nanmedian(np.array(b) - np.array(a)))}
        log(f"paper K={k}: robust margin {np.nanmedian(a):.1f} dB, +{out['k_sweep'][k]['growth_db']:.1f} dB "
            "when the noise falls 20 dB")
    return out


def plots(results: list[dict[str, Any]], paper: dict[str, Any] | None, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    labels = {"K": "number of users K", "R_min": "R_min [bit/s/Hz]",
              "hotspot_radius_m": "hotspot radius [m]", "led_tilt_deg": "LED tilt [deg]"}
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for ax, (sweep, label) in zip(axes, labels.items(), strict=True):
        for n in N_VALUES:
            rows = sorted((r for r in results if r["sweep"] == sweep and r["n_leds"] == n),
                          key=lambda r: r["value"])
            if rows:
                ax.plot([r["value"] for r in rows], [100 * r["feasible_fraction"] for r in rows],
                        "o-", color=COLORS[n], label=f"N = {n}")
        ax.set_xlabel(label)
        ax.set_ylabel("P1 robustly feasible [% of tasks]")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("Feasibility of P1 at the oracle's best hover position (physical profile)")
    fig.tight_layout()
    f = out_dir / "feasibility_sweeps.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f.name)

    fig, ax = plt.subplots(figsize=(6, 4))
    for n in N_VALUES:
        base = [r for r in results if r["sweep"] == "base" and r["n_leds"] == n]
        if base:
            m = np.sort([x if x is not None else -60 for x in base[0]["margins_db"]])
            ax.step(m, np.arange(1, len(m) + 1) / len(m), where="post", color=COLORS[n], label=f"N = {n}")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("robust noise margin at the best position [dB] (>= 0: feasible)")
    ax.set_ylabel("fraction of tasks")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Physical profile defaults")
    fig.tight_layout()
    f = out_dir / "feasibility_margin_cdf.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f.name)

    if paper:
        fig, ax = plt.subplots(figsize=(6, 4))
        shift = 10 * math.log10(paper["chosen_noise_a2"] / paper["reference_noise_a2"])
        for n, v in paper["per_n"].items():
            m = np.sort(np.nan_to_num(np.array(v, float), nan=-200.0) - shift)
            ax.step(m, np.arange(1, len(m) + 1) / len(m), where="post", color=COLORS[int(n)], label=f"N = {n}")
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel(f"noise margin at sigma^2 = {paper['chosen_noise_a2']:.0e} A^2 [dB]")
        ax.set_ylabel("fraction of tasks")
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title("Paper profile (K = 30, R_min = 2)")
        fig.tight_layout()
        f = out_dir / "feasibility_paper_noise.png"
        fig.savefig(f, dpi=110)
        plt.close(fig)
        files.append(f.name)
    return files


def markdown(results: list[dict[str, Any]], paper: dict[str, Any] | None, meta: dict[str, Any],
             files: list[str]) -> str:
    lines = ["# Feasibility study of P1", "",
             f"Command: `{meta['command']}`  ", f"Date: {meta['date']}, {meta['machine']}, "
             f"run time {meta['run_s']:.0f} s, {meta['n_tasks']} seeded tasks per configuration "
             f"(seed {meta['seed']}; the same tasks for every N).", "",
             "Feasible = at the oracle's best hover position, LED set and SIC order, the *robust* "
             "noise margin is >= 0: every user gets R_min within C2 and C3 (C8, C9 by "
             "construction) for every true channel within the CSI error bound (E4), which is "
             "what an allocator deciding on the estimate can guarantee. Margin = robust noise "
             "margin there (dB); the perfect-CSI figures are given for reference.", ""]
    base = profile("physical")
    lines += [f"Base (physical defaults): K = {base.comm.n_users}, R_min = {base.comm.r_min_bit_s_hz}, "
              f"hotspot radius {base.task.hotspot_radius_m} m, tilt {base.optics.led_tilt_deg} deg, "
              f"altitude {base.flight.box_min_m[2] + base.flight.box_margin_m:g}-"
              f"{base.flight.box_max_m[2] - base.flight.box_margin_m:g} m, P_max {base.comm.p_max_w} W, "
              f"eta {base.led.dimming_eta}.", ""]
    for sweep in ("base", "K", "R_min", "hotspot_radius_m", "led_tilt_deg", "sic_rule"):
        rows = [r for r in results if r["sweep"] == sweep]
        if not rows:
            continue
        title = {"base": "Defaults", "sic_rule": "SIC rule: model's ascending-effective-gain order enforced"}.get(sweep, f"Sweep over {sweep}")
        lines += [f"## {title}", "", "| value | N | feasible (robust) | feasible (perfect CSI) | "
                  "median P_tx [W] | median robust margin [dB] | median perfect-CSI margin [dB] | "
                  "median altitude [m] |", "|---|---|---|---|---|---|---|---|"]
        for r in sorted(rows, key=lambda r: (r["value"], r["n_leds"])):
            pt = f"{r['median_p_tx_w']:.2f}" if r["median_p_tx_w"] is not None else "-"
            mg = f"{r['median_margin_db']:.1f}" if r["median_margin_db"] is not None else "-"
            val = "-" if r["sweep"] in ("base", "sic_rule") else f"{r['value']:g}"
            mp = r.get("median_margin_perfect_csi_db")
            mp_s = f"{mp:.1f}" if mp is not None else "-"
            fp = r.get("feasible_fraction_perfect_csi")
            fp_s = f"{100 * fp:.0f} %" if fp is not None else "-"
            lines.append(f"| {val} | {r['n_leds']} | {100 * r['feasible_fraction']:.0f} % | {fp_s} | "
                         f"{pt} | {mg} | {mp_s} | {r['median_altitude_m']:.1f} |")
        lines.append("")
    if paper:
        lines += ["## Paper profile noise", "",
                  f"Robust noise margins at sigma_ref^2 = {paper['reference_noise_a2']:g} A^2 "
                  f"(K = 30, R_min = 2, mA currents, P_max 20 W). Chosen sigma^2 = "
                  f"{paper['chosen_noise_a2']:g} A^2 in two stages: extrapolating the 10th percentile at "
                  f"N = 10 (minus 3 dB) from sigma_ref^2 gives {paper.get('first_guess_noise_a2', float('nan')):g} A^2, "
                  "but the search at sigma_ref^2 maximises a negative margin and can end elsewhere than a "
                  "feasible allocation would, so the margins are solved again 40 dB lower "
                  f"({paper.get('low_noise_a2', float('nan')):g} A^2) and sigma^2 is their 10th percentile "
                  "minus 3 dB, rounded down. Re-solved at the chosen sigma^2, P1 is robustly feasible on "
                  + ", ".join(f"{100 * v:.0f} % (N = {n})" for n, v in paper.get("checked_feasible_fraction", {}).items())
                  + " of the tasks.", "",
                  "| N | median robust margin at sigma_ref [dB] | feasible at chosen sigma^2 (extrapolated from sigma_ref) |",
                  "|---|---|---|"]
        for n, v in paper["per_n"].items():
            lines.append(f"| {n} | {np.nanmedian(np.array(v, float)):.1f} | "
                         f"{100 * paper['feasible_fraction_at_chosen'][n]:.0f} % |")
        if paper.get("k_sweep"):
            lines += ["", "Noise- or interference-limited (N = 10, R_min = 2): growth of the robust margin "
                      "when the noise falls by 20 dB (20 dB: noise-limited; less: the CSI error's "
                      "uncancellable interference binds).", "",
                      "| K | median robust margin at sigma_ref [dB] | growth [dB] |", "|---|---|---|"]
            for k, v in paper["k_sweep"].items():
                lines.append(f"| {k} | {np.nanmedian(np.array(v['margin_ref_db'], float)):.1f} | "
                             f"{v['growth_db']:.1f} |")
        if paper.get("two_point_margins"):
            cmd = meta.get("paper_check_command")
            lines += ["", (f"Command: `{cmd}`, {meta.get('paper_check_date')}, "
                           f"{len(next(iter(paper['two_point_margins'].values()))['best_db'])} tasks "
                           f"(seed {meta['seed']}). ") if cmd else "",
                      f"Checked at the better of two hover candidates per task, at the chosen sigma^2 = "
                      f"{paper['chosen_noise_a2']:g} A^2: the oracle's search (it minimises the nominal transmit "
                      "power and can end low, where the robust margin is poor) and greedy's hover point "
                      "(above the centroid, every user inside 90 % of the field of view) with greedy's LED set "
                      "and SIC order, the precoder solved by the SOCP. Headroom = the 10th percentile of the "
                      "best margins: how far the noise could rise with 90 % of the tasks still robustly "
                      "feasible.", "",
                      "| N | median margin, oracle's point [dB] | median margin, greedy's point [dB] | "
                      "feasible (best point) | headroom [dB] |", "|---|---|---|---|---|"]
            for n, m in paper["two_point_margins"].items():
                lines.append(f"| {n} | {_median(_margins(m['oracle_point_db'])) or float('nan'):.1f} | "
                             f"{_median(_margins(m['greedy_point_db'])) or float('nan'):.1f} | "
                             f"{100 * paper['two_point_feasible_fraction'][n]:.0f} % | "
                             f"{paper['two_point_q10_db'][n]:.1f} |")
        lines.append("")
    lines += [f"![{f}]({f})" for f in files]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=20, help="tasks per configuration")
    ap.add_argument("--paper-tasks", type=int, default=10, help="tasks for the paper profile")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    ap.add_argument("--quick", action="store_true", help="3 tasks per configuration (smoke test)")
    ap.add_argument("--skip-paper", action="store_true")
    ap.add_argument("--paper-check", action="store_true",
                    help="only the two-hover-point check of the paper profile's noise, added to <out>/feasibility.json")
    ap.add_argument("--replot", action="store_true",
                    help="only redraw the plots and tables from <out>/feasibility.json")
    args = ap.parse_args(argv)
    if args.replot:
        data = json.loads((args.out / "feasibility.json").read_text())
        files = plots(data["physical"], data["paper"], args.out)
        (args.out / "feasibility.md").write_text(markdown(data["physical"], data["paper"], data["meta"], files))
        print(f"redrew {args.out / 'feasibility.md'} and {', '.join(files)}")
        return 0
    if args.paper_check:
        path = args.out / "feasibility.json"
        data = json.loads(path.read_text())
        t0 = time.perf_counter()
        data["paper"].update(paper_check_two_points(profile("paper").comm.noise_var_a2, args.paper_tasks, args.seed,
                                                    lambda msg: print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", flush=True)))
        data["meta"]["paper_check_command"] = "python benchmarks/feasibility.py " + " ".join(
            argv if argv is not None else sys.argv[1:])
        data["meta"]["paper_check_date"] = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        path.write_text(json.dumps(data, indent=1))
        files = plots(data["physical"], data["paper"], args.out)
        (args.out / "feasibility.md").write_text(markdown(data["physical"], data["paper"], data["meta"], files))
        print(f"wrote {args.out / 'feasibility.md'}")
        return 0
    if args.tasks < 1 or args.paper_tasks < 1:
        ap.error("--tasks and --paper-tasks must be >= 1")
    n_tasks = 3 if args.quick else args.tasks
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    def log(msg: str) -> None:
        print(f"[{time.perf_counter() - t_start:6.0f} s] {msg}", flush=True)

    base = profile("physical")
    configs = [Config("base", 0.0, n, _with(base, n)) for n in N_VALUES] + physical_configs(base)
    results = []
    for i, cfg in enumerate(configs, 1):
        r = run_config(cfg, n_tasks, args.seed)
        results.append(r)
        n_a, _ = hybrid_dimming(cfg.params.led.dimming_eta, cfg.n_leds, cfg.params.led)
        log(f"{i}/{len(configs)} {cfg.sweep}={cfg.value:g} N={cfg.n_leds} (N_a={n_a}): "
            f"{100 * r['feasible_fraction']:.0f} % feasible, median margin {r['median_margin_db']}")
    paper = None if args.skip_paper else paper_noise(3 if args.quick else args.paper_tasks, args.seed, log)
    if paper:
        log(f"paper profile: chosen noise {paper['chosen_noise_a2']:g} A^2, feasible "
            f"{paper['feasible_fraction_at_chosen']}")
    meta = {"command": "python benchmarks/feasibility.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": f"{platform.machine()}",
            "seed": args.seed, "n_tasks": n_tasks, "run_s": time.perf_counter() - t_start}
    files = plots(results, paper, args.out)
    (args.out / "feasibility.json").write_text(json.dumps(
        {"meta": meta, "physical": results, "paper": paper}, indent=1))
    (args.out / "feasibility.md").write_text(markdown(results, paper, meta, files))
    log(f"wrote {args.out / 'feasibility.md'} and {', '.join(files)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
