"""``uav-vlc demo --sorties N``: fly, adapt, fly again in the same hidden conditions.

Sortie k flies into ``OUT/sortie-k`` in lock-step (the same seed gives the same records):
the same task (``--seed``: users, and on the field profile its hidden conditions, or
``--field-seed``'s) in every sortie, fresh CSI draws (``SimulatedUsers(csi_draw=k - 1)``).
Between sorties the policy sortie k flew is adapted from sortie k's transition journal
(``companion.adapt.adapt_flights``, ``--adapt-steps`` updates) into ``OUT/adapted-k.pt`` and
its ``.npz`` twin, which sortie k + 1 flies. At the end both (all) sorties' feasibility and
measured power are printed side by side with the change, and written to ``OUT/sorties.json``.
The measured power is the battery's (``mean_p_battery_w``: mean V x I of the autopilot's
battery telemetry over the mission's slots); ``p_tot_measured_w`` is that minus the constant
avionics load.
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Any


def policy_file(spec: str, params: Any) -> Path | None:
    """The .pt file behind a ``--policy`` spec (None: a rule-based allocator, nothing to adapt)."""
    from vlc.alloc.policy import BUILTIN, LEARNED, model_path

    if spec in BUILTIN:
        return None
    if spec in LEARNED:
        return model_path(spec, params)
    return Path(spec).with_suffix(".pt")


def _pct(new: Any, old: Any) -> str:
    if not all(isinstance(x, int | float) and math.isfinite(x) for x in (new, old)) or not old:
        return ""
    return f" ({100.0 * (new / old - 1.0):+.1f} %)"


def _f(v: Any, spec: str) -> str:
    return format(v, spec) if isinstance(v, int | float) and math.isfinite(v) else "n/a"


def run_sorties(args: argparse.Namespace) -> int:
    from companion import lockstep
    from companion.adapt import AdaptError, adapt_flights
    from companion.app import build_params
    from companion.config import load
    from companion.demo import run_demo
    from companion.errors import ConfigError

    base = Path(args.out)
    n = int(args.sorties)
    if importlib.util.find_spec("torch") is None:
        print("uav-vlc demo: --sorties needs torch to adapt between sorties, which is not installed "
              "(pip install 'uav-vlc[train]')", file=sys.stderr)
        return 2
    try:
        params = build_params(load(args.config, {"mission": {"profile": args.profile, "n_leds": args.leds,
                                                             "n_users": args.users, "n_slots": args.slots}}))
    except ConfigError as exc:
        print(f"uav-vlc demo: {exc}", file=sys.stderr)
        return 2
    policy = args.policy
    first = policy_file(policy, params)
    if first is None or not first.is_file():
        print(f"uav-vlc demo: --sorties adapts a learned policy; {policy!r} has no policy file with critics "
              f"({first or 'a rule-based allocator'})", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"uav-vlc demo: {n} sorties of task {args.seed} in lock-step, adapting {first.name} "
              f"({args.adapt_steps} updates) between them -> {base}/")
    rows: list[dict[str, Any]] = []
    worst = 0
    for k in range(1, n + 1):
        a = copy.copy(args)
        a.out, a.policy, a.csi_draw, a.lockstep, a.sorties = str(base / f"sortie-{k}"), policy, k - 1, True, 1
        try:
            code, s = lockstep.run(run_demo(a))
        except (ConfigError, RuntimeError) as exc:
            print(f"uav-vlc demo: sortie {k}: {exc}", file=sys.stderr)
            return 2 if isinstance(exc, ConfigError) else 1
        rows.append({"sortie": k, "folder": a.out, "policy": policy, "exit": code,
                     **{key: s.get(key) for key in ("mission_complete", "home_error_m", "feasible_slot_fraction",
                                                     "mean_p_battery_w",
                                                     "mean_p_tot_measured_w", "mean_power_w", "p_battery_slots",
                                                     "mean_sum_rate_bit_s_hz")}})
        worst = max(worst, code)
        if not (s.get("mission_complete") and s.get("disarmed")):
            print(f"uav-vlc demo: sortie {k} did not complete ({s.get('abort_reason') or 'see its summary.json'}); "
                  f"no further sortie", file=sys.stderr)
            break
        if code != 0 and not args.quiet:  # complete, but e.g. landed beyond home_tolerance_m in the wind
            print(f"  sortie {k}: mission complete, landed {_f(s.get('home_error_m'), '.2f')} m from home "
                  f"(exit status {code})")
        if k < n:
            q = base / f"adapted-{k}.pt"
            src = policy_file(policy, params)
            assert src is not None
            try:
                adapt_flights([a.out], src, q, steps=args.adapt_steps, seed=args.seed, force=True,
                              say=None if args.quiet else (lambda line: print(f"  {line}", flush=True)))
            except AdaptError as exc:
                print(f"uav-vlc demo: adapting after sortie {k}: {exc}", file=sys.stderr)
                return 1
            policy = str(q.with_suffix(".npz"))
    report(rows, base, quiet=args.quiet)
    return worst


def report(rows: list[dict[str, Any]], base: Path, quiet: bool = False) -> None:
    """The sorties side by side (stdout) and ``OUT/sorties.json``."""
    b0, t0 = rows[0].get("mean_p_battery_w"), rows[0].get("mean_p_tot_measured_w")
    for r in rows[1:]:
        r["p_battery_change"] = (r["mean_p_battery_w"] / b0 - 1.0) if b0 and r.get("mean_p_battery_w") else None
        r["p_tot_measured_change"] = (r["mean_p_tot_measured_w"] / t0 - 1.0) if t0 and r.get("mean_p_tot_measured_w") \
            else None
    (base / "sorties.json").write_text(json.dumps(rows, indent=2) + "\n")
    if quiet:
        return
    print(f"{'sortie':>6}  {'policy':<34} {'feasible':>8}  {'measured (battery)':>22}  {'measured - avionics':>22}"
          f"  {'model P_tot':>11}")
    for i, r in enumerate(rows):
        pol = Path(r["policy"]).name
        bat = _f(r.get("mean_p_battery_w"), ".1f") + " W" + (_pct(r.get("mean_p_battery_w"), b0) if i else "")
        tot = _f(r.get("mean_p_tot_measured_w"), ".1f") + " W" + (_pct(r.get("mean_p_tot_measured_w"), t0) if i else "")
        print(f"{r['sortie']:>6}  {pol[:34]:<34} {_f(r.get('feasible_slot_fraction'), '.1%'):>8}  {bat:>22}  "
              f"{tot:>22}  {_f(r.get('mean_power_w'), '.1f') + ' W':>11}")
    print(f"-> {base}/sorties.json")
