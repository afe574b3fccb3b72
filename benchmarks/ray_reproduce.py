"""A whole reproduction on a real two-node Ray cluster, a node killed mid-run, compared metric
for metric with the local pool's results.json.

    python benchmarks/ray_reproduce.py --local runs/full/results.json [--preset full]
        [--out runs/full-ray] [--worker-nodes 2] [--kill-after 100] [--doc docs/cluster_full.md]

Starts a head and ``--worker-nodes`` worker nodes, one CPU each, on loopback (``ray.cluster_utils.Cluster``,
Ray's own way to run several nodes on one machine), runs ``uav-vlc reproduce --preset P --out
OUT --ray ADDRESS``, kills one worker node with no grace once ``--kill-after`` runs are in
OUT's cache (0: never), lets the head finish, then compares OUT/results.json with ``--local``
(:func:`vlc.experiments.report.metric_differences`: everything but what measures the run).
Needs the ray extra (``pip install 'uav-vlc[ray]'``). Writes the figures between the
``bench:start``/``bench:end`` markers of ``--doc``; exit 1 when the reproduction fails or a
metric differs.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # else Ray swaps 127.0.0.1 for the machine's address

from vlc.experiments.report import metric_differences, metrics_of, value_count

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--local", type=Path, required=True, help="the local pool's results.json of the same preset")
    ap.add_argument("--preset", default="full")
    ap.add_argument("--out", type=Path, default=Path("runs/full-ray"))
    ap.add_argument("--worker-nodes", type=int, default=2, help="worker nodes beside the head, one CPU each")
    ap.add_argument("--kill-after", type=int, default=100, help="kill one worker node once this many runs are cached")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "cluster_full.md")
    args = ap.parse_args(argv)
    try:
        local = json.loads(args.local.read_text())
    except (OSError, ValueError) as exc:
        print(f"ray_reproduce: --local {args.local}: {exc}", file=sys.stderr)
        return 2
    try:
        from ray.cluster_utils import Cluster
    except ImportError:
        print("ray_reproduce: needs Ray, an optional extra: pip install 'uav-vlc[ray]'", file=sys.stderr)
        return 2

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    workers = [cluster.add_node(num_cpus=1) for _ in range(max(1, args.worker_nodes))]
    cluster.wait_for_nodes()
    cache = args.out / "cache"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "companion.cli", "reproduce", "--preset", args.preset, "--out", str(args.out),
           "--ray", cluster.address, "--no-progress"]
    t0 = time.monotonic()
    killed_at: tuple[float, int] | None = None
    try:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while proc.poll() is None:
            time.sleep(1.0)
            n = len(list(cache.glob("*.json"))) if cache.is_dir() else 0
            if killed_at is None and args.kill_after > 0 and n >= args.kill_after:
                cluster.remove_node(workers[0], allow_graceful=False)
                killed_at = (time.monotonic() - t0, n)
                print(f"ray_reproduce: worker node killed at {killed_at[0]:.0f} s, {n} runs cached", flush=True)
        out, err = proc.communicate()
    finally:
        cluster.shutdown()
    wall = time.monotonic() - t0
    summary = next((ln for ln in out.splitlines() if re.match(r"reproduce: \d+ runs executed", ln)), "")
    print(out[-2000:], end="")
    print(err[-2000:], end="", file=sys.stderr)
    if proc.returncode != 0 or not summary:
        print(f"ray_reproduce: the reproduction on the cluster ended with exit {proc.returncode}", file=sys.stderr)
        return 1
    got = json.loads((args.out / "results.json").read_text())
    diffs = metric_differences(got, local)
    compared = value_count(metrics_of(local))
    print(f"ray_reproduce: {compared} values compared with {args.local}; {len(diffs)} differ")
    for d in diffs[:20]:
        print("  " + d)

    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    kill = (f"one of {len(workers)} killed with no grace at {killed_at[0]:.0f} s, when {killed_at[1]} runs were cached; the head "
            "and the other nodes ran the rest" if killed_at else "not killed (the reproduction ended first, or --kill-after 0)")
    lines = [
        f"Command: `python benchmarks/ray_reproduce.py --local <local run>/results.json --preset {args.preset} "
        f"--worker-nodes {len(workers)} --kill-after {args.kill_after}`  ",
        f"Date: {when}; machine: {os.cpu_count()} cores ({platform.machine()}), Python {platform.python_version()}, "
        f"Ray {_ray_version()}. A head and {len(workers)} worker nodes of one CPU each, on loopback.",
        "",
        "| figure | value |",
        "| --- | --- |",
        f"| the run on the cluster | {summary.removeprefix('reproduce: ').split('; wrote')[0]} (wall {wall:.0f} s) |",
        f"| the local pool's run compared | {local['runs']['executed']} runs executed, {local['runs']['cached']} cached, "
        f"{local['runs']['failed']} failed, wall {local['wall_s']:.0f} s, {local['workers']} workers |",
        f"| the worker node | {kill} |",
        f"| results.json values compared (all but the run's times, date, machine, command) | {compared} |",
        f"| values that differ | {len(diffs)}{': ' + '; '.join(diffs[:5]) if diffs else ''} |",
        "",
    ]
    _write_section(args.doc, "\n".join(lines))
    return 1 if diffs else 0


def _ray_version() -> str:
    import ray

    return str(ray.__version__)


def _write_section(doc: Path, body: str) -> None:
    start, end = "<!-- bench:start -->", "<!-- bench:end -->"
    text = doc.read_text() if doc.exists() else f"# A whole reproduction on a Ray cluster\n\n{start}\n{end}\n"
    if start not in text:
        text += f"\n{start}\n{end}\n"
    head, rest = text.split(start, 1)
    tail = rest.split(end, 1)[1] if end in rest else ""
    doc.write_text(f"{head}{start}\n{body}{end}{tail}")


if __name__ == "__main__":
    raise SystemExit(main())
