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
