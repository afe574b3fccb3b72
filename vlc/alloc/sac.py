"""Soft actor-critic for the UAV-VLC MDP (Haarnoja et al. 2018, "SAC: off-policy maximum
entropy deep RL with a stochastic actor" and "SAC algorithms and applications").

Reads top to bottom like CleanRL's ``sac_continuous_action.py``: a config dataclass, the
agent (squashed-Gaussian actor, twin critics with target networks, learned temperature),
the update, and a trainer that steps the batched torch environment
(:class:`vlc.env.BatchedUavVlcEnv`) and updates from a replay buffer. The LED choice is the
top-N_a of the actor's LED scores with the other LEDs off (:func:`vlc.env.decode_action`);
the critic sees the raw action, so the scores stay continuous for learning.

``train(cfg, params, steps)`` runs the loop for tests; ``uav-vlc train`` (``vlc.alloc.train``)
wraps the trainer with progress, evaluation, checkpoints and TensorBoard.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from vlc.alloc.common import Actor, Batch, ReplayBuffer, TwinQ, polyak
from vlc.env import ActionMode, BatchedUavVlcEnv, action_dim, observation_dim
from vlc.params import SystemParams


@dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters (CleanRL's SAC defaults except: 64x64 networks, a faster critic,
    gamma 0.9 for the 60-slot missions, and many missions per env step)."""

    hidden: tuple[int, ...] = (64, 64)
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    alpha_lr: float = 1e-3
    gamma: float = 0.9  # 60-slot missions, one-slot rewards: a short effective horizon
    tau: float = 0.01  # polyak rate of the target critics
    batch_size: int = 256
    buffer_size: int = 200_000
    n_envs: int = 64  # missions stepped per env call
    updates_per_step: int = 2  # gradient steps per batched env step
    learning_starts: int = 4_000  # transitions collected with random actions first
    init_alpha: float = 0.1
    target_entropy_per_dim: float = -1.0  # target entropy = this * action size
    action_mode: ActionMode = "structured"
    warm_start: str = "none"  # demonstrator the actor is cloned from first (vlc/alloc/warmstart.py)
    warm_tasks: int = 64  # demonstration missions per DAgger round
    warm_steps: int = 4000  # behaviour-cloning gradient steps (half per DAgger round)
    dagger_rounds: int = 2
    actor_delay: int = 0  # critic-only updates before the actor learns (a warm-started actor waits
    # for a critic that knows its value instead of following a random one)
    bc_weight: float = 0.0  # weight of |tanh(mu) - clone's mean action|^2 in the actor loss (TD3+BC,
    # Fujimoto & Gu 2021): a trust region around the warm start, 0 without one

    def __post_init__(self) -> None:
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SACConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"SACConfig.gamma must be in [0, 1), got {self.gamma!r}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"SACConfig.tau must be in (0, 1], got {self.tau!r}")
        for name in ("batch_size", "buffer_size", "n_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"SACConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.updates_per_step < 0 or self.learning_starts < 0 or self.actor_delay < 0 or self.bc_weight < 0:
            raise ValueError("SACConfig.updates_per_step, learning_starts and actor_delay must be >= 0")
        if self.warm_start not in ("none", "orbit", "greedy", "orbit-wind"):
            raise ValueError("SACConfig.warm_start must be 'none', 'orbit', 'greedy' or 'orbit-wind', "
                             f"got {self.warm_start!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SACConfig:
        d = dict(d)
        d["hidden"] = tuple(d.get("hidden", (256, 256)))
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


class SACAgent:
    """Actor, twin critics, target critics, log temperature and their optimisers."""

    def __init__(self, n_obs: int, n_act: int, cfg: SACConfig) -> None:
        self.cfg, self.n_obs, self.n_act = cfg, n_obs, n_act
        self.actor = Actor(n_obs, n_act, cfg.hidden)
        self.critic = TwinQ(n_obs, n_act, cfg.hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(float(np.log(cfg.init_alpha)), requires_grad=True)
        self.target_entropy = cfg.target_entropy_per_dim * n_act
        self.reference: Actor | None = None  # frozen warm-start clone (cfg.bc_weight)
        self.reset_optimizers()

    def reset_optimizers(self, actor_lr: float | None = None, critic_lr: float | None = None) -> None:
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=actor_lr or self.cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=critic_lr or self.cfg.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=self.cfg.alpha_lr)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions [B, D] in [-1, 1] for observations [B, O]."""
        if deterministic:
            return self.actor.act_mean(obs)
        return self.actor(obs)[0]

    @torch.no_grad()
    def critic_targets(self, b: Batch) -> torch.Tensor:
        """y = r + gamma (1 - done) (min_j Q'_j(s', a') - alpha log pi(a'|s')), a' ~ pi(s')."""
        a2, logp2, _ = self.actor(b.next_obs)
        q1, q2 = self.critic_target(b.next_obs, a2)
        return b.rew + self.cfg.gamma * (1.0 - b.done) * (torch.minimum(q1, q2) - self.alpha * logp2)

    def update(self, b: Batch, actor: bool = True) -> dict[str, float]:
        """One SAC gradient step on critics, actor and temperature (critics only when
        ``actor`` is False); then polyak the targets."""
        y = self.critic_targets(b)
        q1, q2 = self.critic(b.obs, b.act)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        if not actor:
            polyak(self.critic_target, self.critic, self.cfg.tau)
            return {"loss/critic": critic_loss.item(), "alpha": self.alpha.item(), "q": q1.detach().mean().item()}

        a, logp, mean = self.actor(b.obs)
        q1p, q2p = self.critic(b.obs, a)
        qmin = torch.minimum(q1p, q2p)
        actor_loss = (self.alpha * logp - qmin).mean() / self.q_scale(qmin) + self.bc_penalty(b.obs, mean)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        polyak(self.critic_target, self.critic, self.cfg.tau)
        return {"loss/critic": critic_loss.item(), "loss/actor": actor_loss.item(),
                "alpha": self.alpha.item(), "q": q1.detach().mean().item()}

    def q_scale(self, q: torch.Tensor) -> torch.Tensor:
        """With a trust region (bc_weight > 0) the RL term is divided by mean |Q| (TD3+BC's
        normalisation), so bc_weight weighs the two terms independently of the return scale."""
        if self.reference is None or self.cfg.bc_weight <= 0:
            return torch.ones(())
        return q.abs().mean().detach().clamp_min(1e-3)

    def bc_penalty(self, obs: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """``bc_weight`` times the mean squared distance of the mean action to the clone's."""
        if self.reference is None or self.cfg.bc_weight <= 0:
            return torch.zeros(())
        with torch.no_grad():
            ref = self.reference.act_mean(obs)
        return self.cfg.bc_weight * ((mean - ref) ** 2).sum(-1).mean()

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "reference": None if self.reference is None else self.reference.state_dict(),
                "critic_target": self.critic_target.state_dict(), "log_alpha": self.log_alpha.detach().clone(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "alpha_opt": self.alpha_opt.state_dict()}

    def load_state_dict(self, d: dict[str, Any], optimizers: bool = True) -> None:
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.critic_target.load_state_dict(d["critic_target"])
        if d.get("reference") is not None:
            self.reference = copy.deepcopy(self.actor).requires_grad_(False)
            self.reference.load_state_dict(d["reference"])
        with torch.no_grad():
            self.log_alpha.copy_(d["log_alpha"])
        if optimizers and "actor_opt" in d:
            self.actor_opt.load_state_dict(d["actor_opt"])
            self.critic_opt.load_state_dict(d["critic_opt"])
            self.alpha_opt.load_state_dict(d["alpha_opt"])

    def clone(self) -> SACAgent:
        """An independent copy (fresh optimisers), e.g. to adapt to a new task."""
        other = SACAgent(self.n_obs, self.n_act, self.cfg)
        other.load_state_dict(self.state_dict(), optimizers=False)
        return other


class SACTrainer:
    """Collects experience from ``cfg.n_envs`` missions on fresh random tasks and updates.

    :meth:`iteration` = one batched env step (``n_envs`` transitions) followed by
    ``updates_per_step`` gradient steps; episode statistics are returned when missions end.
    """

    algo = "sac"

    def __init__(self, params: SystemParams, cfg: SACConfig, seed: int = 0) -> None:
        self.params, self.cfg, self.seed = params, cfg, int(seed)
        torch.manual_seed(self.seed)
        self.n_obs = observation_dim(params)
        self.n_act = action_dim(params, cfg.action_mode)
        self.agent = SACAgent(self.n_obs, self.n_act, cfg)
        self.warm_stats: dict[str, float] | None = None  # set by ensure_warm()
        self.env = BatchedUavVlcEnv(params, cfg.n_envs, action_mode=cfg.action_mode, seed=self.seed)
        self.buffer = ReplayBuffer(self.n_obs, self.n_act, cfg.buffer_size)
        self.gen = torch.Generator().manual_seed(self.seed + 1)
        self.env_steps = 0  # transitions collected
        self.updates = 0
        self.episodes = 0
        self._start_episode()

    def _start_episode(self) -> None:
        self.obs = self.env.reset()
        self._ep: dict[str, Any] = {"ret": torch.zeros(self.cfg.n_envs), "feas": 0.0, "p": 0.0, "ee": 0.0, "n": 0}

    def _explore(self, obs: torch.Tensor) -> torch.Tensor:
        if self.env_steps < self.cfg.learning_starts and self.cfg.warm_start == "none":
            return torch.rand(obs.shape[0], self.n_act, generator=self.gen) * 2.0 - 1.0
        return self.agent.act(obs)

    def _record(self, r: torch.Tensor, info: dict[str, Any]) -> None:
        m = info["metrics"]
        self._ep["ret"] += r
        self._ep["feas"] += float(m.feasible.float().mean())
        self._ep["p"] += float(m.p_tot_w.mean())
        self._ep["ee"] += float(m.ee_bit_j_hz.mean())
        self._ep["n"] += 1

    def _episode_stats(self) -> dict[str, float]:
        n = max(self._ep["n"], 1)
        return {"train/return": float(self._ep["ret"].mean()), "train/feasible": self._ep["feas"] / n,
                "train/power_w": self._ep["p"] / n, "train/ee": self._ep["ee"] / n}

    def ensure_warm(self) -> None:
        """The warm start (cfg.warm_start), once, before the first env step; a resumed
        trainer has it in its state already."""
        if self.warm_stats is None:
            self.warm_stats = warm_start_agent(self.agent, self.params, self.cfg, self.seed) if self.env_steps == 0 else {}

    def iteration(self) -> dict[str, float]:
        """One env step of every mission plus the gradient steps; returns stats."""
        self.ensure_warm()
        act = self._explore(self.obs)
        nxt, r, done, info = self.env.step(act)
        self.buffer.add(self.obs, act, r, nxt, done)
        self._record(r, info)
        self.env_steps += self.cfg.n_envs
        self.obs = nxt
        out: dict[str, float] = {}
        if self.env_steps >= self.cfg.learning_starts:
            for _ in range(self.cfg.updates_per_step):
                out = self.agent.update(self.buffer.sample(self.cfg.batch_size, self.gen),
                                        actor=self.updates >= self.cfg.actor_delay)
                self.updates += 1
        if bool(done.all()):
            out.update(self._episode_stats())
            self.episodes += self.cfg.n_envs
            self._start_episode()
        return out

    def policy_actor(self) -> Actor:
        return self.agent.actor

    def state_dict(self) -> dict[str, Any]:
        return {"agent": self.agent.state_dict(), "buffer": self.buffer.state_dict(),
                "env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
                "gen": self.gen.get_state(), "env_gen": self.env.gen.get_state(),
                "task_rng": self.env.task_rng.bit_generator.state, "torch_rng": torch.get_rng_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.agent.load_state_dict(d["agent"])
        self.warm_stats = {}
        self.buffer.load_state_dict(d["buffer"])
        self.env_steps, self.updates, self.episodes = int(d["env_steps"]), int(d["updates"]), int(d["episodes"])
        self.gen.set_state(d["gen"])
        self.env.gen.set_state(d["env_gen"])
        self.env.task_rng.bit_generator.state = d["task_rng"]
        torch.set_rng_state(d["torch_rng"])
        self._start_episode()


def warm_start_agent(agent: SACAgent, params: SystemParams, cfg: SACConfig, seed: int) -> dict[str, float]:
    """Clone ``cfg.warm_start``'s behaviour into ``agent.actor`` (no-op for "none")."""
    if cfg.warm_start == "none":
        return {}
    from vlc.alloc.warmstart import warm_start

    _o, _a, stats = warm_start(agent.actor, params, cfg.warm_start, n_tasks=cfg.warm_tasks, steps=cfg.warm_steps,
                               action_mode=cfg.action_mode, seed=seed, dagger_rounds=cfg.dagger_rounds)
    agent.reference = copy.deepcopy(agent.actor).requires_grad_(False)
    agent.reset_optimizers()
    return stats


def train(cfg: SACConfig, params: SystemParams, steps: int, seed: int = 0) -> SACTrainer:
    """Train for ``steps`` transitions (env slot-steps summed over missions); returns the trainer."""
    tr = SACTrainer(params, cfg, seed)
    while tr.env_steps < steps:
        tr.iteration()
    return tr
