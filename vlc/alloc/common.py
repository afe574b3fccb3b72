"""Small shared pieces of the learned allocators: networks, replay buffers, polyak averaging.

Not a framework (STYLE: Stable-Baselines3 ``common/``): :mod:`vlc.alloc.sac` and
:mod:`vlc.alloc.meta_sac` each read top to bottom and import only these helpers.

Shapes: ``B`` batch, ``O`` observation size, ``D`` action size, ``T`` tasks.
All tensors are float32 on the CPU unless stated.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # CleanRL's SAC bounds on the actor's log std


class Batch(NamedTuple):
    """A batch of transitions; every field is ``[..., B, *]`` (leading task axis optional)."""

    obs: torch.Tensor  # [..., B, O]
    act: torch.Tensor  # [..., B, D] raw action in [-1, 1]
    rew: torch.Tensor  # [..., B]
    next_obs: torch.Tensor  # [..., B, O]
    done: torch.Tensor  # [..., B] 1.0 where the episode ended after this transition
    fb: torch.Tensor | None = None  # [..., B, K] the receivers' feedback (vlc.env.spaces.receiver_feedback)

    def map(self, f: Any) -> Batch:
        """``f`` applied to every field that is present."""
        fb = None if self.fb is None else f(self.fb)
        return Batch(f(self.obs), f(self.act), f(self.rew), f(self.next_obs), f(self.done), fb)


def mlp(n_in: int, n_out: int, hidden: tuple[int, ...]) -> nn.Sequential:
    """ReLU multilayer perceptron ``[.., n_in] -> [.., n_out]``."""
    layers: list[nn.Module] = []
    last = n_in
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, n_out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Squashed Gaussian policy ``pi(a|s)``, actions in ``[-1, 1]^D`` (Haarnoja et al. 2018).

    ``forward(obs [B, O], eps [B, D] | None)`` returns ``(action [B, D], log_prob [B],
    mean_action [B, D])``; ``eps`` is the standard-normal noise, passed in so that the
    meta-learner can vmap over tasks with reproducible noise. ``eps=None`` samples it.
    """

    def __init__(self, n_obs: int, n_act: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.trunk = mlp(n_obs, 2 * n_act, hidden)
        self.n_act = n_act

    def forward(
        self, obs: torch.Tensor, eps: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.trunk(obs)
        mu, log_std = out[..., : self.n_act], out[..., self.n_act :]
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1.0)
        std = log_std.exp()
        if eps is None:
            eps = torch.randn_like(mu)
        u = mu + std * eps
        a = torch.tanh(u)
        # log N(u; mu, std) - sum log(1 - tanh(u)^2), the latter in the stable softplus form
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return a, log_prob, torch.tanh(mu)

    @torch.no_grad()
    def act_mean(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action ``tanh(mu(obs))``, ``[B, O] -> [B, D]``."""
        return torch.tanh(self.trunk(obs)[..., : self.n_act])


class TwinQ(nn.Module):
    """Two independent critics ``Q1, Q2: (obs [B, O], act [B, D]) -> [B]`` (clipped double Q)."""

    def __init__(self, n_obs: int, n_act: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.q1 = mlp(n_obs + n_act, 1, hidden)
        self.q2 = mlp(n_obs + n_act, 1, hidden)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, act], -1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


@torch.no_grad()
def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) target + tau source``, in place."""
    for pt, ps in zip(target.parameters(), source.parameters(), strict=True):
        pt.lerp_(ps, tau)


class ReplayBuffer:
    """Ring buffer of transitions, ``capacity`` rows, filled by whole batches of env steps."""

    def __init__(self, n_obs: int, n_act: int, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"ReplayBuffer capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs = torch.zeros(capacity, n_obs)
        self.act = torch.zeros(capacity, n_act)
        self.rew = torch.zeros(capacity)
        self.next_obs = torch.zeros(capacity, n_obs)
        self.done = torch.zeros(capacity)
        self.pos = 0
        self.size = 0

    def add(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor,
            next_obs: torch.Tensor, done: torch.Tensor) -> None:
        """Append ``[B, *]`` transitions (B may exceed the free space: the ring wraps)."""
        n = obs.shape[0]
        if n > self.capacity:
            obs, act, rew, next_obs, done = (x[-self.capacity:] for x in (obs, act, rew, next_obs, done))
            n = self.capacity
        idx = (torch.arange(n) + self.pos) % self.capacity
        self.obs[idx] = obs
        self.act[idx] = act
        self.rew[idx] = rew
        self.next_obs[idx] = next_obs
        self.done[idx] = done.float()
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """Uniform sample with replacement, ``[batch_size, *]``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer")
        idx = torch.randint(0, self.size, (batch_size,), generator=generator)
        return Batch(self.obs[idx], self.act[idx], self.rew[idx], self.next_obs[idx], self.done[idx])

    def state_dict(self) -> dict[str, Any]:
        return {"obs": self.obs[: self.size].clone(), "act": self.act[: self.size].clone(),
                "rew": self.rew[: self.size].clone(), "next_obs": self.next_obs[: self.size].clone(),
                "done": self.done[: self.size].clone(), "pos": self.pos}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        n = int(d["obs"].shape[0])
        for name in ("obs", "act", "rew", "next_obs", "done"):
            getattr(self, name)[:n] = d[name]
        self.size = n
        self.pos = int(d["pos"]) % self.capacity


class TaskReplayBuffer:
    """One ring buffer per task, stored as ``[T, capacity, *]`` so that support and query
    batches of many tasks are drawn in one call (``sample -> Batch`` of ``[T, B, *]``)."""

    def __init__(self, n_tasks: int, n_obs: int, n_act: int, capacity: int) -> None:
        if n_tasks < 1 or capacity < 1:
            raise ValueError(f"TaskReplayBuffer needs n_tasks, capacity >= 1, got {n_tasks}, {capacity}")
        self.n_tasks, self.capacity = int(n_tasks), int(capacity)
        self.obs = torch.zeros(n_tasks, capacity, n_obs)
        self.act = torch.zeros(n_tasks, capacity, n_act)
        self.rew = torch.zeros(n_tasks, capacity)
        self.next_obs = torch.zeros(n_tasks, capacity, n_obs)
        self.done = torch.zeros(n_tasks, capacity)
        self.pos = torch.zeros(n_tasks, dtype=torch.long)
        self.size = torch.zeros(n_tasks, dtype=torch.long)

    def add(self, task: torch.Tensor, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor,
            next_obs: torch.Tensor, done: torch.Tensor) -> None:
        """Append transitions ``[B, *]`` whose task index is ``task [B]`` (long); vectorised."""
        task = task.long()
        order = torch.argsort(task, stable=True)
        ts = task[order]
        counts = torch.bincount(ts, minlength=self.n_tasks)
        first = torch.cumsum(counts, 0) - counts  # index of each task's first row in ts
        rank = torch.arange(len(ts)) - first[ts]  # position of the row within its task
        keep = rank >= counts[ts] - self.capacity  # a task's last `capacity` rows of this call
        order, ts, rank = order[keep], ts[keep], rank[keep]
        slot = (self.pos[ts] + rank) % self.capacity
        self.obs[ts, slot] = obs[order]
        self.act[ts, slot] = act[order]
        self.rew[ts, slot] = rew[order]
        self.next_obs[ts, slot] = next_obs[order]
        self.done[ts, slot] = done[order].float()
        self.pos = (self.pos + counts) % self.capacity
        self.size = torch.clamp(self.size + counts, max=self.capacity)

    def clear(self, task: int) -> None:
        """Forget task ``task``'s transitions (the task was replaced by a new one)."""
        self.pos[task] = 0
        self.size[task] = 0

    def sample(self, tasks: torch.Tensor, batch_size: int,
               generator: torch.Generator | None = None) -> Batch:
        """``batch_size`` transitions from each of ``tasks [T]``: a Batch of ``[T, batch_size, *]``."""
        sizes = self.size[tasks]
        if bool((sizes == 0).any()):
            raise ValueError(f"cannot sample from empty task buffers {tasks[sizes == 0].tolist()}")
        u = torch.rand(len(tasks), batch_size, generator=generator)
        idx = (u * sizes[:, None]).long().clamp_max(self.capacity - 1)
        t = tasks[:, None].expand_as(idx)
        return Batch(self.obs[t, idx], self.act[t, idx], self.rew[t, idx], self.next_obs[t, idx],
                     self.done[t, idx])
