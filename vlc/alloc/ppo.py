"""PPO baseline: Stable-Baselines3's PPO trained on the project's MDP (``UavVlc-v0``).

Why SB3 and not our own: PPO is a comparison here (the paper's Table I row "PPO [HD-1]"),
and a weak baseline must not be weak because of a bug in it. SB3's PPO is a widely used,
tested reference implementation (clipped surrogate, GAE, value clipping off, advantage
normalisation); we only supply the environment and the decoding of its action into an
:class:`~vlc.alloc.types.Allocation`. Everything the learned allocators see and do is the
same: observation :func:`vlc.env.encode_observation`, action :func:`vlc.env.decode_action`
(``action_mode`` as for the committed SAC models, default ``"common-beam"``), reward (erratum E2), the velocity
projection and the scoring by :func:`vlc.system.evaluate_slot`.

Training runs on :class:`BatchedVecEnv`, an SB3 ``VecEnv`` over
:class:`vlc.env.BatchedUavVlcEnv` (all missions step together in torch, new tasks are drawn
when the synchronous missions end). SB3 samples actions from the process-global torch
generator and ``PPO(seed=...)`` seeds the global generators; :func:`train_ppo` saves and
restores the global numpy/torch/random states around training so callers are unaffected.

Files: ``<name>.zip`` (SB3's format) and ``<name>.json`` beside it (profile, N, K, action
mode, the parameters, the training history with the mean P_tot per episode batch, the
held-out and validation returns of the trained policy). Committed models: one file per
training seed, ``vlc/models/ppo_<profile>_n<N>_k<K>_s<seed>.zip``, and the default
``ppo_<profile>_n<N>_k<K>.zip``, a copy of the seed with the best validation return (as for
SAC; ``python benchmarks/bench_train.py models``). A run's budget is wall time
(``time_limit_s``), like the SAC runs' ``--time-limit``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import random
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlc.alloc.types import Allocation, Observation
from vlc.params import SystemParams

log = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"  # package data: vlc/models


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (SB3's defaults, except n_steps and batch_size sized for the env batch)."""

    n_envs: int = 16  # missions stepped together
    n_steps: int = 128  # slots per env per rollout (rollout = n_envs * n_steps transitions)
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    hidden: tuple[int, ...] = (64, 64)  # SB3's default MlpPolicy for PPO
    action_mode: str = "common-beam"  # as the committed SAC / Meta-SAC models

    def __post_init__(self) -> None:
        from vlc.env.spaces import ACTION_MODES

        if self.n_envs < 1 or self.n_steps < 2 or self.batch_size < 2:
            raise ValueError(f"PPOConfig sizes must be positive, got {self}")
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"PPOConfig.action_mode must be one of {ACTION_MODES}, got {self.action_mode!r}")


def committed_path(params: SystemParams) -> Path:
    """models/ppo_<profile>_n<N>_k<K>.zip for these parameters."""
    return MODELS_DIR / f"ppo_{params.name}_n{params.led.n_leds}_k{params.comm.n_users}.zip"


@contextlib.contextmanager
def _isolated_global_rng() -> Iterator[None]:
    import torch

    states = (random.getstate(), np.random.get_state(), torch.get_rng_state())
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])


def _vec_env_class() -> type:
    """BatchedVecEnv, built lazily so that importing this module needs no SB3."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    from vlc.env import BatchedUavVlcEnv

    class BatchedVecEnv(VecEnv):
        """SB3 VecEnv over BatchedUavVlcEnv; records per-batch episode statistics."""

        render_mode = None

        def __init__(self, params: SystemParams, n_envs: int, action_mode: str, seed: int) -> None:
            self.benv = BatchedUavVlcEnv(params, n_envs, action_mode=action_mode,  # type: ignore[arg-type]
                                         dtype=torch.float32, seed=seed)
            obs_space = gym.spaces.Box(-5.0, 5.0, (self.benv.obs_dim,), np.float32)
            act_space = gym.spaces.Box(-1.0, 1.0, (self.benv.act_dim,), np.float32)
            super().__init__(n_envs, obs_space, act_space)
            self._actions: np.ndarray | None = None
            self.history: list[dict[str, float]] = []
            self._reset_acc()

        def _reset_acc(self) -> None:
            n = self.num_envs
            self._ret = np.zeros(n)
            self._ptot = np.zeros(n)
            self._feas = np.zeros(n)
            self._slots = 0

        def _obs(self, obs: torch.Tensor) -> np.ndarray:
            return np.clip(obs.numpy(), -5.0, 5.0).astype(np.float32)

        def reset(self) -> np.ndarray:
            self._reset_acc()
            return self._obs(self.benv.reset())

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=np.float32)

        def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
            assert self._actions is not None
            obs, r, done, info = self.benv.step(torch.as_tensor(self._actions))
            m = info["metrics"]
            rew = r.numpy().astype(np.float32)
            self._ret += rew
            self._ptot += m.p_tot_w.numpy()
            self._feas += m.feasible.numpy()
            self._slots += 1
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            dones = done.numpy().astype(bool)
            obs_np = self._obs(obs)
            if dones.all():
                for i in range(self.num_envs):
                    infos[i]["terminal_observation"] = obs_np[i]
                    infos[i]["episode"] = {"r": float(self._ret[i]), "l": self._slots}
                self.history.append({
                    "episodes": float((len(self.history) + 1) * self.num_envs),
                    "p_tot_w": float(self._ptot.mean() / self._slots),
                    "return": float(self._ret.mean()),
                    "feasible": float(self._feas.mean() / self._slots),
                })
                self._reset_acc()
                obs_np = self._obs(self.benv.reset())
            return obs_np, rew, dones, infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(self, attr_name)] * len(self._idx(indices))

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
            return [getattr(self, method_name)(*args, **kwargs) for _ in self._idx(indices)]

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            return [False] * len(self._idx(indices))

        def _idx(self, indices: Any) -> list[int]:
            if indices is None:
                return list(range(self.num_envs))
            return [indices] if isinstance(indices, int) else list(indices)

    return BatchedVecEnv


class PPOAllocator:
    """A trained SB3 PPO policy behind ``decide(Observation) -> Allocation`` (deterministic)."""

    name = "ppo"

    def __init__(self, model: Any, params: SystemParams, action_mode: str | None = None) -> None:
        from vlc.env import EnvConstants, action_dim, observation_dim

        self.model = model
        self.params = params
        self._c = EnvConstants.from_params(params)
        n_obs = int(model.observation_space.shape[0])
        n_act = int(model.action_space.shape[0])
        if n_obs != observation_dim(params):
            raise ValueError(f"PPO model expects {n_obs} inputs; params give K={self._c.n_users}, "
                             f"N={self._c.n_leds} ({observation_dim(params)} inputs)")
        # structured and common-beam have the same size: the file's metadata names the mode
        modes = [m for m in ("structured", "full", "common-beam") if action_dim(params, m) == n_act]  # type: ignore[arg-type]
        if action_mode is None:
            if not modes:
                raise ValueError(f"PPO model has {n_act} actions, which fits no action mode for these params")
            action_mode = modes[0]
        elif action_mode not in modes:
            raise ValueError(f"PPO model has {n_act} actions, not those of action mode {action_mode!r}")
        self.action_mode = action_mode

    def decide(self, observation: Observation) -> Allocation:
        import torch

        from vlc.env import allocation_from_action, observation_vector

        x = np.clip(observation_vector(observation, self.params, self._c), -5.0, 5.0)
        with torch.no_grad():
            action, _ = self.model.predict(x, deterministic=True)
        return allocation_from_action(np.asarray(action, dtype=np.float32), observation, self._c,
                                      self.action_mode, source=self.name)  # type: ignore[arg-type]


class _MeanActor:
    """The deterministic PPO policy as ``act_mean(obs [B, O]) -> actions [B, D]`` (what
    :func:`vlc.alloc.meta_sac.evaluate_on_tasks` flies), observations clipped as in training."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def act_mean(self, obs: Any) -> Any:
        import torch

        x = np.clip(obs.numpy(), -5.0, 5.0).astype(np.float32)
        with torch.no_grad():
            action, _ = self.model.predict(x, deterministic=True)
        return torch.as_tensor(np.asarray(action, dtype=np.float32))


def policy_scores(model: Any, params: SystemParams, action_mode: str) -> dict[str, float]:
    """The deterministic policy on the held-out tasks of ``uav-vlc train`` (32, slot means:
    return, feasible, power_w, ee) and its return on the validation tasks (``val_return``, 16):
    the numbers vlc/models/README.md records for every SAC file, so PPO's rows compare."""
    from vlc.alloc.meta_sac import evaluate_on_tasks
    from vlc.alloc.train import EVAL_SEED, VAL_SEED, heldout_tasks, validation_tasks

    actor: Any = _MeanActor(model)
    ev = evaluate_on_tasks(actor, params, heldout_tasks(params, 32), action_mode, seed=EVAL_SEED)
    val = evaluate_on_tasks(actor, params, validation_tasks(params, 16), action_mode, seed=VAL_SEED)
    return {**{k: float(v.mean()) for k, v in ev.items()}, "val_return": float(val["return"].mean())}


def train_ppo(params: SystemParams, total_steps: int, *, seed: int = 0, cfg: PPOConfig | None = None,
              out_path: str | Path | None = None,
              on_progress: Callable[[int, int], None] | None = None,
              command: str = "", time_limit_s: float | None = None,
              clock: Callable[[], float] | None = None) -> tuple[PPOAllocator, list[dict[str, float]]]:
    """Train PPO for ``total_steps`` environment transitions (slots summed over envs), or
    until ``time_limit_s`` of ``clock`` time (default ``time.perf_counter``) have passed,
    checked after every transition batch (the budget of the committed models: wall time).

    Returns the allocator and the history (one entry per batch of n_envs episodes:
    ``episodes``, mean ``p_tot_w`` per slot, mean ``return``, ``feasible`` slot fraction).
    With ``out_path`` the model is saved as ``<out_path>.zip`` + ``.json`` (with the steps
    done, the wall time and :func:`policy_scores`).
    """
    import time

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    cfg = cfg or PPOConfig()
    rollout = cfg.n_envs * cfg.n_steps
    if total_steps < rollout:
        raise ValueError(f"total_steps={total_steps} is below one rollout ({rollout})")
    torch.set_num_threads(1)
    tick = clock or time.perf_counter
    t0 = tick()
    with _isolated_global_rng():
        env = _vec_env_class()(params, cfg.n_envs, cfg.action_mode, seed)
        model = PPO("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
                    n_epochs=cfg.n_epochs, learning_rate=cfg.learning_rate, gamma=cfg.gamma,
                    gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range, ent_coef=cfg.ent_coef,
                    policy_kwargs={"net_arch": list(cfg.hidden)}, seed=seed, device="cpu", verbose=0)

        class _Progress(BaseCallback):
            def _on_step(self) -> bool:
                if on_progress is not None and self.num_timesteps % rollout == 0:
                    on_progress(int(self.num_timesteps), int(total_steps))
                return time_limit_s is None or tick() - t0 < time_limit_s

        model.learn(total_timesteps=int(total_steps), callback=_Progress())
        steps_done = int(model.num_timesteps)
        wall = tick() - t0
        scores = policy_scores(model, params, cfg.action_mode) if out_path is not None else None
    history = list(env.history)
    alloc = PPOAllocator(model, params, cfg.action_mode)
    if out_path is not None:
        save_ppo(alloc, out_path, history=history, cfg=cfg, seed=seed, total_steps=steps_done,
                 command=command, extra={"wall_s": round(wall, 1), "time_limit_s": time_limit_s,
                                         "eval": scores})
    return alloc, history


def save_ppo(alloc: PPOAllocator, path: str | Path, *, history: list[dict[str, float]] | None = None,
             cfg: PPOConfig | None = None, seed: int | None = None, total_steps: int | None = None,
             command: str = "", extra: dict[str, Any] | None = None) -> Path:
    """Write ``<path>.zip`` (SB3) and ``<path>.json`` (metadata, history); returns the zip path."""
    p = Path(path)
    base = p.with_suffix("") if p.suffix == ".zip" else p
    base.parent.mkdir(parents=True, exist_ok=True)
    alloc.model.save(str(base))
    meta = {
        "algo": "ppo", "implementation": "stable-baselines3", "profile": alloc.params.name,
        "n_leds": alloc.params.led.n_leds, "n_users": alloc.params.comm.n_users,
        "action_mode": alloc.action_mode, "seed": seed, "total_steps": total_steps,
        "config": asdict(cfg) if cfg else None, "params": alloc.params.to_dict(),
        "command": command, **(extra or {}), "history": history or [],
    }
    base.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return base.with_suffix(".zip")


def load_ppo(spec: str | Path, params: SystemParams) -> PPOAllocator:
    """Load a PPO allocator: ``"ppo"`` (the committed model for params' profile, N, K) or a file.

    A model trained for another K or N is a one-line ``ValueError``.
    """
    from stable_baselines3 import PPO

    path = committed_path(params) if str(spec) == "ppo" else Path(spec)
    if path.suffix != ".zip":
        path = path.with_suffix(".zip")
    if not path.exists():
        raise FileNotFoundError(
            f"no PPO model at {path}; train one with `uav-vlc reproduce` or pass a .zip file")
    action_mode: str | None = None
    meta_path = path.with_suffix(".json")
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        action_mode = meta.get("action_mode")
        if (meta.get("n_leds"), meta.get("n_users")) != (params.led.n_leds, params.comm.n_users):
            raise ValueError(f"PPO model {path} is for N={meta.get('n_leds')}, K={meta.get('n_users')}; "
                             f"params have N={params.led.n_leds}, K={params.comm.n_users}")
    model = PPO.load(str(path), device="cpu")
    return PPOAllocator(model, params, action_mode)


def main(argv: list[str] | None = None) -> int:
    """``python -m vlc.alloc.ppo --profile P --leds N [--users K] --steps S --seed s [--out F]``:
    train one PPO model (default ``vlc/models/ppo_<profile>_n<N>_k<K>.zip``) with a progress bar."""
    import argparse
    import sys

    from tqdm import tqdm

    from vlc.params import profile

    ap = argparse.ArgumentParser(prog="python -m vlc.alloc.ppo", description=main.__doc__)
    ap.add_argument("--profile", default="physical")
    ap.add_argument("--leds", type=int, default=None)
    ap.add_argument("--users", type=int, default=None)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--time-limit", type=float, default=None, help="stop after this many seconds of wall time")
    ap.add_argument("--action-mode", default=PPOConfig.action_mode, help="full | structured | common-beam")
    args = ap.parse_args(argv)
    try:
        params = profile(args.profile)
        if args.leds is not None:
            params = params.with_(led={"n_leds": args.leds})
        if args.users is not None:
            params = params.with_(comm={"n_users": args.users})
        cfg = PPOConfig(action_mode=args.action_mode)
    except ValueError as exc:
        print(f"ppo: {exc}", file=sys.stderr)
        return 2
    out = args.out or committed_path(params)
    bar = tqdm(total=args.steps, unit="step", unit_scale=True, desc=out.stem)

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    command = "python -m vlc.alloc.ppo " + " ".join(sys.argv[1:] if argv is None else argv)
    train_ppo(params, args.steps, seed=args.seed, cfg=cfg, out_path=out, on_progress=progress, command=command,
              time_limit_s=args.time_limit)
    bar.close()
    print(f"wrote {out.with_suffix('.zip')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
