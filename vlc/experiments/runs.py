"""The runs of a reproduction: what each one is (its configuration and cache key), how it
executes in a worker, and the plan of every evaluation of a preset."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vlc.experiments.presets import LEARNED, Preset, preset_params, sweep_values
from vlc.params import SystemParams, profile

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
# the experiment modules whose code changes the numbers of a run (the others only lay them out)
EXPERIMENT_FILES = ("evaluate.py", "stats.py")
ALLOC_FILES: dict[str, tuple[str, ...]] = {
    "greedy": ("baselines.py",), "random": ("baselines.py",), "oracle": ("oracle",), "ppo": ("ppo.py",)}
LEARNED_FILES = ("policy.py", "sac.py", "meta_sac.py", "common.py")


def _digest_files(paths: Sequence[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode())
        h.update(p.read_bytes() if p.exists() else b"<missing>")
    return h.hexdigest()[:16]


def _python_files(path: Path) -> list[Path]:
    return sorted(path.rglob("*.py")) if path.is_dir() else [path]


@functools.cache
def code_digest(policy: str) -> str:
    """Content hash of the physics and the environment (every module of ``vlc/`` outside
    ``alloc/``, ``experiments/`` and ``models/``, packages included), the evaluation and the
    allocator's code: a change in any of them invalidates cached results. Taken once per
    process (a run uses the code it started with)."""
    vlc_dir = REPO_ROOT / "vlc"
    files = [f for f in sorted(vlc_dir.rglob("*.py"))
             if f.relative_to(vlc_dir).parts[0] not in ("alloc", "experiments", "models")]
    files += [vlc_dir / "experiments" / f for f in EXPERIMENT_FILES]
    files += [vlc_dir / "alloc" / "types.py"]
    for name in ALLOC_FILES.get(policy, LEARNED_FILES):
        files += _python_files(vlc_dir / "alloc" / name)
    return _digest_files([f for f in files if "__pycache__" not in f.parts])


def committed_model(algo: str, params: SystemParams, models_dir: Path | None = None) -> Path | None:
    """The committed model file of ``algo`` ("meta-sac"/"sac"/"ppo") for params' profile, N and K,
    in ``models_dir`` (default: the package's ``vlc/models``)."""

    found = committed_models(algo, params, models_dir)
    return found[0] if found else None


def committed_models(algo: str, params: SystemParams, models_dir: Path | None = None) -> list[Path]:
    """Every committed model of ``algo`` for params' profile, N and K: ``<algo>_<stem>.pt`` and
    one ``<algo>_<stem>_s<seed>.pt`` per further training seed (the seed level of the
    hierarchical intervals; PPO: ``.zip``); empty when there is none. The seed files are in
    the repository, not in the wheel (which has the default copies only): from an
    installed wheel this finds the default file alone."""
    import re

    from vlc.alloc.policy import MODELS_DIR

    base = MODELS_DIR if models_dir is None else Path(models_dir)
    stem = f"{params.name}_n{params.led.n_leds}_k{params.comm.n_users}"
    for name in (algo.replace("-", "_"), algo, algo.replace("-", "")):
        for ext in ((".zip",) if algo == "ppo" else (".pt", ".pth")):
            first = base / f"{name}_{stem}{ext}"
            seeds = sorted((p for p in base.glob(f"{name}_{stem}_s*{ext}")
                            if re.fullmatch(rf"{re.escape(name)}_{re.escape(stem)}_s\d+{re.escape(ext)}", p.name)),
                           key=lambda p: int(p.stem.rsplit("_s", 1)[1]))
            # the default file is a copy of one seed's (vlc/models/README.md): one seed, once
            if first.exists() and not any(p.read_bytes() == first.read_bytes() for p in seeds):
                seeds = [first, *seeds]
            found = seeds
            if found:
                return found
    return []


def model_history(model_path: Path | None) -> list[dict[str, float]] | None:
    """Training curve stored beside a committed model (``<model>.json``, written by
    ``uav-vlc train``: ``{"curve": [{"episodes", "power_w", ...}]}``), as a list of
    ``{"episodes": e, "p_tot_w": P, ...}``; None when there is none."""
    if model_path is None:
        return None
    meta = model_path.with_suffix(".json")
    if not meta.exists():
        return None
    try:
        blob = json.loads(meta.read_text())
    except ValueError as exc:
        log.warning("unreadable training curve %s: %s", meta, exc)
        return None
    curve = blob.get("curve") if isinstance(blob, dict) else None
    if not isinstance(curve, list):
        return None
    out: list[dict[str, float]] = []
    for row in curve:
        if not isinstance(row, dict):
            continue
        power = row.get("p_tot_w", row.get("power_w"))
        if isinstance(power, int | float) and math.isfinite(power):
            out.append({"episodes": float(row.get("episodes", len(out) + 1)), "p_tot_w": float(power),
                        **{k: float(v) for k, v in row.items()
                           if k in ("env_steps", "feasible", "ee", "return") and isinstance(v, int | float)}})
    return out or None


class _ListHandler(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def _collected_warnings() -> Iterator[list[str]]:
    """Warnings of the ``vlc`` loggers during the block, returned instead of printed (a
    worker's stderr would cut through the progress bar; the command summarises them)."""
    from vlc.alloc import policy

    logger = logging.getLogger("vlc")
    handler = _ListHandler()
    # each run reports its own mismatch: the loader's once-per-process memory would make the
    # count depend on which worker process ran which run
    policy._warned_params.clear()
    old = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield handler.messages
    finally:
        logger.removeHandler(handler)
        logger.propagate = old


def execute(config: dict[str, Any]) -> dict[str, Any]:
    """One run (in a worker process): ``train_ppo`` or ``eval``. Returns a JSON-able dict."""
    import time

    import torch

    from vlc.params import SystemParams as _SP

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    params = _SP.from_dict(config["params"])
    kind = config["kind"]
    if kind == "train_ppo":
        import tempfile

        from vlc.alloc.ppo import PPOConfig, train_ppo

        ppo = dict(config["ppo"])
        ppo["hidden"] = tuple(ppo.get("hidden", (256, 256)))
        name = str(config["name"])
        with tempfile.TemporaryDirectory(prefix="uav-vlc-ppo-") as tmp:
            # trained on this worker's disk, returned as bytes: the command writes the files
            base = Path(tmp) / name
            _, hist = train_ppo(params, int(config["steps"]), seed=int(config["seed"]),
                                cfg=PPOConfig(**ppo), out_path=base)
            files = {f"{name}{ext}": base.with_suffix(ext).read_bytes() for ext in (".zip", ".json")}
        return {"name": name, "history": hist, "wall_s": time.perf_counter() - t0, "artefacts": files}
    if kind == "eval":
        from vlc.experiments.evaluate import evaluate

        with _collected_warnings() as warned:
            res = evaluate(config["policy"], params, int(config["tasks"]), int(config["seed"]),
                           clock=time.perf_counter, oracle_kwargs=config.get("oracle_kwargs") or None)
        out = res.to_dict()
        out["policy"] = config["label"]
        out["wall_s"] = time.perf_counter() - t0
        out["warnings"] = warned
        return out
    raise ValueError(f"unknown run kind {kind!r}")


@dataclass
class EvalJob:
    profile: str
    label: str  # policy name in tables ("ppo" even when the spec is a file)
    spec: str  # what make_allocator gets
    params: SystemParams
    tasks: int
    seed: int
    group: str  # "table", "users", "p_max", "r_min", "pin"
    x: float | None = None
    digest: str = ""
    oracle_kwargs: dict[str, Any] = field(default_factory=dict)
    model_index: int = 0  # which training seed's model (0: the first) for learned policies

    def config(self) -> dict[str, Any]:
        return {"kind": "eval", "policy": self.spec, "label": self.label,
                "params": self.params.to_dict(), "tasks": self.tasks, "seed": self.seed,
                "code": code_digest(self.label), "model": self.digest,
                "oracle_kwargs": self.oracle_kwargs if self.label == "oracle" else {}}


def model_inputs(config: dict[str, Any]) -> list[str]:
    """The files an evaluation run reads: its model file and the metadata beside it (what a
    Ray worker gets shipped, :func:`vlc.experiments.cache.run_all`)."""
    spec = config.get("policy")
    if not isinstance(spec, str) or not Path(spec).is_file():
        return []
    meta = Path(spec).with_suffix(".json")
    return [spec] + ([str(meta)] if meta.is_file() else [])


def _learned_specs(label: str, params: SystemParams, ppo_models: dict[tuple[str, int], list[str]],
                   models_dir: Path | None = None) -> list[tuple[str, str]]:
    """(spec, digest) of every model (one per training seed) of a learned policy for params;
    empty when no model exists."""
    from vlc.experiments.cache import file_digest

    if label == "ppo":
        paths = [p for p in ppo_models.get((params.name, params.led.n_leds), []) if Path(p).exists()]
        return [(p, file_digest(p)) for p in paths]
    # the file itself, so digest and weights agree
    return [(str(m), file_digest(m)) for m in committed_models(label, params, models_dir)]


def plan_evals(preset: Preset, ppo_models: dict[tuple[str, int], list[str]],
               models_dir: Path | None = None) -> tuple[list[EvalJob], list[str]]:
    """Every evaluation run of the preset, and notes on the ones that cannot run."""
    jobs: list[EvalJob] = []
    notes: list[str] = []

    def add(prof: str, label: str, params: SystemParams, group: str, x: float | None) -> None:
        if label == "oracle" and group != "table":
            tasks = preset.oracle_sweep_tasks
        elif label == "oracle":
            tasks = preset.oracle_tasks_by_profile.get(prof, preset.oracle_tasks)
        elif group == "pin":
            tasks = preset.pin_tasks
        else:
            tasks = preset.tasks if group == "table" else preset.sweep_tasks
        if label in (*LEARNED, "ppo"):
            found = _learned_specs(label, params, ppo_models, models_dir)
            if not found:
                notes.append(f"{prof}: no {label} model for N={params.led.n_leds}, K={params.comm.n_users}"
                             f" ({group}{'' if x is None else f' = {x:g}'})")
                return
        else:
            found = [(label, "")]
        okw = dict(preset.oracle_kwargs.get(prof, {})) if label == "oracle" else {}
        if group == "pin":
            found = found[:1]  # one model: the pin is a recomputation check, not a statistic
        for i, (spec, digest) in enumerate(found):
            jobs.append(EvalJob(prof, label, spec, params, tasks, preset.seed, group, x, digest, okw, i))

    for prof in preset.profiles:
        for n in preset.leds:
            for label in preset.table_policies:
                add(prof, label, preset_params(prof, preset, n_leds=n), "table", None)
        sweep_pol = [p for p in preset.sweep_policies if p != "oracle"
                     or (preset.oracle_in_sweeps and prof in preset.oracle_sweep_profiles)]
        for which, key in (("users", "n_users"), ("p_max", "p_max_w"), ("r_min", "r_min_bit_s_hz")):
            for x in sweep_values(prof, preset, which):
                for n in preset.leds:
                    value: Any = int(x) if which == "users" else x
                    params = preset_params(prof, preset, n_leds=n, **{key: value})
                    for label in sweep_pol:
                        if label in (*LEARNED, "ppo") and which == "users" and int(x) != profile(prof).comm.n_users:
                            continue  # the policy's input size is fixed by its K
                        if label == "oracle" and which == "users" and int(x) > preset.oracle_users_max:
                            if n == preset.leds[0]:
                                notes.append(f"{prof}: no oracle at K={int(x)} (users sweep; above "
                                             f"{preset.oracle_users_max} its hover search takes seconds per slot)")
                            continue
                        add(prof, label, params, which, x)
    for prof, label, n in preset.pins:
        if prof in preset.profiles:
            add(prof, label, preset_params(prof, preset, n_leds=n), "pin", None)
    return jobs, notes
