"""Cold starts side by side: the planner's cold start against the former one (docs/planner.md).

Every instance is planned cold (a fresh planner, no previous solution) twice in the same run:
once from the planner's cold start (``planner.nlp_data.initial_guess``: the flight that
``surely_reachable`` builds, brake then the fastest straight flight home) and once from the
former guess (the straight line home at constant speed, at most 0.9 V_max, v(0) = vel),
which replaces ``initial_guess`` in ``planner.planner`` for that call only. Instances: the
two on which the planner once failed (``FOUND_FREE``, ``FOUND_STOP`` of
tests/planner/test_properties.py), then ``--n`` random ones drawn (seeded) like the
property tests' calls: start and home in the box (home the configured one half of the
time), a speed up to V_max whose braking stops inside the box, 1-40 slots left, H = 25, a
wish of one of five kinds, ``stop_at_home`` True or False.

    python benchmarks/cold_start.py                # 400 random instances, updates docs/planner.md
    python benchmarks/cold_start.py --n 40 --quick # prints only
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import sys
from pathlib import Path
from unittest import mock

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner import Planner, PlannerConfig, PlannerError  # noqa: E402
from planner.nlp_data import initial_guess  # noqa: E402
from planner.problem import Problem  # noqa: E402
from planner.reach import surely_reachable  # noqa: E402
from vlc.params import profile  # noqa: E402

MARK_START = "<!-- cold_start:start -->"
MARK_END = "<!-- cold_start:end -->"
H = 25
KINDS = ["vel", "pos", "both", "none", "vel_rows"]


def straight_line_guess(cfg: PlannerConfig, q0: np.ndarray, v0: np.ndarray, home: np.ndarray,
                        slots: int, prob: Problem) -> np.ndarray:
    """The former cold start: the straight line to home at constant speed (at most 0.9 V_max),
    v(0) = v0 (so C4 and C6 are broken in slot 0)."""
    lay, Hp = prob.lay, prob.H
    M = min(slots, Hp)
    x = np.zeros(lay.nx)
    frac = np.minimum(np.arange(Hp + 1) / M, 1.0)[:, None]
    x[lay.q_idx()] = q0[None, :] + frac * (home - q0)[None, :]
    vel = (home - q0) / (M * cfg.slot_s)
    sp = float(np.linalg.norm(vel))
    if sp > 0.9 * cfg.v_max_m_s:
        vel *= 0.9 * cfg.v_max_m_s / sp
    v = np.zeros((Hp + 1, 3))
    v[1:M] = vel
    v[0] = v0
    a = np.zeros((Hp + 1, 3))
    a[:M] = np.diff(v[: M + 1], axis=0) / cfg.slot_s
    x[lay.v_idx()] = v
    ai, dai = lay.a_idx(), lay.da_idx()
    if ai is not None and dai is not None:
        x[ai] = a
        x[dai] = np.diff(a, axis=0)
    return x


def draw(rng: np.random.Generator, cfg: PlannerConfig) -> tuple:
    """One call like tests/planner/test_properties.py's ``problems`` (rejection sampling)."""
    lo = np.asarray(cfg.box_min_m) + cfg.box_margin_m
    hi = np.asarray(cfg.box_max_m) - cfg.box_margin_m
    while True:
        q0 = rng.uniform(lo, hi)
        home = rng.uniform(lo, hi) if rng.random() < 0.5 else np.asarray(cfg.home_m, float)
        d = rng.uniform(-1, 1, 3)
        speed = rng.random() * cfg.v_max_m_s
        v0 = d / np.linalg.norm(d) * speed if np.linalg.norm(d) > 1e-3 else np.zeros(3)
        m0 = math.ceil(speed / (cfg.a_max_m_s2 * cfg.slot_s)) if speed > 0 else 0
        stop = q0 + 0.5 * m0 * cfg.slot_s * v0
        if np.all(stop >= lo) and np.all(stop <= hi):
            break
    slots = int(rng.integers(1, 41))
    kind = KINDS[int(rng.integers(len(KINDS)))]
    wv = wq = None
    if kind in ("vel", "both"):
        wv = rng.uniform(-20, 20, 3)
    if kind == "vel_rows":
        wv = rng.uniform(-12, 12, (int(rng.integers(1, 6)), 3))
    if kind in ("pos", "both"):
        wq = rng.uniform(-150, 150, 3)
    return q0, v0, home, slots, wv, wq


def solve(pl: Planner, call: tuple, guess) -> dict:
    """One cold plan from ``guess``; iterations of its solves, CPU, outcome."""
    q0, v0, home, slots, wv, wq = call
    with mock.patch("planner.planner.initial_guess", guess):
        try:
            tr = pl.plan(q0, v0, home, slots, wish_vel_m_s=wv, wish_pos_m=wq, warm_start=False)
        except PlannerError as err:
            return {"ok": False, "status": err.status, "iters": int(err.stats.get("iter_count", 0)),
                    "cpu": float(err.stats.get("cpu_ms", 0.0)), "solved": True}
    return {"ok": True, "status": tr.status, "iters": tr.iterations, "cpu": tr.cpu_ms,
            "solved": tr.solver != "closed_form", "fastest": tr.fastest_return}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=400, help="random instances")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--quick", action="store_true", help="print only")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "planner.md")
    args = ap.parse_args(argv)
    from tests.planner.test_properties import FOUND_FREE, FOUND_STOP

    base = profile("physical")
    cfgs = {s: PlannerConfig.from_params(base, horizon_slots=H, stop_at_home=s) for s in (True, False)}
    planners = {s: Planner(c) for s, c in cfgs.items()}
    rng = np.random.default_rng(args.seed)
    cases = [("FOUND_FREE", False, FOUND_FREE[:6]), ("FOUND_STOP", True, FOUND_STOP[:6])]
    for i in range(args.n):
        stop = bool(rng.random() < 0.5)
        cases.append((f"random {i}", stop, draw(rng, cfgs[stop])))
    guesses = {"new": initial_guess, "old": straight_line_guess}
    res: dict[str, list[dict]] = {k: [] for k in guesses}
    sure = []
    for name, stop, call in cases:
        q0, v0, home, slots = call[:4]
        sure.append(slots <= H and surely_reachable(q0, v0, home, slots, cfgs[stop]))
        for k, g in guesses.items():
            res[k].append(solve(planners[stop], call, g))
        if name.startswith("FOUND"):
            print(name, {k: (r[-1]["status"], r[-1]["iters"]) for k, r in res.items()}, flush=True)
    lines = ["| cold start | instances solved by IPOPT | failures (PlannerError) | of them surely reachable | iterations median | p90 | p99 | max | CPU ms median | p99 | fastest returns |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    label = {"new": "`return_flight` (now)", "old": "straight line (former)"}
    rand = slice(2, None)
    for k, rs in res.items():
        rr = [r for r in rs[rand] if r["solved"]]
        it = np.array([r["iters"] for r in rr], float)
        cpu = np.array([r["cpu"] for r in rr], float)
        fails = [i for i, r in enumerate(rs[rand]) if not r["ok"]]
        nsure = sum(sure[2:][i] for i in fails)
        nfast = sum(1 for r in rr if r["ok"] and r.get("fastest"))
        lines.append(f"| {label[k]} | {len(rr)} | {len(fails)} | {nsure} | {np.median(it):.0f} | "
                     f"{np.percentile(it, 90):.0f} | {np.percentile(it, 99):.0f} | {it.max():.0f} | "
                     f"{np.median(cpu):.1f} | {np.percentile(cpu, 99):.1f} | {nfast} |")
    both = [(a["iters"], b["iters"]) for a, b in zip(res["new"][rand], res["old"][rand], strict=True)
            if a["solved"] and b["solved"] and a["ok"] and b["ok"]]
    fewer = sum(1 for a, b in both if a < b)
    more = sum(1 for a, b in both if a > b)
    found = "; ".join(
        f"{name}: now {res['new'][i]['status']} in {res['new'][i]['iters']} iterations, "
        f"former {res['old'][i]['status']} in {res['old'][i]['iters']}"
        for i, (name, _s, _c) in enumerate(cases[:2]))
    cmd = "python benchmarks/cold_start.py " + " ".join(argv if argv is not None else sys.argv[1:])
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    block = "\n".join([
        MARK_START,
        f"Command: `{cmd.strip()}`; {now}; {os.cpu_count()}-core {platform.machine()} Linux. "
        f"{args.n} random instances (seed {args.seed}, about half with `stop_at_home=False`), "
        "each planned cold from both starts in the same run; iterations: the last IPOPT solve of "
        "the `plan` call (the fastest-return solve after a failed one), CPU: summed over its "
        "solves; closed-form last slots are not counted.",
        "",
        *lines,
        "",
        f"Instances both solved: {len(both)}; fewer iterations from the new start on {fewer}, "
        f"more on {more}. {found}.",
        MARK_END,
    ])
    print(block)
    if not args.quick and args.out.exists():
        text = args.out.read_text()
        if MARK_START in text and MARK_END in text:
            head, rest = text.split(MARK_START, 1)
            _, tail = rest.split(MARK_END, 1)
            args.out.write_text(head + block + tail)
            print(f"updated {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
