"""Sweeps of ``uav-vlc train`` and ``uav-vlc evaluate``: every combination of the LED counts,
seeds (train) or policies (evaluate) given, run by :func:`vlc.experiments.cache.run_all` in a
local process pool (``--workers``) or on a Ray cluster (``--ray``; docs/cluster.md).

    uav-vlc train --algo sac --preset smoke --leds 1 10 20 --seed 1 2 3 --out runs/sweep --ray 127.0.0.1:6379
    uav-vlc evaluate --policy greedy sac --leds 10 20 --tasks 20 --out runs/eval --workers 2

Each run is cached under ``OUT/cache`` by its configuration (and the code that decides its
numbers): rerunning the command after Ctrl-C, a lost cluster or a full disk redoes only the
runs not finished (a training that was cut off starts again from its beginning). A training
run writes its policy file, the ``.npz`` twin and the learning curve on the node that runs
it, in a scratch directory, and returns them as bytes; the command writes them into ``OUT``
as ``<algo>_<profile>_n<N>_k<K>_s<seed>.pt`` (``.npz``, ``.json``). Training with a slot-step
budget and one torch thread is deterministic: the same command gives bit-identical weights
on any node, in any order (tests/vlc/experiments/test_ray_cluster.py); a ``--time-limit``
budget is not (it stops where the wall clock says).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

#: every ``uav-vlc train`` option a run depends on, but --leds / --seed (one run each) and
#: the per-run files (tests/vlc/experiments/test_sweeps.py checks the parser has no other)
TRAIN_KEYS = ("algo", "profile", "users", "steps", "preset", "action_mode", "eval_every", "eval_tasks",
              "time_limit", "cpu_limit", "second_order", "meta", "inner_steps", "context_dim", "warm_start",
              "bc_weight", "actor_lr", "updates_per_step", "trust_region")


def model_name(algo: str, profile_name: str, n_leds: int, n_users: int, seed: int) -> str:
    return f"{algo}_{profile_name}_n{n_leds}_k{n_users}_s{seed}"


def train_configs(args: argparse.Namespace) -> list[dict[str, Any]]:
    """One configuration per (N, seed) of the ``uav-vlc train`` arguments."""
    from vlc.experiments.cluster import fingerprint
    from vlc.params import profile

    base = profile(args.profile)
    code = fingerprint()["code"]  # any change of the package's code trains again
    out = []
    for n in args.leds or [base.led.n_leds]:
        for seed in args.seed:
            k = args.users or base.comm.n_users
            cfg = {"kind": "train", **{key: getattr(args, key) for key in TRAIN_KEYS}, "leds": int(n), "seed": int(seed),
                   "name": model_name(args.algo, args.profile, int(n), int(k), int(seed)), "code": code}
            out.append(cfg)
    return out


def run_training(config: dict[str, Any]) -> dict[str, Any]:
    """One training run (in a worker): ``uav-vlc train`` with this configuration into a
    scratch directory; returns the record and the three files as bytes (``artefacts``)."""
    import tempfile

    from vlc.alloc import train

    name = str(config["name"])
    command = ("uav-vlc train " + " ".join(
        f"--{k.replace('_', '-')} {config[k]}" for k in ("algo", "profile", "leds", "users", "steps", "seed",
                                                         *(k for k in TRAIN_KEYS if k not in ("algo", "profile", "users",
                                                                                              "steps", "second_order")))
        if config.get(k) is not None) + (" --second-order" if config.get("second_order") else "")
        + f" --out {name}.pt")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="uav-vlc-train-") as tmp:
        ns = argparse.Namespace(**{k: config.get(k) for k in TRAIN_KEYS}, leds=config["leds"], seed=config["seed"],
                                out=Path(tmp) / f"{name}.pt", checkpoint=Path(tmp) / "checkpoint.pt",
                                checkpoint_every=1e18, resume=False, logdir=None, no_tensorboard=True, threads=1,
                                no_progress=True)
        log = io.StringIO()
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            status = train.run(ns, command=command)
        if status != 0:
            raise RuntimeError(f"training {name} ended with status {status}: {log.getvalue().strip()[-300:]}")
        files = {f"{name}{ext}": (Path(tmp) / f"{name}{ext}").read_bytes() for ext in (".pt", ".npz", ".json")}
    info = json.loads(files[f"{name}.json"])["info"]
    return {"name": name, "command": command, "env_steps": info["env_steps"], "eval": info["eval"],
            "wall_s": time.perf_counter() - t0, "artefacts": files}


def run_train_sweep(args: argparse.Namespace) -> int:
    """``uav-vlc train`` with several N or seeds, ``--workers`` or ``--ray``."""
    from vlc.experiments.cache import ResultCache, SweepError, run_all

    if args.out is None:
        print("uav-vlc train: a sweep (several --leds or --seed values, --workers or --ray) needs --out DIR",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.suffix in (".pt", ".pth"):
        print(f"uav-vlc train: a sweep writes one file per run: --out must be a directory, got {out}", file=sys.stderr)
        return 2
    try:
        configs = train_configs(args)
        out.mkdir(parents=True, exist_ok=True)
        cache = ResultCache(out / "cache")
        results, st = run_all(configs, run_training, cache, workers=args.workers if args.workers is not None else 2,
                              ray_address=args.ray, progress=not args.no_progress, desc="train", artefact_dir=out)
    except (OSError, ValueError) as exc:
        print(f"uav-vlc train: {exc}", file=sys.stderr)
        return 2
    except SweepError as exc:
        print(f"uav-vlc train: {exc}", file=sys.stderr)
        return exc.exit_code
    for cfg, res in zip(configs, results, strict=True):
        if res is None:
            print(f"{cfg['name']}: failed: {st.errors.get(_key(cfg), 'not run')}")
            continue
        ev = res.get("eval") or {}
        print(f"{out / (cfg['name'] + '.pt')}: {res['env_steps']} slot-steps, held-out return "
              f"{ev.get('return', float('nan')):.2f}, feasible {ev.get('feasible', float('nan')):.3f}, "
              f"power {ev.get('power_w', float('nan')):.1f} W")
    print(f"train: {st.executed} runs executed, {st.cached} cached, {st.failed} failed"
          + (f" ({args.ray})" if args.ray else ""))
    if st.failed:
        print(f"uav-vlc train: {st.failed} of {len(configs)} runs failed; rerun the same command to retry them",
              file=sys.stderr)
        return 1
    return 0


def _key(cfg: dict[str, Any]) -> str:
    from vlc.experiments.cache import config_hash

    return config_hash(cfg)


# ----------------------------------------------------------------------------- evaluate
def eval_configs(args: argparse.Namespace) -> list[dict[str, Any]]:
    """One evaluation configuration per (policy, N); learned policies given by name are
    resolved here to the committed file (whose bytes a Ray node then gets)."""
    from vlc.experiments.cache import file_digest
    from vlc.experiments.evaluate import EvaluationError, params_for
    from vlc.experiments.runs import code_digest, committed_model

    out = []
    for n in args.leds or [None]:
        params = params_for(args.profile, n_leds=n, n_users=args.users, p_max_w=args.p_max,
                            r_min_bit_s_hz=args.r_min, n_slots=args.slots)
        for spec in args.policy:
            label, path = spec, spec
            if spec in ("meta-sac", "sac", "ppo"):
                found = committed_model(spec, params)
                if found is None:
                    raise EvaluationError(f"no committed {spec} model for {params.name}, N={params.led.n_leds}, "
                                          f"K={params.comm.n_users}")
                path = str(found)
            elif Path(spec).is_file():
                path, label = str(Path(spec).resolve()), ("ppo" if spec.endswith(".zip") else Path(spec).stem)
            digest = file_digest(path) if Path(path).is_file() else ""
            out.append({"kind": "eval", "policy": path, "label": label, "params": params.to_dict(),
                        "tasks": args.tasks, "seed": args.seed, "code": code_digest(label if label in (
                            "greedy", "random", "oracle", "ppo") else "sac"), "model": digest, "oracle_kwargs": {}})
    return out


def run_eval_sweep(args: argparse.Namespace) -> int:
    """``uav-vlc evaluate`` with several policies or N, ``--workers``, ``--ray`` or ``--out``."""
    import tempfile

    from vlc.experiments.cache import ResultCache, SweepError, run_all
    from vlc.experiments.evaluate import format_table
    from vlc.experiments.runs import execute, model_inputs

    try:
        configs = eval_configs(args)
    except ValueError as exc:
        print(f"uav-vlc evaluate: {exc}", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        out = Path(args.out) if args.out else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        try:
            results, st = run_all(configs, execute, ResultCache(out / "cache"),
                                  workers=args.workers if args.workers is not None else 2, ray_address=args.ray,
                                  progress=not args.no_progress, desc="evaluate", inputs=model_inputs)
        except SweepError as exc:
            print(f"uav-vlc evaluate: {exc}", file=sys.stderr)
            return exc.exit_code
        done = [r for r in results if r is not None]
        if args.out:
            try:
                (out / "results.json").write_text(json.dumps(done, indent=1))
            except OSError as exc:
                print(f"uav-vlc evaluate: cannot write {out / 'results.json'}: {exc}; the runs are kept in "
                      f"{out / 'cache'}", file=sys.stderr)
                return 1
    if args.json:
        print(json.dumps(done, indent=1))
    else:
        for res in done:
            print(format_table(res) + "\n")
    print(f"evaluate: {st.executed} runs executed, {st.cached} cached, {st.failed} failed", file=sys.stderr)
    if st.failed:
        for key, err in st.errors.items():
            print(f"uav-vlc evaluate: run {key} failed: {err}", file=sys.stderr)
        return 1
    return 0
