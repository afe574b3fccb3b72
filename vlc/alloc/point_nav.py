"""The 2-D point that navigates to a hidden goal (Finn et al. 2017, MAML, Sec. 5.3): a task
family where meta-learning is known to help, used to test the context inner loop
(:mod:`vlc.alloc.cavia`).

A task is a goal uniform in [-0.5, 0.5]^2; the point starts at the origin; an action in
[-1, 1]^2 moves it by 0.1 a per step; the reward is minus the distance to the goal; a
mission has ``horizon`` steps. The goal is not observed (the observation is the position
and the time to go), so a policy that does not know the task can only head for the middle;
one inner step on a mission's rewards can tell it where the goal is.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

STEP = 0.1


class PointNavEnv:
    """``n_envs`` point missions stepped together (torch, float32)."""

    def __init__(self, n_envs: int, horizon: int = 20, seed: int = 0) -> None:
        self.n_envs, self.horizon = int(n_envs), int(horizon)
        self.obs_dim, self.act_dim = 3, 2
        self.goals = torch.zeros(self.n_envs, 2)
        self.pos = torch.zeros(self.n_envs, 2)
        self.t = 0

    def _obs(self) -> torch.Tensor:
        left = torch.full((self.n_envs, 1), 1.0 - self.t / self.horizon)
        return torch.cat([self.pos, left], -1)

    def reset(self, tasks: list[Any]) -> torch.Tensor:
        self.goals = torch.as_tensor(np.asarray(tasks, dtype=np.float32).reshape(self.n_envs, 2))
        self.pos = torch.zeros(self.n_envs, 2)
        self.t = 0
        return self._obs()

    def step(self, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        self.pos = self.pos + STEP * act.clamp(-1.0, 1.0)
        self.t += 1
        r = -torch.linalg.vector_norm(self.pos - self.goals, dim=-1)
        done = torch.full((self.n_envs,), self.t >= self.horizon)
        return self._obs(), r, done, {}


def sample_goals(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [rng.uniform(-0.5, 0.5, 2) for _ in range(n)]


# ----------------------------------------------------------------------------- meta-training
def config(horizon: int = 20) -> Any:
    """The context Meta-SAC configuration of the point task (small networks, context of 2)."""
    from vlc.alloc.cavia import CaviaConfig

    return CaviaConfig(hidden=(64, 64), context_dim=2, n_tasks=32, task_missions=2, generations=16, meta_batch=16,
                       support_size=horizon, query_size=horizon, inner_steps=1, inner_lr=10.0, updates_per_step=1,
                       learning_starts=0, batch_size=64, init_alpha=0.05, gamma=0.9, actor_lr=1e-3, critic_lr=1e-3)


VAL_SEED = 4242  # validation goals: pick the snapshot (the tests use other goals)


def train(iterations: int, seed: int = 0, horizon: int = 20, every: int = 500) -> tuple[Any, dict[str, Any]]:
    """Meta-train on the point task; every ``every`` iterations the agent's return after one
    inner step on 40 validation goals is measured, and the best snapshot is returned with
    its record (the agent's state dict, the iteration, the validation returns at k = 0, 1)."""
    from vlc.alloc.cavia import CaviaTrainer

    tr = CaviaTrainer(config(horizon), lambda n, s: PointNavEnv(n, horizon, s), sample_goals, horizon, seed=seed)
    goals = sample_goals(np.random.default_rng(VAL_SEED), 40)
    best: dict[str, Any] = {}
    for it in range(1, iterations + 1):
        tr.iteration()
        if it % every == 0 or it == iterations:
            r = returns_after(tr.agent, goals, (0, 1), horizon=horizon, seed=VAL_SEED)
            val = float(r[1].mean())
            if not best or val > best["val_k1"]:
                best = {"iteration": it, "val_k1": val, "val_k0": float(r[0].mean()),
                        "state": copy.deepcopy(tr.agent.state_dict())}
    return tr, best


def returns_after(agent: Any, goals: list[np.ndarray], ks: tuple[int, ...], *, horizon: int = 20,
                  seed: int = 0, flip: bool = False) -> dict[int, np.ndarray]:
    """Per goal, the return of the deterministic policy after k inner steps on one earlier
    mission of the same goal flown by the stochastic unadapted policy (MAML's protocol);
    ``flip`` takes every inner step with the wrong sign (what the tests must catch)."""
    from vlc.alloc.cavia import adapt_context
    from vlc.alloc.common import Batch

    n = len(goals)
    env = PointNavEnv(n, horizon)
    torch.manual_seed(seed)
    obs = env.reset(goals)
    rows = []
    for _ in range(horizon):
        a = agent.act(obs, agent.zeros(n))
        nxt, r, d, _ = env.step(a)
        rows.append((obs, a, r, nxt, d.float()))
        obs = nxt
    data = Batch(*(torch.stack([row[j] for row in rows], 1) for j in range(5)))
    out = {}
    for k in ks:
        sign = -1.0 if flip else 1.0
        phi = torch.stack([sign * torch.as_tensor(adapt_context(agent, data.map(lambda x, i=i: x[i]), k, seed=i))
                           for i in range(n)]) if k > 0 else agent.zeros(n)
        obs = env.reset(goals)
        ret = torch.zeros(n)
        for _ in range(horizon):
            obs, r, _d, _ = env.step(agent.act(obs, phi, deterministic=True))
            ret += r
        out[k] = ret.numpy()
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m vlc.alloc.point_nav --iterations N --seed S --out FILE``: meta-train and save
    the agent (the committed test checkpoint, tests/vlc/alloc/data/)."""
    import argparse
    import time
    from pathlib import Path

    ap = argparse.ArgumentParser(description="meta-train context Meta-SAC on the 2-D point task")
    ap.add_argument("--iterations", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0, c0 = time.perf_counter(), time.process_time()
    _tr, best = train(args.iterations, args.seed)
    state = best["state"]
    blob = {"format": "uav-vlc-point-nav", "iterations": args.iterations, "seed": args.seed,
            "wall_s": round(time.perf_counter() - t0, 1), "cpu_s": round(time.process_time() - c0, 1),
            "selected": {k: v for k, v in best.items() if k != "state"},
            "command": f"python -m vlc.alloc.point_nav --iterations {args.iterations} --seed {args.seed} --out {args.out.name}",
            "agent": {"sac": {k: state["sac"][k] for k in ("actor", "critic", "critic_target", "log_alpha")},
                      "reward_model": state["reward_model"], "log_beta": state["log_beta"]}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, args.out)
    print(f"{args.out}: {args.iterations} iterations, {blob['cpu_s']} s CPU; selected {blob['selected']}")
    return 0


def load_agent(path: Any) -> Any:
    """The agent of a checkpoint written by :func:`main`."""
    from vlc.alloc.cavia import ContextAgent

    blob = torch.load(path, map_location="cpu", weights_only=True)
    agent = ContextAgent(3, 2, config())
    s = blob["agent"]
    agent.sac.actor.load_state_dict(s["sac"]["actor"])
    agent.sac.critic.load_state_dict(s["sac"]["critic"])
    agent.sac.critic_target.load_state_dict(s["sac"]["critic_target"])
    agent.reward_model.load_state_dict(s["reward_model"])
    with torch.no_grad():
        agent.sac.log_alpha.copy_(s["sac"]["log_alpha"])
        agent.log_beta.copy_(s["log_beta"])
    return agent


if __name__ == "__main__":
    raise SystemExit(main())
