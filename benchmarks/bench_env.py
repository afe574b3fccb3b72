"""Batched environment throughput: slot-steps per second of ``BatchedUavVlcEnv.step``.

    python benchmarks/bench_env.py [--leds 20 --users 30 --batches 256 1024 4096 --repeats 5]

One slot-step = one mission advanced by one slot (CSI, decoding, projection, evaluate_slot,
reward, next observation). Random actions; one torch thread. Writes docs/bench_env.md.
Goal (issue 5): >= 200 000 slot-steps/s at N = 20, K = 30.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from vlc._backend import tune_allocator_for_batches
from vlc.env import BatchedUavVlcEnv
from vlc.params import profile


def bench(params, batch: int, mode: str, repeats: int, slots: int) -> tuple[float, dict[str, float]]:
    env = BatchedUavVlcEnv(params, batch, action_mode=mode, seed=0)
    g = torch.Generator().manual_seed(0)
    acts = [torch.rand(batch, env.act_dim, generator=g) * 2 - 1 for _ in range(slots)]
    env.reset()
    env.step(acts[0])  # warm-up
    rates = []
    for _ in range(repeats):
        env.reset()
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        rates.append(batch * slots / (time.perf_counter() - t0))
    return statistics.median(rates), {"min": min(rates), "max": max(rates)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="physical")
    ap.add_argument("--leds", type=int, default=20)
    ap.add_argument("--users", type=int, default=30)
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096])
    ap.add_argument("--modes", nargs="+", default=["full", "structured", "common-beam"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--slots", type=int, default=20, help="slots per timed run (<= L)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("docs/bench_env.md"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    tuned = tune_allocator_for_batches()
    params = profile(args.profile).with_(led={"n_leds": args.leds}, comm={"n_users": args.users})
    rows = []
    for mode in args.modes:
        for b in args.batches:
            med, ext = bench(params, b, mode, args.repeats, min(args.slots, params.flight.n_slots))
            rows.append((mode, b, med, ext))
            print(f"{mode:10s} B={b:5d}: {med:10.0f} slot-steps/s (min {ext['min']:.0f}, max {ext['max']:.0f})")
    lines = [
        "# Batched environment throughput", "",
        f"Command: `python benchmarks/bench_env.py --profile {args.profile} --leds {args.leds} "
        f"--users {args.users} --batches {' '.join(map(str, args.batches))} --repeats {args.repeats}`", "",
        f"Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC. Machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, torch {torch.__version__}, "
        f"{args.threads} thread(s), glibc malloc tuning {'on' if tuned else 'off'}.", "",
        f"N = {args.leds} LEDs, K = {args.users} users, random actions, median of {args.repeats} runs "
        f"of {args.slots} slots. Goal: >= 200 000 slot-steps/s at N = 20, K = 30.", "",
        "| action mode | batch | slot-steps/s (median) | min | max |", "|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {m} | {b} | {med:,.0f} | {e['min']:,.0f} | {e['max']:,.0f} |" for m, b, med, e in rows]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
