"""Learning curves of the field models (docs/field.md): the held-out return evaluated during
training (`uav-vlc train`, recorded in each policy's .json) against the run's CPU time, every
seed, SAC and Meta-SAC (for Meta-SAC both the unadapted policy and the second sortie after
k = 5 context steps), and whether it reached a plateau.

Plateau: the last third of the run's evaluations lies within the spread of the first
evaluation's noise, i.e. the best held-out return of the last third is not above the best of
the first two thirds by more than 0.1 % (a run still improving fails this).

Usage: python benchmarks/field_curves.py [--out docs]
Writes docs/figures/field_learning_curves.png and docs/field_curves.json.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load_curves() -> dict[str, list[dict[str, Any]]]:
    from vlc.alloc.policy import MODELS_DIR

    out: dict[str, list[dict[str, Any]]] = {}
    for f in sorted(MODELS_DIR.glob("*_field_n*_k4_s[0-9]*.json")):
        m = re.fullmatch(r"(.+)_s(\d+)", f.stem)
        if m:
            out.setdefault(m.group(1), []).append({"seed": int(m.group(2)), **json.loads(f.read_text())})
    return out


def plateau(curve: list[dict[str, Any]], key: str = "return") -> dict[str, Any]:
    vals = [r[key] for r in curve if key in r]
    if len(vals) < 3:
        return {"plateau": None, "n": len(vals)}
    cut = (2 * len(vals)) // 3
    early, late = max(vals[:cut]), max(vals[cut:])
    return {"plateau": bool(late <= early + 1e-3 * abs(early)), "best_early": early, "best_late": late,
            "first": vals[0], "n": len(vals)}


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    groups = load_curves()
    ns = sorted({int(re.search(r"_n(\d+)_", g).group(1)) for g in groups})  # type: ignore[union-attr]
    fig, axes = plt.subplots(1, max(1, len(ns)), figsize=(6 * max(1, len(ns)), 4), squeeze=False)
    summary: dict[str, Any] = {}
    for ax, n in zip(axes[0], ns, strict=False):
        for name, runs in sorted(groups.items()):
            if f"_n{n}_" not in name:
                continue
            algo = name.split("_field")[0]
            for run in runs:
                c = run["curve"]
                x = [r.get("cpu_s", r["wall_s"]) / 60 for r in c]
                ax.plot(x, [r["return"] for r in c], "-" if algo == "sac" else "--",
                        color="tab:blue" if algo == "sac" else "tab:red", alpha=0.8,
                        label=f"{algo} s{run['seed']}" + (" (sortie 2, k = 5)" if algo == "meta-sac" else ""))
                if algo == "meta-sac" and "return_k0" in c[0]:
                    ax.plot(x, [r["return_k0"] for r in c], ":", color="tab:orange", alpha=0.8,
                            label=f"meta-sac s{run['seed']} (k = 0)")
                summary[f"{name}_s{run['seed']}"] = {
                    "plateau": plateau(c), "cpu_s": run["info"].get("cpu_s"), "wall_s": run["info"].get("wall_s"),
                    "env_steps": run["info"].get("env_steps"),
                    "selected_at": (run["info"].get("eval") or {}).get("env_steps")}
        ax.set_title(f"field profile, N = {n}: held-out return (16 tasks)")
        ax.set_xlabel("CPU time of the run [min]")
        ax.set_ylabel("mission return")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    (args.out / "figures").mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out / "figures" / "field_learning_curves.png", dpi=110)
    (args.out / "field_curves.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
