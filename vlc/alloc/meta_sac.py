"""Meta-SAC: SAC meta-trained MAML-style over tasks (the paper's Sec. III-B; Finn et al. 2017).

A *task* is one user layout with its mobility (:func:`vlc.env.sample_task`). The trainer
keeps a pool of ``n_tasks`` tasks, each flown by ``envs_per_task`` missions of the batched
environment, and one replay buffer per task (``D_t``). A meta-update draws ``meta_batch``
tasks and from each buffer a support batch ``D_t^tr`` and a query batch ``D_t^val``:

- inner (task-level) update, one gradient step from the global parameters:
  ``psi_j,t = psi_j - inner_lr grad L_C_j(psi_j; D_t^tr)`` for both critics and
  ``phi_t = phi - inner_lr grad L_A(phi; D_t^tr)`` for the actor (critic held at psi);
- outer (global) update with Adam on the query losses at the adapted parameters:
  ``psi_j <- Adam(sum_t L_C_j(psi_j,t; D_t^val))``,
  ``phi <- Adam(sum_t L_A(phi_t; D_t^val))`` (the actor's query loss uses task t's adapted
  critics), and the temperature on the query log-probabilities;
- target critics ``psi'_j`` are polyak averages of the global critics (the paper's
  psi_e1, psi_e2) and give the Bellman targets of both levels.

The inner step is written with ``torch.func`` (``functional_call``, ``grad``, ``vmap`` over
the tasks), the learn2learn ``clone()/adapt()`` seam in functional form: one ``first_order``
flag chooses between second-order MAML (the outer gradient flows through the inner
gradient step: Hessian-vector products) and first-order MAML (the inner gradient is
detached, so the outer gradient is the query gradient at the adapted parameters).
Default: first order. Measured (docs/bench_train_order.md): a second-order meta-update
costs 1.4x a first-order one here, and the few-minute training budgets are short of
meta-updates; ReLU networks also make the Hessian term sparse.

Meta-adaptation (:func:`adapt`): start from the meta-trained parameters and run SAC
updates on the new task's own buffer ``D_ada``, filled by flying that task.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.func import functional_call, grad, vmap

from vlc.alloc.common import Actor, Batch, ReplayBuffer, TaskReplayBuffer, polyak
from vlc.alloc.sac import SACAgent, SACConfig
from vlc.env import BatchedUavVlcEnv, Task, TaskBatch, action_dim, observation_dim, sample_task
from vlc.params import SystemParams


@dataclass(frozen=True)
class MetaSACConfig(SACConfig):
    """SAC's hyper-parameters plus the meta-learning ones."""

    n_tasks: int = 64  # task pool, each with its own replay buffer
    updates_per_step: int = 2  # meta-updates (each meta_batch x (support + query) = 512 samples) per env step
    envs_per_task: int = 1  # missions flown per task in parallel
    meta_batch: int = 8  # tasks per meta-update
    support_size: int = 32  # |D_t^tr| per task per meta-update
    query_size: int = 32  # |D_t^val|
    inner_lr: float = 1e-3  # SGD step of the inner update
    inner_clip: float = 1.0  # global-norm clip of the inner gradient
    first_order: bool = True
    task_capacity: int = 3_000  # transitions kept per task (50 missions)
    refresh_tasks: int = 2  # tasks replaced by new ones after every mission (a task lives ~32 missions)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("n_tasks", "envs_per_task", "meta_batch", "support_size", "query_size", "task_capacity"):
            if getattr(self, name) < 1:
                raise ValueError(f"MetaSACConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.meta_batch > self.n_tasks:
            raise ValueError(f"MetaSACConfig.meta_batch={self.meta_batch} exceeds n_tasks={self.n_tasks}")
        if not self.inner_lr > 0:
            raise ValueError(f"MetaSACConfig.inner_lr must be > 0, got {self.inner_lr!r}")
        if not 0 <= self.refresh_tasks <= self.n_tasks:
            raise ValueError(f"MetaSACConfig.refresh_tasks must be in [0, n_tasks], got {self.refresh_tasks}")


def _sgd_step(p: dict[str, torch.Tensor], g: dict[str, torch.Tensor], cfg: MetaSACConfig
              ) -> dict[str, torch.Tensor]:
    """The inner update p - inner_lr g, with g clipped to global norm ``inner_clip`` (the
    critics' regression loss is large early on, where an unclipped SGD step wrecks them)."""
    if cfg.first_order:
        g = {k: v.detach() for k, v in g.items()}
    norm = torch.sqrt(torch.stack([(v * v).sum() for v in g.values()]).sum())
    scale = torch.clamp(cfg.inner_clip / (norm + 1e-12), max=1.0)
    return {k: p[k] - cfg.inner_lr * scale * g[k] for k in p}


def meta_update(agent: SACAgent, sup: Batch, qry: Batch, cfg: MetaSACConfig) -> dict[str, float]:
    """One meta-update from support and query batches of ``T`` tasks (fields ``[T, B, *]``)."""
    critic, actor = agent.critic, agent.actor
    t, bs = sup.obs.shape[0], sup.obs.shape[1]
    alpha = agent.alpha

    with torch.no_grad():  # Bellman targets of both levels from the global actor and target critics
        def flat(b: Batch) -> Batch:
            return Batch(*(x.reshape(-1, *x.shape[2:]) for x in b))
        y_sup = agent.critic_targets(flat(sup)).reshape(t, bs)
        y_qry = agent.critic_targets(flat(qry)).reshape(t, -1)

    # ---- critics
    pc: dict[str, torch.Tensor] = dict(critic.named_parameters())

    def critic_loss(p: dict[str, torch.Tensor], obs: torch.Tensor, act: torch.Tensor,
                    y: torch.Tensor) -> torch.Tensor:
        q1, q2 = functional_call(critic, p, (obs, act))
        return ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()

    def inner_critic(p: dict[str, torch.Tensor], obs: torch.Tensor, act: torch.Tensor,
                     y: torch.Tensor) -> dict[str, torch.Tensor]:
        return _sgd_step(p, grad(critic_loss)(p, obs, act, y), cfg)

    adapted_c = vmap(inner_critic, in_dims=(None, 0, 0, 0))(pc, sup.obs, sup.act, y_sup)
    outer_c = vmap(critic_loss, in_dims=(0, 0, 0, 0))(adapted_c, qry.obs, qry.act, y_qry).mean()
    agent.critic_opt.zero_grad(set_to_none=True)
    outer_c.backward()
    agent.critic_opt.step()

    # ---- actor (critics held fixed: global ones inside, the task's adapted ones outside)
    pa: dict[str, torch.Tensor] = dict(actor.named_parameters())
    pc_fixed = {k: v.detach() for k, v in pc.items()}
    adapted_c_fixed = {k: v.detach() for k, v in adapted_c.items()}
    eps_s = torch.randn(t, bs, actor.n_act)
    eps_q = torch.randn(t, qry.obs.shape[1], actor.n_act)

    def actor_loss(p: dict[str, torch.Tensor], c: dict[str, torch.Tensor], obs: torch.Tensor,
                   eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a, logp, _ = functional_call(actor, p, (obs, eps))
        q1, q2 = functional_call(critic, c, (obs, a))
        return (alpha * logp - torch.minimum(q1, q2)).mean(), logp.mean()

    def inner_actor(p: dict[str, torch.Tensor], obs: torch.Tensor, eps: torch.Tensor) -> dict[str, torch.Tensor]:
        return _sgd_step(p, grad(actor_loss, has_aux=True)(p, pc_fixed, obs, eps)[0], cfg)

    adapted_a = vmap(inner_actor, in_dims=(None, 0, 0))(pa, sup.obs, eps_s)
    outer_a, logp_q = vmap(actor_loss, in_dims=(0, 0, 0, 0))(adapted_a, adapted_c_fixed, qry.obs, eps_q)
    outer_a = outer_a.mean()
    agent.actor_opt.zero_grad(set_to_none=True)
    outer_a.backward()
    agent.actor_opt.step()

    alpha_loss = -(agent.log_alpha * (logp_q.detach().mean() + agent.target_entropy))
    agent.alpha_opt.zero_grad(set_to_none=True)
    alpha_loss.backward()
    agent.alpha_opt.step()
    polyak(agent.critic_target, critic, cfg.tau)
    return {"loss/critic": outer_c.item(), "loss/actor": outer_a.item(), "alpha": agent.alpha.item()}


class MetaSACTrainer:
    """Meta-training loop: fly the task pool, fill per-task buffers, meta-update.

    :meth:`iteration` = one batched env step of all ``n_tasks * envs_per_task`` missions and
    ``updates_per_step`` meta-updates; after each mission ``refresh_tasks`` tasks of the pool
    are replaced by fresh ones (their buffers cleared), so the pool walks the distribution.
    """

    algo = "meta-sac"

    def __init__(self, params: SystemParams, cfg: MetaSACConfig, seed: int = 0) -> None:
        self.params, self.cfg, self.seed = params, cfg, int(seed)
        torch.manual_seed(self.seed)
        self.n_obs = observation_dim(params)
        self.n_act = action_dim(params, cfg.action_mode)
        self.agent = SACAgent(self.n_obs, self.n_act, cfg)
        n_envs = cfg.n_tasks * cfg.envs_per_task
        self.env = BatchedUavVlcEnv(params, n_envs, action_mode=cfg.action_mode, seed=self.seed)
        self.buffers = TaskReplayBuffer(cfg.n_tasks, self.n_obs, self.n_act, cfg.task_capacity)
        self.task_of_env = torch.arange(n_envs) // cfg.envs_per_task
        self.task_rng = np.random.default_rng(self.seed + 7)
        self.tasks: list[Task] = [sample_task(self.task_rng, params) for _ in range(cfg.n_tasks)]
        self.gen = torch.Generator().manual_seed(self.seed + 1)
        self.env_steps = self.updates = self.episodes = 0
        self._start_episode()

    def _start_episode(self) -> None:
        rep = [self.tasks[i] for i in self.task_of_env.tolist()]
        self.obs = self.env.reset(rep)
        self._ep: dict[str, Any] = {"ret": torch.zeros(self.env.n_envs), "feas": 0.0, "p": 0.0, "ee": 0.0, "n": 0}

    def iteration(self) -> dict[str, float]:
        if self.env_steps < self.cfg.learning_starts:
            act = torch.rand(self.env.n_envs, self.n_act, generator=self.gen) * 2.0 - 1.0
        else:
            act = self.agent.act(self.obs)
        nxt, r, done, info = self.env.step(act)
        self.buffers.add(self.task_of_env, self.obs, act, r, nxt, done)
        m = info["metrics"]
        self._ep["ret"] += r
        self._ep["feas"] += float(m.feasible.float().mean())
        self._ep["p"] += float(m.p_tot_w.mean())
        self._ep["ee"] += float(m.ee_bit_j_hz.mean())
        self._ep["n"] += 1
        self.env_steps += self.env.n_envs
        self.obs = nxt
        out: dict[str, float] = {}
        if self.env_steps >= self.cfg.learning_starts:
            for _ in range(self.cfg.updates_per_step):
                ready = torch.nonzero(self.buffers.size > 0).flatten()
                pick = ready[torch.randperm(len(ready), generator=self.gen)[: self.cfg.meta_batch]]
                sup = self.buffers.sample(pick, self.cfg.support_size, self.gen)
                qry = self.buffers.sample(pick, self.cfg.query_size, self.gen)
                out = meta_update(self.agent, sup, qry, self.cfg)
                self.updates += 1
        if bool(done.all()):
            n = max(self._ep["n"], 1)
            out.update({"train/return": float(self._ep["ret"].mean()), "train/feasible": self._ep["feas"] / n,
                        "train/power_w": self._ep["p"] / n, "train/ee": self._ep["ee"] / n})
            self.episodes += self.env.n_envs
            for i in torch.randperm(self.cfg.n_tasks, generator=self.gen)[: self.cfg.refresh_tasks].tolist():
                self.tasks[i] = sample_task(self.task_rng, self.params)
                self.buffers.clear(i)
            self._start_episode()
        return out

    def policy_actor(self) -> Actor:
        return self.agent.actor

    def state_dict(self) -> dict[str, Any]:
        b = self.buffers
        return {"agent": self.agent.state_dict(),
                "buffers": {k: getattr(b, k).clone() for k in ("obs", "act", "rew", "next_obs", "done", "pos", "size")},
                "tasks": [t.seed for t in self.tasks], "env_steps": self.env_steps, "updates": self.updates,
                "episodes": self.episodes, "gen": self.gen.get_state(), "env_gen": self.env.gen.get_state(),
                "task_rng": self.task_rng.bit_generator.state, "torch_rng": torch.get_rng_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.agent.load_state_dict(d["agent"])
        for k, v in d["buffers"].items():
            getattr(self.buffers, k).copy_(v)
        self.tasks = [sample_task(int(s), self.params) for s in d["tasks"]]
        self.env_steps, self.updates, self.episodes = int(d["env_steps"]), int(d["updates"]), int(d["episodes"])
        self.gen.set_state(d["gen"])
        self.env.gen.set_state(d["env_gen"])
        self.task_rng.bit_generator.state = d["task_rng"]
        torch.set_rng_state(d["torch_rng"])
        self._start_episode()


def train(cfg: MetaSACConfig, params: SystemParams, steps: int, seed: int = 0) -> MetaSACTrainer:
    """Meta-train for ``steps`` transitions; returns the trainer (``.agent`` is the result)."""
    tr = MetaSACTrainer(params, cfg, seed)
    while tr.env_steps < steps:
        tr.iteration()
    return tr


@torch.no_grad()
def evaluate_on_tasks(actor: Actor, params: SystemParams, tasks: list[Task], action_mode: str = "full",
                      seed: int = 0) -> dict[str, torch.Tensor]:
    """Fly one mission per task with the deterministic policy; per-task [len(tasks)] means of
    return (sum of rewards), feasible fraction, P_tot [W] and EE [bit/J/Hz]."""
    env = BatchedUavVlcEnv(params, len(tasks), action_mode=action_mode, seed=seed)  # type: ignore[arg-type]
    obs = env.reset(TaskBatch.from_tasks(tasks))
    ret = torch.zeros(len(tasks))
    feas = torch.zeros(len(tasks))
    p = torch.zeros(len(tasks))
    ee = torch.zeros(len(tasks))
    for _ in range(params.flight.n_slots):
        obs, r, _done, info = env.step(actor.act_mean(obs))
        m = info["metrics"]
        ret += r
        feas += m.feasible.float()
        p += m.p_tot_w
        ee += m.ee_bit_j_hz
    n = params.flight.n_slots
    return {"return": ret, "feasible": feas / n, "power_w": p / n, "ee": ee / n}


def adapt(agent: SACAgent, task: Task, params: SystemParams, n_updates: int, *, envs: int = 8,
          batch_size: int = 256, lr: float = 3e-4, eval_every: int = 10, seed: int = 0,
          action_mode: str = "full") -> tuple[SACAgent, list[tuple[int, float]]]:
    """Meta-adaptation to one new task: from ``agent``'s parameters (a clone; the argument is
    untouched), fly ``envs`` missions of the task, store them in the task's buffer ``D_ada``
    and run ``n_updates`` SAC updates (Adam, learning rate ``lr``), one per env step.
    Returns the adapted agent and the curve ``[(updates, deterministic return)]`` measured
    every ``eval_every`` updates on the task (fixed CSI seed)."""
    a = agent.clone()
    a.reset_optimizers(actor_lr=lr, critic_lr=lr)
    env = BatchedUavVlcEnv(params, envs, action_mode=action_mode, seed=seed)  # type: ignore[arg-type]
    buf = ReplayBuffer(a.n_obs, a.n_act, 60 * envs * 50)
    gen = torch.Generator().manual_seed(seed)
    tb = TaskBatch.from_tasks([task] * envs)
    obs = env.reset(tb)

    def score() -> float:
        return float(evaluate_on_tasks(a.actor, params, [task], action_mode, seed=seed + 99)["return"][0])

    curve = [(0, score())]
    for u in range(1, n_updates + 1):
        act = a.act(obs)
        nxt, r, done, _ = env.step(act)
        buf.add(obs, act, r, nxt, done)
        obs = env.reset(tb) if bool(done.all()) else nxt
        a.update(buf.sample(batch_size, gen))
        if u % eval_every == 0:
            curve.append((u, score()))
    return a, curve
