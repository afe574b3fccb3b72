"""``uav-vlc evaluate``: score an allocator on held-out tasks.

Protocol (the same for every allocator, learned or not):

- Tasks: ``n_tasks`` tasks from :func:`vlc.env.sample_task`, drawn from the generator
  ``SeedSequence((seed, EVAL_STREAM))``; training streams are seeded differently, and task
  seeds live in [0, 2^62), so a held-out task coincides with a training task with
  probability ~1e-15.
- Missions: all tasks fly together in :class:`vlc.env.BatchedUavVlcEnv` (float64), which
  draws the imperfect CSI per slot, projects the velocity wish onto C4-C7 and the return
  home, and scores every slot with :func:`vlc.system.evaluate_slot` -- the same numbers the
  learned allocators were trained on. Every slot, each mission's allocator gets the
  mission's :class:`~vlc.alloc.types.Observation` and returns an Allocation via ``decide()``.
  The CSI noise generator is reseeded with ``seed`` so every allocator sees the same draws.
- Statistics: per task, the slot means of each metric; across tasks, the mean and a 95 %
  percentile-bootstrap interval (:mod:`vlc.experiments.stats`): every metric is bounded
  (fractions in [0, 1], powers, rates and distances >= 0) and a bootstrap interval of the
  mean never leaves the samples' range, where a t interval can (a feasible-slot fraction of
  0.39 [-0.02, 0.81]). The fraction of missions that end at home is a count of independent
  tasks: a Wilson interval. Tasks are the unit of replication; one model file is one
  training seed, so a learned policy's interval here holds task variance only. Fewer than
  :data:`~vlc.experiments.stats.MIN_N_BOOT` tasks give no interval. Decision latency is
  timed per ``decide()`` call with the injected clock (median, p95, max).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vlc.alloc.types import Allocation, Allocator
from vlc.params import PROFILES, SystemParams, profile

log = logging.getLogger(__name__)

EVAL_STREAM = 0x6576616C  # "eval": the held-out task stream, distinct from training seeds
POLICY_NAMES = ("greedy", "orbit", "orbit-wind", "orbit-fit", "random", "oracle", "meta-sac", "sac", "ppo")
STATEFUL = ("random", "oracle")

HOME_TOL_M = 0.5  # a mission "ends at home" within this distance (the env's return is exact)
LEARNED_POLICIES = ("meta-sac", "sac", "ppo")

# metric name -> (description, unit) ; all are per-task slot means
METRICS: dict[str, tuple[str, str]] = {
    "sum_rate": ("sum rate", "bit/s/Hz"),
    "p_tot": ("total power P_tot", "W"),
    "p_led": ("LED power P_led", "W"),
    "p_tx": ("transmit power P_led + P_cir", "W"),
    "p_prop": ("propulsion power", "W"),
    "ee": ("energy efficiency sum rate / P_tot", "bit/J/Hz"),
    "ee_tx": ("sum rate / transmit power", "bit/J/Hz"),
    "feasible": ("feasible-slot fraction", "1"),
    "qos": ("fraction of users meeting R_min", "1"),
    "home_error": ("distance from home at the end", "m"),
}


class EvaluationError(ValueError):
    """A bad evaluation request (unknown policy, missing model, bad size)."""


def params_for(profile_name: str, *, n_leds: int | None = None, n_users: int | None = None,
               p_max_w: float | None = None, r_min_bit_s_hz: float | None = None,
               n_slots: int | None = None) -> SystemParams:
    """The profile with the evaluation's overrides applied (None keeps the profile's value)."""
    p = profile(profile_name)
    led: dict[str, Any] = {} if n_leds is None else {"n_leds": int(n_leds)}
    comm: dict[str, Any] = {}
    if n_users is not None:
        comm["n_users"] = int(n_users)
    if p_max_w is not None:
        comm["p_max_w"] = float(p_max_w)
    if r_min_bit_s_hz is not None:
        comm["r_min_bit_s_hz"] = float(r_min_bit_s_hz)
    flight: dict[str, Any] = {} if n_slots is None else {"n_slots": int(n_slots)}
    return p.with_(led=led, comm=comm, flight=flight)


def make_allocator(spec: str, params: SystemParams, *, seed: int = 0,
                   oracle_kwargs: dict[str, Any] | None = None) -> Allocator:
    """An allocator from a name (:data:`POLICY_NAMES`) or a model file.

    ``.zip`` files are PPO models (:mod:`vlc.alloc.ppo`); other files and ``meta-sac``/
    ``sac`` go to :func:`vlc.alloc.policy.load_allocator`. ``seed`` seeds ``random``;
    ``oracle_kwargs`` go to :class:`vlc.alloc.oracle.OracleAllocator` (e.g. a cheaper
    hover search).
    """
    if spec == "greedy":
        from vlc.alloc.baselines import GreedyAllocator

        return GreedyAllocator(params)
    if spec == "random":
        from vlc.alloc.baselines import RandomAllocator

        return RandomAllocator(params, seed=seed)
    if spec == "orbit":  # the profile's orbit demonstrator (the tuned circle on the field profile)
        from vlc.alloc.baselines import OrbitAllocator

        return OrbitAllocator(params)
    if spec == "orbit-wind":  # the circle looked up from the wind estimate (field profile)
        from vlc.alloc.orbit_search import WindAwareOrbit

        try:
            return WindAwareOrbit(params)
        except ValueError as exc:
            raise EvaluationError(str(exc)) from None
    if spec == "orbit-fit":
        raise EvaluationError("orbit-fit adapts between sorties: use it with --adapt K")
    if spec == "oracle":
        try:
            from vlc.alloc.oracle import OracleAllocator
        except ImportError as exc:
            raise EvaluationError(f"the oracle is not available in this checkout: {exc}") from exc
        return OracleAllocator(params, **(oracle_kwargs or {}))
    if spec == "ppo" or spec.endswith(".zip"):
        from vlc.alloc.ppo import load_ppo

        try:
            return load_ppo(spec, params)
        except FileNotFoundError as exc:
            raise EvaluationError(str(exc)) from exc
    if spec in ("meta-sac", "sac") or spec.endswith((".pt", ".pth")) or Path(spec).exists():
        try:
            from vlc.alloc.policy import load_allocator
        except ImportError as exc:
            raise EvaluationError(f"learned allocators are not available in this checkout: {exc}") from exc
        try:
            return load_allocator(spec, params)
        except FileNotFoundError as exc:
            raise EvaluationError(str(exc)) from exc
    raise EvaluationError(
        f"unknown policy {spec!r}: give a model file or one of {', '.join(POLICY_NAMES)}")


def held_out_tasks(params: SystemParams, n_tasks: int, seed: int) -> list[Any]:
    """``n_tasks`` tasks of the held-out stream for ``seed`` (see the module docstring)."""
    from vlc.env import sample_tasks

    if n_tasks < 1:
        raise EvaluationError(f"need at least one task, got {n_tasks}")
    rng = np.random.default_rng(np.random.SeedSequence((int(seed), EVAL_STREAM)))
    return sample_tasks(rng, params, int(n_tasks))


@dataclass
class EvalResult:
    """Per-task slot means (``per_task[metric]`` [T]) and their summaries."""

    policy: str
    params: SystemParams
    seed: int
    task_seeds: list[int]
    per_task: dict[str, list[float]]
    latency_ms: dict[str, float]
    n_slots: int
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self, confidence: float = 0.95) -> dict[str, dict[str, Any]]:
        """Mean and bootstrap interval over tasks per metric, and the Wilson interval of the
        fraction of missions that end at home (``at_home``)."""
        from vlc.experiments.stats import bootstrap_ci, wilson_ci

        out: dict[str, dict[str, Any]] = {k: bootstrap_ci(v, confidence, seed=self.seed).to_dict()
                                          for k, v in self.per_task.items()}
        if "home_error" in self.per_task:
            err = self.per_task["home_error"]
            out["at_home"] = wilson_ci(sum(e <= HOME_TOL_M for e in err), len(err), confidence).to_dict()
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy, "profile": self.params.name, "seed": self.seed,
            "n_leds": self.params.led.n_leds, "n_users": self.params.comm.n_users,
            "p_max_w": self.params.comm.p_max_w, "r_min_bit_s_hz": self.params.comm.r_min_bit_s_hz,
            "n_tasks": len(self.task_seeds), "n_slots": self.n_slots, "task_seeds": self.task_seeds,
            "summary": self.summary(), "per_task": self.per_task, "latency_ms": self.latency_ms,
            **self.extra,
        }


def _no_clock() -> float:
    return math.nan


def evaluate_allocators(allocators: Sequence[Allocator], params: SystemParams, tasks: Sequence[Any], *,
                        seed: int = 0, clock: Callable[[], float] | None = None,
                        on_slot: Callable[[int, int], None] | None = None,
                        records: list[list[dict[str, Any]]] | None = None) -> EvalResult:
    """Fly ``tasks`` (one mission each) with ``allocators[i]`` deciding mission i.

    One allocator per mission, so stateful allocators (random's generator, an adapting
    policy) keep one state per mission; pass the same object repeatedly for a stateless one.
    clock: a monotonic clock in seconds (e.g. ``time.perf_counter``) to time ``decide()``;
    None skips timing. on_slot(slot, n_slots) is called after every slot (progress).
    records: one list per mission that receives every slot's record for adaptation
    (vlc/alloc/adapt.py: the policy's input and raw action, the slot's true propulsion power
    as the measured one, its LED and circuit power, violations; plus the executed velocity and
    the wind estimate).
    """
    import torch

    from vlc import noma
    from vlc.env import BatchedUavVlcEnv

    n = len(tasks)
    if len(allocators) != n:
        raise EvaluationError(f"{len(allocators)} allocators for {n} tasks")
    env = BatchedUavVlcEnv(params, n, dtype=torch.float64, seed=seed)
    env.reset(list(tasks), seed=seed)
    n_slots = params.flight.n_slots
    tick = clock or _no_clock
    lat: list[float] = []
    acc = {k: np.zeros(n) for k in ("sum_rate", "p_tot", "p_led", "p_tx", "p_prop", "ee", "ee_tx",
                                    "feasible", "qos")}
    r_min = params.comm.r_min_bit_s_hz
    for slot in range(n_slots):
        decisions: list[Allocation] = []
        for i in range(n):
            obs = env.observation(i)
            t0 = tick()
            a = allocators[i].decide(obs)
            lat.append(1e3 * (tick() - t0))
            decisions.append(a)
        w = torch.as_tensor(np.stack([np.asarray(a.precoder_a, float) for a in decisions]))
        mask = torch.as_tensor(np.stack([np.asarray(a.led_mask, float) for a in decisions]))
        v = torch.as_tensor(np.stack([np.asarray(a.velocity_wish_m_s, float) for a in decisions]))
        order = None
        if any(a.sic_order is not None for a in decisions):
            default = noma.sic_order(env.h_hat, w, mask, validate=False)
            order = torch.stack([torch.as_tensor(np.asarray(a.sic_order), dtype=torch.long)
                                 if a.sic_order is not None else default[i]
                                 for i, a in enumerate(decisions)])
        i_dc = {float(a.i_dc_a) for a in decisions}
        if len(i_dc) != 1:
            raise EvaluationError(f"allocations of one slot use different DC biases {sorted(i_dc)}")
        wind = env.wind_estimate()
        _, _, _, info = env.step_decoded(w, mask, v, order=order, i_dc_a=i_dc.pop())
        m = info["metrics"]
        if records is not None:
            for i, a in enumerate(decisions):
                records[i].append(_slot_record(slot, a, m, i, info["vel_m_s"][i], None if wind is None else wind[i]))
        sr = m.sum_rate_bit_s_hz.numpy()
        p_tx = (m.p_led_w + m.p_cir_w).numpy()
        acc["sum_rate"] += sr
        acc["p_tot"] += m.p_tot_w.numpy()
        acc["p_led"] += m.p_led_w.numpy()
        acc["p_tx"] += p_tx
        acc["p_prop"] += m.p_prop_w.numpy()
        acc["ee"] += m.ee_bit_j_hz.numpy()
        acc["ee_tx"] += sr / p_tx
        acc["feasible"] += m.feasible.numpy().astype(float)
        acc["qos"] += (m.rates_bit_s_hz.numpy() >= r_min - 1e-9).mean(-1)
        if on_slot is not None:
            on_slot(slot, n_slots)
    per_task = {k: (v / n_slots).tolist() for k, v in acc.items()}
    home = torch.tensor(params.flight.home_m, dtype=torch.float64)
    per_task["home_error"] = torch.linalg.vector_norm(env.pos - home, dim=-1).tolist()
    la = np.asarray(lat)
    latency = ({"median": float(np.median(la)), "p95": float(np.percentile(la, 95)),
                "max": float(la.max()), "n": int(la.size)}
               if clock is not None and la.size else {})
    name = getattr(allocators[0], "name", type(allocators[0]).__name__) if n else ""
    return EvalResult(policy=str(name), params=params, seed=seed,
                      task_seeds=[int(t.seed) for t in tasks], per_task=per_task,
                      latency_ms=latency, n_slots=n_slots)


def _slot_record(slot: int, a: Allocation, m: Any, i: int, vel: Any, wind: Any) -> dict[str, Any]:
    def arr(x: Any) -> list[float] | None:
        return None if x is None else [float(v) for v in np.asarray(x).reshape(-1)]

    return {"slot": slot, "policy_input": arr(a.policy_input), "action_raw": arr(a.action_raw),
            "p_prop_measured_w": float(m.p_prop_w[i]), "p_led_w": float(m.p_led_w[i]), "p_cir_w": float(m.p_cir_w[i]),
            "violation": arr(m.violation[i]), "feasible": bool(m.feasible[i]), "vel_m_s": arr(vel),
            "rates_bit_s_hz": arr(m.rates_bit_s_hz[i]),
            "wind_estimate_m_s": arr(wind)}


def evaluate(spec: str, params: SystemParams, n_tasks: int, seed: int, *,
             clock: Callable[[], float] | None = None,
             on_slot: Callable[[int, int], None] | None = None,
             oracle_kwargs: dict[str, Any] | None = None, adapt: int | None = None) -> EvalResult:
    """Build the allocator(s) for ``spec`` and evaluate them on held-out tasks; with ``adapt``
    = K, after K updates on one earlier sortie of each task (vlc/experiments/adaptation.py)."""
    if adapt is not None:
        from vlc.experiments.adaptation import evaluate_adapted

        return evaluate_adapted(spec, params, n_tasks, seed, adapt, clock=clock, on_slot=on_slot)  # type: ignore[no-any-return]
    tasks = held_out_tasks(params, n_tasks, seed)
    if spec in STATEFUL:  # one allocator per mission (random: own generator; oracle: hover target)
        allocs = [make_allocator(spec, params, seed=seed * 100_003 + i, oracle_kwargs=oracle_kwargs)
                  for i in range(n_tasks)]
    else:  # greedy and the learned policies keep no state between slots: share one
        a = make_allocator(spec, params, seed=seed)
        allocs = [a] * n_tasks
    res = evaluate_allocators(allocs, params, tasks, seed=seed, clock=clock, on_slot=on_slot)
    res.policy = spec
    return res


# ----------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", required=True, nargs="+",
                        help=f"a model file, or one of: {', '.join(POLICY_NAMES)}; several: a sweep")
    parser.add_argument("--profile", default="physical", choices=PROFILES, help="parameter profile")
    parser.add_argument("--leds", type=int, nargs="+", default=None,
                        help="N, LEDs in the array (default: profile); several: a sweep")
    parser.add_argument("--users", type=int, default=None, help="K, users (default: profile)")
    parser.add_argument("--p-max", type=float, default=None, help="P_max [W] (default: profile)")
    parser.add_argument("--r-min", type=float, default=None, help="R_min [bit/s/Hz] (default: profile)")
    parser.add_argument("--slots", type=int, default=None, help="L, slots per mission (default: profile)")
    parser.add_argument("--tasks", type=int, default=20, help="held-out tasks (missions), default 20")
    parser.add_argument("--seed", type=int, default=0, help="seed of the held-out task stream")
    parser.add_argument("--adapt", type=int, default=None, metavar="K",
                        help="K updates on one earlier sortie of the same task before the scored sortie "
                             "(learned policies and orbit-fit; K = 0: none)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--workers", type=int, default=None,
                        help="a sweep in this many local processes (default 2; 0: in this process)")
    parser.add_argument("--ray", metavar="ADDRESS", default=None,
                        help="a sweep on a Ray cluster: auto, HOST:PORT or ray://HOST:PORT (docs/cluster.md)")
    parser.add_argument("--out", type=Path, default=None,
                        help="a sweep's directory: its cache (a rerun continues) and results.json")


def _decimals(values: Sequence[float], digits: int = 4) -> int:
    """Decimals that give the row's largest value ``digits`` significant digits (0..6)."""
    top = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    if top == 0.0:
        return 3
    return int(min(6, max(0, digits - 1 - math.floor(math.log10(top)))))


def _machine() -> str:
    import os
    import platform

    return f"{os.cpu_count()}-core {platform.machine()}"


def format_table(res: dict[str, Any]) -> str:
    """The human-readable summary of one evaluation (``EvalResult.to_dict()``): one aligned
    row per metric, mean and interval in the same fixed-point format."""
    from vlc.experiments.stats import no_interval_text

    pol = str(res["policy"])
    learned = pol in LEARNED_POLICIES or pol.endswith((".pt", ".pth", ".zip"))
    seeds = "one model (a single training seed): the interval holds task variance only" if learned \
        else "no training seed (not a learned policy)"
    lines = [
        f"policy {pol}  profile {res['profile']}  N={res['n_leds']}  K={res['n_users']}  "
        f"P_max={res['p_max_w']:g} W  R_min={res['r_min_bit_s_hz']:g} bit/s/Hz",
        f"{res['n_tasks']} held-out tasks x {res['n_slots']} slots, task seed {res['seed']}; {seeds}",
        "mean over tasks and 95 % percentile-bootstrap interval; missions at home: Wilson interval",
        "",
    ]
    rows = [*METRICS.items(), ("at_home", (f"missions ending at home (within {HOME_TOL_M:g} m)", "1"))]
    width = max(len(f"{desc} [{unit}]") for _, (desc, unit) in rows)
    lines.append(f"{'metric':{width}s} {'mean':>10s}   95 % interval")
    for k, (desc, unit) in rows:
        s = res["summary"].get(k)
        if s is None:
            continue
        m, lo, hi = float(s["mean"]), float(s["low"]), float(s["high"])
        d = _decimals([m, lo, hi])
        label = f"{desc} [{unit}]"
        band = f"[{lo:10.{d}f}, {hi:10.{d}f}]" if math.isfinite(lo) and math.isfinite(hi) \
            else f"({no_interval_text(int(s['n']))})"
        lines.append(f"{label:{width}s} {m:10.{d}f}   {band}")
    lat = res.get("latency_ms") or {}
    if lat:
        lines.append(f"{'decision latency [ms]':{width}s} median {lat['median']:.3f}, p95 {lat['p95']:.3f}, "
                     f"max {lat['max']:.3f} (n = {lat['n']} calls; {_machine()})")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import time

    import torch

    if (len(args.policy) > 1 or len(args.leds or []) > 1 or args.workers is not None or args.ray is not None
            or args.out is not None):
        from vlc.experiments.sweeps import run_eval_sweep

        return run_eval_sweep(args)
    args.policy, args.leds = args.policy[0], (args.leds[0] if args.leds else None)
    torch.set_num_threads(1)
    try:
        params = params_for(args.profile, n_leds=args.leds, n_users=args.users, p_max_w=args.p_max,
                            r_min_bit_s_hz=args.r_min, n_slots=args.slots)
    except ValueError as exc:
        print(f"uav-vlc evaluate: {exc}", file=sys.stderr)
        return 2
    bar = None
    if not args.no_progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=params.flight.n_slots, desc=f"evaluate {args.policy}", unit="slot")

    def on_slot(slot: int, total: int) -> None:
        if bar is not None:
            bar.update(1)

    try:
        res = evaluate(args.policy, params, args.tasks, args.seed, clock=time.perf_counter,
                       on_slot=on_slot, adapt=args.adapt)
    except ValueError as exc:  # EvaluationError and bad parameters
        print(f"uav-vlc evaluate: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    out = res.to_dict()
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(format_table(out))
    return 0
