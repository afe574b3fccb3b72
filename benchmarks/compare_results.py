"""Compare two reproductions' results.json metric for metric (what measures the run left out).

    python benchmarks/compare_results.py runs/full/results.json runs/full-ray/results.json

Prints the number of metrics compared and every difference by its path; exit 1 when any.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vlc.experiments.report import metric_differences, metrics_of, value_count


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("first", type=Path)
    ap.add_argument("second", type=Path)
    args = ap.parse_args(argv)
    try:
        a, b = (json.loads(p.read_text()) for p in (args.first, args.second))
    except (OSError, ValueError) as exc:
        print(f"compare_results: {exc}", file=sys.stderr)
        return 2
    diffs = metric_differences(a, b)
    print(f"{value_count(metrics_of(a))} values compared; {len(diffs)} differ")
    for d in diffs[:50]:
        print("  " + d)
    if len(diffs) > 50:
        print(f"  ... and {len(diffs) - 50} more")
    return 1 if diffs else 0


if __name__ == "__main__":
    raise SystemExit(main())
