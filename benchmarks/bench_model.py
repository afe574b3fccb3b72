"""Speed of the system model and of the one-slot oracle; writes docs/bench-model.md.

evaluate_slot with N = 20 LEDs and K = 30 users (float32, batch B = 1024):
  - a per-slot numpy loop (one call per slot; with and without argument checks),
  - batched eager torch (validate=False),
  - the same under torch.compile,
each with 1 and 2 torch threads, and with the opt-in allocator tuning
(vlc._backend.tune_allocator_for_batches). The oracle: one SOCP per slot with each
backend (paper profile, K = 30, N = 20, feasible instance), and the LED and hover searches
of the physical defaults.

Usage: python benchmarks/bench_model.py [--repeats 30] [--out docs/bench-model.md]
Figures are medians over interleaved repeats; wall times vary from run to run, compare side by side.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from vlc._backend import tune_allocator_for_batches  # noqa: E402
from vlc.alloc.oracle import (  # noqa: E402
    default_order,
    initial_led_set,
    search_hover,
    solve_position,
    solve_slot,
)
from vlc.channel import estimate, led_directions, los_gain  # noqa: E402
from vlc.dimming import hybrid_dimming  # noqa: E402
from vlc.env import sample_task  # noqa: E402
from vlc.params import profile  # noqa: E402
from vlc.system import evaluate_slot  # noqa: E402

B, K, N = 1024, 30, 20


def median_time(fn: Any, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def make_batch(seed: int = 0) -> tuple[Any, ...]:
    p = profile("physical").with_(comm={"n_users": K}, led={"n_leds": N})
    rng = np.random.default_rng(seed)
    dirs = led_directions(N, p.optics.led_tilt_deg)
    uav = rng.uniform([-10, -10, 10], [10, 10, 30], size=(B, 3))
    users = np.concatenate([rng.uniform(-15, 15, size=(B, K, 2)), np.zeros((B, K, 1))], -1)
    h = los_gain(uav, users, dirs, p.optics)
    hh = estimate(h, rng, p.optics)
    n_a, i_dc = hybrid_dimming(p.led.dimming_eta, N, p.led)
    mask = np.zeros((B, N))
    idx = np.argsort(rng.uniform(size=(B, N)), axis=1)[:, :n_a]
    np.put_along_axis(mask, idx, 1.0, axis=1)
    w = rng.uniform(-1, 1, size=(B, N, K)) * (0.5 / K)
    vel = rng.uniform(-8, 8, size=(B, 3))
    return p, h, hh, w, mask, i_dc, uav, vel


def bench_evaluate(repeats: int) -> list[tuple[str, float, float]]:
    p, h, hh, w, mask, i_dc, pos, vel = make_batch()
    rows: list[tuple[str, float, float]] = []
    n_loop = 256  # slots per timing of the numpy loop

    def loop(validate: bool) -> None:
        for b in range(n_loop):
            evaluate_slot(h[b], hh[b], w[b], mask[b], i_dc, p, pos_m=pos[b], vel_m_s=vel[b],
                          prev_vel_m_s=vel[b], validate=validate)

    t = [torch.tensor(a, dtype=torch.float32) for a in (h, hh, w, mask, pos, vel)]

    def eager() -> Any:
        return evaluate_slot(t[0], t[1], t[2], t[3], i_dc, p, pos_m=t[4], vel_m_s=t[5],
                             prev_vel_m_s=t[5], validate=False)

    def core(h_, hh_, w_, m_, pos_, vel_):
        m = evaluate_slot(h_, hh_, w_, m_, i_dc, p, pos_m=pos_, vel_m_s=vel_, prev_vel_m_s=vel_,
                          validate=False)
        return m.rates_bit_s_hz, m.p_tot_w, m.ee_bit_j_hz, m.violation, m.feasible

    compiled = torch.compile(core, dynamic=False)
    torch.set_num_threads(1)
    print("  compiling ...", flush=True)
    compiled(*t)  # compile once (about a minute)
    # (name, slots per call, threads, fn). The variants are interleaved round by round, so a
    # change of the machine's load hits all of them alike; medians over the rounds.
    variants = [
        ("numpy per-slot loop, validate=True", n_loop, 1, lambda: loop(True)),
        ("numpy per-slot loop, validate=False", n_loop, 1, lambda: loop(False)),
        (f"torch eager f32, B={B}, 1 thread", B, 1, eager),
        (f"torch.compile f32, B={B}, 1 thread", B, 1, lambda: compiled(*t)),
        (f"torch eager f32, B={B}, 2 threads", B, 2, eager),
        (f"torch.compile f32, B={B}, 2 threads", B, 2, lambda: compiled(*t)),
    ]
    for tuned in (False, True):
        if tuned:
            tune_allocator_for_batches()
        tag = "allocator tuned" if tuned else "default allocator"
        times: dict[str, list[float]] = {v[0]: [] for v in variants}
        cpu: dict[str, list[float]] = {v[0]: [] for v in variants}
        for rnd in range(repeats + 2):
            for name, _, threads, fn in variants:
                if name.startswith("numpy") and rnd % 4:
                    continue  # the slow loop every fourth round only
                torch.set_num_threads(threads)
                t0, c0 = time.perf_counter(), time.process_time()
                fn()
                if rnd >= 2:  # two warm-up rounds
                    times[name].append(time.perf_counter() - t0)
                    cpu[name].append(time.process_time() - c0)
        for name, n_slots, _, _ in variants:
            if times[name]:
                rows.append((f"{name}, {tag}", n_slots / statistics.median(times[name]),
                             n_slots / statistics.median(cpu[name])))
    torch.set_num_threads(1)
    # numpy == torch check on this batch (so the speed is of the right numbers)
    m_np = evaluate_slot(h, hh, w, mask, i_dc, p, pos_m=pos, vel_m_s=vel, prev_vel_m_s=vel)
    m_t = eager()
    err = float(np.max(np.abs(m_t.rates_bit_s_hz.double().numpy() - m_np.rates_bit_s_hz)))
    rows.append((f"check: max |rate torch f32 - numpy f64| = {err:.2e} bit/s/Hz", float("nan"), float("nan")))
    return rows


def bench_oracle(repeats: int) -> list[tuple[str, float, str]]:
    out: list[tuple[str, float, str]] = []
    pp = profile("paper").with_(led={"n_leds": N})
    rng = np.random.default_rng(1)
    # a feasible paper-profile instance: hover search on one task, then re-solve there
    task = sample_task(rng, pp)
    hv = search_hover(task.user_pos0_m, pp, grid_xy=3, grid_z=3, refine_iters=6)
    h = los_gain(hv.position_m, task.user_pos0_m, led_directions(N, pp.optics.led_tilt_deg), pp.optics)
    mask, order = hv.result.led_mask, hv.result.order
    note = "feasible" if hv.feasible else "infeasible (margin solve included)"
    print(f"  oracle instance ready ({note})", flush=True)
    for be, reps in (("clarabel", repeats), ("cvxpy", max(3, repeats // 3)), ("casadi", 1)):
        print(f"  timing solve_slot backend {be} (paper) ...", flush=True)
        if be == "casadi":  # one call only: SuperSCS runs into its iteration limit here
            t_start = time.perf_counter()
            r = solve_slot(h, mask, order, pp, backend=be)
            t = time.perf_counter() - t_start
        else:
            solve_slot(h, mask, order, pp, backend=be)  # build / compile once
            t = median_time(lambda be=be: solve_slot(h, mask, order, pp, backend=be), reps, warmup=1)
            r = solve_slot(h, mask, order, pp, backend=be)
        out.append((f"solve_slot {be}, paper K=30 N=20 N_a=10 ({note})", t * 1e3,
                    r.status[:60] + (f", P_led {r.p_led_w * 1e3:.3f} mW" if r.feasible else "")))
    ph = profile("physical")
    task = sample_task(np.random.default_rng(2), ph)
    pos = np.array([*task.hotspot_center_m[:2], 10.0])
    h = los_gain(pos, task.user_pos0_m, led_directions(ph.led.n_leds, ph.optics.led_tilt_deg), ph.optics)
    n_a, _ = hybrid_dimming(ph.led.dimming_eta, ph.led.n_leds, ph.led)
    m0 = initial_led_set(h, n_a)
    for be, reps in (("clarabel", repeats), ("cvxpy", repeats), ("casadi", max(3, repeats // 3))):
        print(f"  timing solve_slot backend {be} (physical) ...", flush=True)
        solve_slot(h, m0, default_order(h, m0), ph, backend=be)
        t = median_time(lambda be=be: solve_slot(h, m0, default_order(h, m0), ph, backend=be), reps)
        r = solve_slot(h, m0, default_order(h, m0), ph, backend=be)
        out.append((f"solve_slot {be}, physical K={ph.comm.n_users} N={ph.led.n_leds} N_a={n_a}", t * 1e3,
                    f"{r.status}, P_led {r.p_led_w:.4f} W"))
    t = median_time(lambda: solve_slot(h, m0, default_order(h, m0), ph, robust=True), repeats)
    r = solve_slot(h, m0, default_order(h, m0), ph, robust=True)
    out.append((f"solve_slot clarabel robust, physical K={ph.comm.n_users} N={ph.led.n_leds}", t * 1e3,
                f"{r.status}, P_led {r.p_led_w:.4f} W"))
    t = median_time(lambda: solve_position(h, ph), max(3, repeats // 3))
    r = solve_position(h, ph)
    out.append((f"solve_position (LED swaps + 2 orders), physical K={ph.comm.n_users} N={ph.led.n_leds}",
                t * 1e3, f"{r.n_solves} SOCPs, {r.status}"))
    t = median_time(lambda: search_hover(task.user_pos0_m, ph), 3, warmup=1)
    hv = search_hover(task.user_pos0_m, ph)
    out.append((f"search_hover, physical K={ph.comm.n_users} N={ph.led.n_leds}", t * 1e3,
                f"{hv.n_positions} positions, {hv.n_solves} SOCPs, {hv.result.status}"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench-model.md")
    ap.add_argument("--skip-oracle", action="store_true")
    args = ap.parse_args(argv)
    if args.repeats < 3:
        ap.error("--repeats must be >= 3")
    t0 = time.perf_counter()
    print("evaluate_slot ...", flush=True)
    ev = bench_evaluate(args.repeats)
    for name, v, vc in ev:
        print(f"  {name}: {v:,.0f} slots/s ({vc:,.0f} per CPU second)", flush=True)
    orc = [] if args.skip_oracle else bench_oracle(args.repeats)
    for name, v, note in orc:
        print(f"  {name}: {v:.1f} ms {note}", flush=True)
    bases = {n.rsplit(", ", 1)[-1]: v for n, v, _ in ev if n.startswith("numpy per-slot loop, validate=False")}
    lines = ["# Benchmark: system model and oracle", "",
             f"Command: `python benchmarks/bench_model.py {' '.join(argv if argv is not None else sys.argv[1:])}`  ",
             f"Date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; machine: {platform.machine()}, "
             f"{os.cpu_count()} cores, "
             f"torch {torch.__version__}, numpy {np.__version__}; run time {time.perf_counter() - t0:.0f} s.  ",
             f"Medians over {args.repeats} rounds; within a round every variant runs once "
             "(interleaved), so a slower stretch of the run hits all alike. Absolute numbers "
             "vary from run to run; the ratios in one run are what to compare.", "",
             f"## evaluate_slot, N = {N}, K = {K}", "",
             "| variant | slots/s (wall) | vs. numpy loop (same allocator) | slots per CPU second |",
             "|---|---|---|---|"]
    for name, v, vc in ev:
        if np.isnan(v):
            lines.append(f"| {name} | - | - | - |")
        else:
            base = bases.get(name.rsplit(", ", 1)[-1], float("nan"))
            lines.append(f"| {name} | {v:,.0f} | {v / base:.1f}x | {vc:,.0f} |")
    rate = {n: v for n, v, _ in ev}
    lines += ["", "torch.compile against eager, same run (wall-time medians):", "",
              "| threads | allocator | eager slots/s | compiled slots/s | compiled / eager |", "|---|---|---|---|---|"]
    for tag in ("default allocator", "allocator tuned"):
        for th in ("1 thread", "2 threads"):
            e, c = rate.get(f"torch eager f32, B={B}, {th}, {tag}"), rate.get(f"torch.compile f32, B={B}, {th}, {tag}")
            if e and c:
                lines.append(f"| {th} | {tag} | {e:,.0f} | {c:,.0f} | {c / e:.2f}x |")
    lines += ["", "Slots per CPU second (process time, all threads) is what a 1-thread variant "
              "would reach with a core of its own; for 2 threads it counts both threads' time. "
              "When a second core is not free, the two-thread variants lose most of their time "
              "waiting for it (the synchronisation between the two threads then dominates): "
              "train with one thread unless a core is free for each.", "",
              "Anchors from the issue (quick prototype, same machine): numpy loop ~26 000, "
              "eager torch ~170 000, torch.compile ~350 000 slots/s (f32, B = 1024, 2 threads); "
              "goal >= 400 000 slots/s.", ""]
    if orc:
        lines += ["## Oracle", "", "| what | median time per call [ms] | note |", "|---|---|---|"]
        lines += [f"| {n} | {v:.1f} | {note} |" for n, v, note in orc]
        lines += ["", "Anchors from the issue: cvxpy + Clarabel ~120 ms, CasADi + SuperSCS ~600 ms per "
                  "slot; goal < 100 ms per slot.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
