"""What each action mode lets a clone reach: the demonstrator's own decisions, encoded as the
raw action a perfect clone would output (`vlc.alloc.warmstart.raw_action`) and decoded by
the mode (`vlc.env.decode_action`), flown through the batched environment.

A learned policy starts as a clone of greedy or of the orbit; if the mode cannot express the
demonstrator's allocation, the clone starts below it. `full` is left out: its raw action is
the demonstrator's W itself (exact by construction).

Usage: python benchmarks/action_modes.py [--tasks 20] [--out docs]
Writes docs/action_modes.md and docs/action_modes.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# (profile, N, demonstrator): the committed models' configurations and their warm starts
CASES = (("physical", 1, "greedy"), ("physical", 10, "orbit"), ("physical", 20, "orbit"),
         ("paper", 1, "greedy"), ("paper", 10, "greedy"), ("paper", 20, "greedy"))
MODES = ("structured", "common-beam")


def fly(profile_name: str, n: int, demonstrator: str, mode: str, n_tasks: int) -> dict[str, float]:
    """Feasible-slot fraction and mean P_tot of the demonstrator's decisions through ``mode``
    on ``n_tasks`` held-out tasks (one mission each, CSI seed 0)."""
    import torch

    from vlc.alloc.train import heldout_tasks
    from vlc.alloc.warmstart import make_demonstrator, raw_action
    from vlc.env import BatchedUavVlcEnv
    from vlc.params import profile

    p = profile(profile_name).with_(led={"n_leds": n})
    tasks = heldout_tasks(p, n_tasks)
    demo = make_demonstrator(demonstrator, p)
    env = BatchedUavVlcEnv(p, len(tasks), action_mode=mode, dtype=torch.float64, seed=0)  # type: ignore[arg-type]
    env.reset(tasks)
    feas, ptot = [], []
    for _ in range(p.flight.n_slots):
        raw = np.stack([raw_action(demo.decide(env.observation(i)), env.c, mode) for i in range(len(tasks))])
        _o, _r, _d, info = env.step(torch.as_tensor(raw, dtype=torch.float64))
        feas.append(info["metrics"].feasible.double().numpy())
        ptot.append(info["metrics"].p_tot_w.numpy())
    return {"feasible": float(np.mean(feas)), "p_tot_w": float(np.mean(ptot))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    when = f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC"
    lines = ["# Action modes: how close a perfect clone gets to its demonstrator", "",
             f"Command: `python benchmarks/action_modes.py --tasks {args.tasks}`; {when}; 2-core x86_64.", "",
             f"The demonstrator's decisions encoded as raw actions and decoded by each mode, {args.tasks} held-out "
             "tasks (`vlc.alloc.train.heldout_tasks`), one 60-slot mission each, float64 environment, CSI seed 0. "
             "One deterministic run per cell (no training seed involved), so no interval. `common-beam` "
             "decodes to the demonstrator's own allocation (tests/vlc/test_beam.py); `structured` replaces "
             "its precoder by per-user matched-filter beams with the SIC split scaled down as a whole to fit C3.", "",
             "| profile | N | demonstrator | mode | feasible | P_tot [W] |", "|---|---:|---|---|---:|---:|"]
    out = []
    for prof, n, demo in CASES:
        for mode in MODES:
            r = fly(prof, n, demo, mode, args.tasks)
            out.append({"profile": prof, "n_leds": n, "demonstrator": demo, "mode": mode, **r})
            lines.append(f"| {prof} | {n} | {demo} | {mode} | {r['feasible']:.3f} | {r['p_tot_w']:.1f} |")
            print(lines[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "action_modes.json").write_text(json.dumps(out, indent=1))
    (args.out / "action_modes.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'action_modes.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
