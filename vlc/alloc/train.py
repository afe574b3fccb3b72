"""``uav-vlc train``: train a SAC or Meta-SAC allocator on the batched environment.

    uav-vlc train --algo meta-sac --profile physical --leds 10 --steps 600000 --seed 1 \\
        --out vlc/models/meta-sac_physical_n10_k4.pt

Shows a progress bar (slot-steps/s, training return, feasible fraction, power), evaluates
the deterministic policy on held-out tasks every ``--eval-every`` slot-steps (and on a
separate set of validation tasks: the policy file is the snapshot with the best
validation return, so the held-out numbers stay unbiased), writes
TensorBoard scalars (``--logdir``, default ``runs/<name>``), checkpoints every
``--checkpoint-every`` seconds (``runs/<name>/checkpoint.pt``; ``--resume`` continues from
it) and writes the policy file ``OUT`` plus the
learning curve ``OUT.json`` at the end. Ctrl-C stops cleanly: the checkpoint and the policy
file are written before exiting with status 130 (SIGTERM likewise).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from vlc.env.spaces import ACTION_MODES

log = logging.getLogger(__name__)

EVAL_SEED = 20_261_213  # held-out tasks: never drawn by a training run (different stream)
VAL_SEED = 31_415_926  # validation tasks: pick the best snapshot (kept apart from the held-out ones)
PRESETS = ("default", "smoke")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", choices=("sac", "meta-sac"), required=True, help="learning algorithm")
    p.add_argument("--profile", default="physical", help="parameter profile (physical | paper | field | field-ambient)")
    p.add_argument("--leds", type=int, nargs="+", default=None,
                   help="number of LEDs N (default: the profile's); several values: a sweep")
    p.add_argument("--users", type=int, default=None, help="number of users K (default: the profile's)")
    p.add_argument("--steps", type=int, default=None,
                   help="training budget in slot-steps summed over parallel missions")
    p.add_argument("--seed", type=int, nargs="+", default=[0], help="training seed; several values: a sweep")
    p.add_argument("--out", type=Path, default=None,
                   help="policy file (default vlc/models/<algo>_<profile>_n<N>_k<K>.pt); a sweep: the directory "
                        "for <algo>_<profile>_n<N>_k<K>_s<seed>.pt and its cache")
    p.add_argument("--workers", type=int, default=None,
                   help="a sweep in this many local processes (default 2; 0: one after the other in this process)")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="a sweep on a Ray cluster: auto, HOST:PORT or ray://HOST:PORT (docs/cluster.md)")
    p.add_argument("--preset", choices=PRESETS, default="default",
                   help="smoke: a seconds-long run with small networks (tests, CI)")
    p.add_argument("--action-mode", choices=ACTION_MODES, default=None,
                   help="full W (the paper), per-user powers on matched beams (structured, the default) or "
                        "per-user margins on greedy's common beam with admission (common-beam)")
    p.add_argument("--eval-every", type=int, default=None, help="slot-steps between evaluations")
    p.add_argument("--eval-tasks", type=int, default=None, help="held-out tasks per evaluation")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="checkpoint file (default runs/<name>/checkpoint.pt)")
    p.add_argument("--checkpoint-every", type=float, default=60.0, help="seconds between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint if it exists")
    p.add_argument("--logdir", type=Path, default=None, help="TensorBoard directory (default runs/<name>)")
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--time-limit", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--cpu-limit", type=float, default=None,
                   help="stop after this many seconds of this process's CPU time (one core; a shared machine's "
                        "wall time overstates it)")
    p.add_argument("--second-order", action="store_true", help="meta-sac: second-order MAML (torch.func)")
    p.add_argument("--meta", choices=("cavia", "maml"), default=None,
                   help="meta-sac's inner loop: a context vector (cavia, vlc/alloc/cavia.py; the default on the "
                        "field profile) or all parameters (maml, the physical models')")
    p.add_argument("--inner-steps", type=int, default=None, help="meta-sac cavia: inner steps k (default 5)")
    p.add_argument("--context-dim", type=int, default=None, help="meta-sac cavia: context size (default 8)")
    p.add_argument("--warm-start", choices=("orbit", "greedy", "orbit-wind", "none"), default=None,
                   help="demonstrator the actor is cloned from before RL (default: orbit, on the field profile "
                        "orbit-wind, the circle looked up from the wind estimate; smoke: none)")
    p.add_argument("--bc-weight", type=float, default=None,
                   help="trust region around the warm-start clone in the actor loss (default 4.0; 0: none)")
    p.add_argument("--trust-region", choices=("every-context", "unadapted"), default=None,
                   help="meta-sac cavia: hold the actor to its clone at every context (default) or only "
                        "unadapted (phi = 0), so that the adapted policy may leave it")
    p.add_argument("--actor-lr", type=float, default=None,
                   help="actor learning rate (default 3e-5 with the warm start: a slow drift from the clone)")
    p.add_argument("--updates-per-step", type=int, default=None,
                   help="gradient (meta-)updates per batched env step (default: the algorithm's)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 or 2 on a shared machine)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines instead)")


def uses_cavia(args: argparse.Namespace) -> bool:
    """Whether meta-sac runs the context inner loop (--meta; default: on the field profile)."""
    return args.algo == "meta-sac" and (args.meta == "cavia" or (args.meta is None and args.profile.startswith("field")))


def _cavia_config(args: argparse.Namespace, common: dict[str, Any]) -> Any:
    from vlc.alloc.cavia import CaviaConfig

    extra: dict[str, Any] = {}
    if args.inner_steps is not None:
        extra["inner_steps"] = args.inner_steps
    if args.context_dim is not None:
        extra["context_dim"] = args.context_dim
    if args.profile == "field-ambient":  # the receivers' feedback reaches the context (docs/field_ambient.md)
        extra["feedback"] = True
    if getattr(args, "trust_region", None) is not None:
        extra["trust_region"] = args.trust_region
    if args.preset == "smoke":
        return CaviaConfig(n_tasks=8, meta_batch=4, support_size=32, query_size=32, generations=4,
                           updates_per_step=1, **common, **extra)
    return CaviaConfig(**common, **extra)


def _configs(args: argparse.Namespace) -> tuple[Any, int, int, int]:
    """(config, steps, eval_every, eval_tasks) for the algorithm and preset."""
    from vlc.alloc.meta_sac import MetaSACConfig
    from vlc.alloc.sac import SACConfig

    if args.profile.startswith("field") and args.action_mode is None:
        args.action_mode = "orbit-residual"  # the field models act in the orbit demonstrator's terms

    mode: Any = args.action_mode or "structured"
    if args.preset == "smoke":
        common: dict[str, Any] = {"hidden": (64, 64), "batch_size": 128, "learning_starts": 512, "action_mode": mode,
                  "buffer_size": 50_000}
        cfg: Any = (SACConfig(n_envs=32, updates_per_step=1, **common) if args.algo == "sac" else
                    _cavia_config(args, common) if uses_cavia(args) else
                    MetaSACConfig(n_tasks=8, envs_per_task=4, meta_batch=4, support_size=64, query_size=64,
                                  updates_per_step=1, first_order=not args.second_order, **common))
        steps, every, n_eval = 20_000, 10_000, 8
    else:
        # warm start from the orbit demonstrator, wider networks, critic-only updates first
        default_demo = "orbit-wind" if args.profile.startswith("field") else "orbit"
        common = {"action_mode": mode, "hidden": (128, 128), "warm_start": args.warm_start or default_demo,
                  "actor_delay": 800 if args.algo == "sac" else 300, "learning_starts": 2_048, "actor_lr": 3e-5,
                  "bc_weight": 4.0 if args.bc_weight is None else args.bc_weight,
                  "updates_per_step": 8 if args.algo == "sac" else 2}  # a meta-update is 8 tasks x 64 samples
        if args.updates_per_step is not None:
            common["updates_per_step"] = args.updates_per_step
        if args.actor_lr is not None:
            common["actor_lr"] = args.actor_lr
        cfg = (SACConfig(**common) if args.algo == "sac" else _cavia_config(args, common) if uses_cavia(args) else
               MetaSACConfig(first_order=not args.second_order, **common))
        steps, every, n_eval = 600_000, 60_000, 32
    if args.warm_start is not None and args.preset == "smoke":
        cfg = dataclasses.replace(cfg, warm_start=args.warm_start)
    return cfg, args.steps or steps, args.eval_every or every, args.eval_tasks or n_eval


def _cavia_trainer(params: Any, cfg: Any, seed: int) -> Any:
    from vlc.alloc.cavia import CaviaTrainer, warm_start_context
    from vlc.env import BatchedUavVlcEnv, sample_tasks

    return CaviaTrainer(cfg, lambda n, s: BatchedUavVlcEnv(params, n, action_mode=cfg.action_mode, seed=s),
                        lambda rng, n: sample_tasks(rng, params, n), params.flight.n_slots, seed=seed,
                        warm=lambda agent: warm_start_context(agent, params, cfg, seed))


def validation_tasks(params: Any, n: int) -> list[Any]:
    """Tasks used only to select the best snapshot of a run (not for reporting)."""
    import numpy as np

    from vlc.env import sample_task

    rng = np.random.default_rng(VAL_SEED)
    return [sample_task(rng, params) for _ in range(n)]


def heldout_tasks(params: Any, n: int) -> list[Any]:
    """The ``n`` held-out evaluation tasks (a fixed seed stream no training run uses)."""
    import numpy as np

    from vlc.env import sample_task

    rng = np.random.default_rng(EVAL_SEED)
    return [sample_task(rng, params) for _ in range(n)]


def run(args: argparse.Namespace, command: str | None = None) -> int:
    """``uav-vlc train``: one run, or a sweep (:mod:`vlc.experiments.sweeps`) when several
    ``--leds`` or ``--seed`` values, ``--workers`` or ``--ray`` are given. ``command``: the
    command line recorded in the policy's record (default: this process's)."""
    leds = args.leds if isinstance(args.leds, list) else [args.leds] if args.leds is not None else None
    seeds = args.seed if isinstance(args.seed, list) else [args.seed]
    if (len(leds or []) > 1 or len(seeds) > 1 or getattr(args, "workers", None) is not None
            or getattr(args, "ray", None) is not None):
        from vlc.experiments.sweeps import run_train_sweep

        args.leds, args.seed = leds, seeds
        return run_train_sweep(args)
    args.leds, args.seed = (leds[0] if leds else None), seeds[0]
    return _run_one(args, command)


def _run_one(args: argparse.Namespace, command: str | None) -> int:
    import torch
    from tqdm import tqdm

    from vlc._backend import tune_allocator_for_batches
    from vlc.alloc.meta_sac import MetaSACTrainer, evaluate_on_tasks
    from vlc.alloc.policy import model_path, save_policy
    from vlc.alloc.sac import SACTrainer
    from vlc.params import profile

    torch.set_num_threads(max(1, int(args.threads)))
    tune_allocator_for_batches()
    try:
        params = profile(args.profile)
        if args.leds is not None:
            params = params.with_(led={"n_leds": args.leds})
        if args.users is not None:
            params = params.with_(comm={"n_users": args.users})
        cfg, steps, eval_every, n_eval = _configs(args)
        if steps < 1 or eval_every < 1 or n_eval < 1:
            raise ValueError(f"--steps, --eval-every and --eval-tasks must be >= 1, got {steps}, {eval_every}, {n_eval}")
    except ValueError as exc:
        print(f"uav-vlc train: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out or model_path(args.algo, params)
    name = out.stem
    ckpt = args.checkpoint or Path("runs") / name / "checkpoint.pt"
    curve_path = out.with_suffix(".json")
    cavia = uses_cavia(args)
    if cavia:
        trainer: Any = _cavia_trainer(params, cfg, args.seed)
    else:
        trainer = SACTrainer(params, cfg, args.seed) if args.algo == "sac" else MetaSACTrainer(params, cfg, args.seed)
    curve: list[dict[str, float]] = []
    best: dict[str, Any] = {}
    wall0 = cpu0 = 0.0
    if args.resume and ckpt.is_file():
        blob = torch.load(ckpt, map_location="cpu", weights_only=False)
        if blob.get("algo") != args.algo or blob.get("params") != params.to_dict():
            raise ValueError(f"{ckpt} is a checkpoint of another run ({blob.get('algo')}, other parameters); "
                             "delete it or drop --resume")
        trainer.load_state_dict(blob["trainer"])
        curve, wall0 = list(blob.get("curve", [])), float(blob.get("wall_s", 0.0))
        cpu0 = float(blob.get("cpu_s", 0.0))
        best = dict(blob.get("best", {}))
        log.info("resumed %s at %d slot-steps", ckpt, trainer.env_steps)
        print(f"resumed from {ckpt} at {trainer.env_steps} slot-steps", file=sys.stderr)
    writer = None
    if not args.no_tensorboard:
        from torch.utils.tensorboard import SummaryWriter
        writer = SummaryWriter(str(args.logdir or Path("runs") / name / "tb"))
    eval_tasks = heldout_tasks(params, n_eval)
    val_tasks = validation_tasks(params, max(4, n_eval // 2))
    if command is None:
        command = "uav-vlc train " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["train"] else " ".join(sys.argv)

    sac_agent = trainer.agent.sac if cavia else trainer.agent

    def evaluate() -> dict[str, float]:
        if cavia:  # two sorties: the unadapted policy and the one adapted on sortie 1 (the objective)
            from vlc.alloc.cavia import evaluate_context

            both = evaluate_context(trainer.agent, params, eval_tasks, cfg.action_mode, cfg.inner_steps, seed=EVAL_SEED)
            ev = {**both["adapted"], **{f"{k}_k0": v for k, v in both["k0"].items()}}
            val = float(evaluate_context(trainer.agent, params, val_tasks, cfg.action_mode, cfg.inner_steps,
                                         seed=VAL_SEED)["adapted"]["return"].mean())
        else:
            ev = evaluate_on_tasks(trainer.policy_actor(), params, eval_tasks, cfg.action_mode, seed=EVAL_SEED)
            val = float(evaluate_on_tasks(trainer.policy_actor(), params, val_tasks, cfg.action_mode,
                                          seed=VAL_SEED)["return"].mean())
        row = {"env_steps": trainer.env_steps, "episodes": trainer.episodes, "updates": trainer.updates,
               "wall_s": wall0 + time.perf_counter() - t0, "cpu_s": cpu0 + time.process_time() - c0,
               **{k: float(v.mean()) for k, v in ev.items()},
               "val_return": val}
        curve.append(row)
        if not best or val > best["val_return"]:  # snapshot selected on validation tasks only
            best.update(val_return=val, row=row, actor=copy.deepcopy(trainer.policy_actor().state_dict()),
                        critic=copy.deepcopy(sac_agent.critic.state_dict()),
                        log_alpha=sac_agent.log_alpha.item())
            if cavia:
                best.update(reward_model=copy.deepcopy(trainer.agent.reward_model.state_dict()),
                            log_beta=trainer.agent.log_beta.detach().clone())
        if writer:
            for k in ("return", "feasible", "power_w", "ee"):
                writer.add_scalar(f"eval/{k}", row[k], trainer.env_steps)
        return row

    def save(final: bool) -> None:
        blob = {"algo": args.algo, "params": params.to_dict(), "trainer": trainer.state_dict(), "curve": curve,
                "wall_s": wall0 + time.perf_counter() - t0, "cpu_s": cpu0 + time.process_time() - c0,
                "config": dataclasses.asdict(cfg), "best": best}
        tmp = ckpt.with_suffix(".tmp")
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        torch.save(blob, tmp)
        tmp.replace(ckpt)
        info = {"command": command, "seed": args.seed, "env_steps": trainer.env_steps, "warm_start": trainer.warm_stats,
                "updates": trainer.updates, "wall_s": round(blob["wall_s"], 1), "cpu_s": round(blob["cpu_s"], 1),
                "final": final,
                "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
                "eval": best["row"] if best else (curve[-1] if curve else None),
                "selected": "best validation return" if best else "last"}
        actor, critic, log_alpha = trainer.policy_actor(), sac_agent.critic, sac_agent.log_alpha.item()
        ctx: dict[str, Any] = {}
        if cavia:
            ctx = {"context": [0.0] * cfg.context_dim,
                   "extra": {"reward_model": best.get("reward_model", trainer.agent.reward_model.state_dict()),
                             "log_beta": best.get("log_beta", trainer.agent.log_beta.detach().clone()),
                             "cavia": {k: (list(v) if isinstance(v, tuple) else v)
                                       for k, v in dataclasses.asdict(cfg).items()}}}
        if best:  # the policy file is the snapshot with the best validation return
            actor, critic = copy.deepcopy(actor), copy.deepcopy(critic)
            actor.load_state_dict(best["actor"])
            critic.load_state_dict(best["critic"])
            log_alpha = best["log_alpha"]
        save_policy(out, actor, params, algo=args.algo, action_mode=cfg.action_mode,
                    hidden=cfg.hidden, info=info, critic=critic, log_alpha=log_alpha,
                    reference=sac_agent.reference, **ctx)
        curve_path.write_text(json.dumps({"info": info, "curve": curve}, indent=1))

    def on_sigterm(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # a kill stops as cleanly as Ctrl-C

    import signal
    import threading

    main_thread = threading.current_thread() is threading.main_thread()  # a worker may run us elsewhere
    previous = signal.signal(signal.SIGTERM, on_sigterm) if main_thread else None
    t0, c0 = time.perf_counter(), time.process_time()
    trainer.ensure_warm()  # the clone is the first snapshot evaluated (step 0)
    if trainer.warm_stats:
        log.info("warm start from %s: clone MSE %.4f", cfg.warm_start, trainer.warm_stats["mse_after"])
    last_ckpt = t0
    next_eval = (trainer.env_steps // eval_every) * eval_every if curve else 0
    bar = tqdm(total=steps, initial=min(trainer.env_steps, steps), unit="step", unit_scale=True,
               disable=args.no_progress, dynamic_ncols=True, desc=name)
    status = 0
    try:
        while trainer.env_steps < steps:
            if trainer.env_steps >= next_eval:
                row = evaluate()
                next_eval += eval_every
                if args.no_progress:
                    print(f"{name}: {trainer.env_steps} steps eval return {row['return']:.2f} "
                          f"feasible {row['feasible']:.3f} power {row['power_w']:.1f} W ee {row['ee']:.4f}", flush=True)
            before = trainer.env_steps
            s = trainer.iteration()
            bar.update(min(trainer.env_steps, steps) - min(before, steps))
            if "train/return" in s:
                if writer:
                    for k, v in s.items():
                        writer.add_scalar(k, v, trainer.env_steps)
                bar.set_postfix_str(f"return {s['train/return']:.1f} feasible {s['train/feasible']:.2f} "
                                    f"power {s['train/power_w']:.0f} W", refresh=False)
            now = time.perf_counter()
            if now - last_ckpt >= args.checkpoint_every:
                save(final=False)
                last_ckpt = now
            if args.time_limit is not None and now - t0 >= args.time_limit:
                log.warning("time limit %.0f s reached at %d slot-steps", args.time_limit, trainer.env_steps)
                break
            if args.cpu_limit is not None and cpu0 + time.process_time() - c0 >= args.cpu_limit:
                log.warning("CPU limit %.0f s reached at %d slot-steps", args.cpu_limit, trainer.env_steps)
                break
        evaluate()
        save(final=True)
    except KeyboardInterrupt:
        save(final=False)
        print(f"\ninterrupted at {trainer.env_steps} slot-steps; checkpoint {ckpt}, policy {out} "
              "(resume with --resume)", file=sys.stderr)
        status = 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        bar.close()
        if writer:
            writer.close()
    if status == 0:
        last = best["row"] if best else curve[-1]
        print(f"{out}: {trainer.env_steps} slot-steps, {trainer.updates} updates, "
              f"{wall0 + time.perf_counter() - t0:.0f} s; selected snapshot at {last['env_steps']} slot-steps: "
              f"held-out return {last['return']:.2f}, "
              f"feasible {last['feasible']:.3f}, power {last['power_w']:.1f} W, EE {last['ee']:.4f}")
    return status
