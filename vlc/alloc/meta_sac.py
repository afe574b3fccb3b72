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

Meta-adaptation (:func:`adapt`, the paper's protocol): on an unseen task, fly it a few
missions with the meta-trained policy (the task's own data ``D_ada``), then run a fixed small
number k of updates with the inner rule from the meta-trained parameters, then evaluate.
SAC trained on the same task distribution gets the same k updates (the fair baseline).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.func import functional_call, grad, vmap

from vlc.alloc.common import Actor, Batch, ReplayBuffer, TaskReplayBuffer, polyak
from vlc.alloc.sac import SACAgent, SACConfig, warm_start_agent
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
    inner_lr: float = 1e-2  # SGD step of the inner update (docs/bench_train_inner.md: measured sweep)
    inner_steps: int = 1  # SGD steps of the inner update (the same rule adapts to a new task)
    inner_clip: float = 10.0  # global-norm clip of each inner gradient (0: none)
    first_order: bool = True
    task_capacity: int = 3_000  # transitions kept per task (50 missions)
    refresh_tasks: int = 2  # tasks replaced by new ones after every mission (a task lives ~32 missions)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("n_tasks", "envs_per_task", "meta_batch", "support_size", "query_size", "task_capacity",
                     "inner_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"MetaSACConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.meta_batch > self.n_tasks:
            raise ValueError(f"MetaSACConfig.meta_batch={self.meta_batch} exceeds n_tasks={self.n_tasks}")
        if not self.inner_lr > 0:
            raise ValueError(f"MetaSACConfig.inner_lr must be > 0, got {self.inner_lr!r}")
        if not self.inner_clip >= 0:
            raise ValueError(f"MetaSACConfig.inner_clip must be >= 0, got {self.inner_clip!r}")
        if not 0 <= self.refresh_tasks <= self.n_tasks:
            raise ValueError(f"MetaSACConfig.refresh_tasks must be in [0, n_tasks], got {self.refresh_tasks}")


def _sgd_step(p: dict[str, torch.Tensor], g: dict[str, torch.Tensor], cfg: MetaSACConfig
              ) -> dict[str, torch.Tensor]:
    """The inner update p - inner_lr g, with g clipped to global norm ``inner_clip`` (0: no
    clip; the critics' regression loss is large early on, where an unclipped step wrecks
    them). The parameters move by exactly ``inner_lr min(|g|, inner_clip)``."""
    if cfg.first_order:
        g = {k: v.detach() for k, v in g.items()}
    if cfg.inner_clip > 0:
        norm = torch.sqrt(torch.stack([(v * v).sum() for v in g.values()]).sum())
        scale = torch.clamp(cfg.inner_clip / (norm + 1e-12), max=1.0)
    else:
        scale = torch.ones(())
    return {k: p[k] - cfg.inner_lr * scale * g[k] for k in p}


def meta_update(agent: SACAgent, sup: Batch, qry: Batch, cfg: MetaSACConfig,
                update_actor: bool = True) -> dict[str, float]:
    """One meta-update from support and query batches of ``T`` tasks (fields ``[T, B, *]``);
    critics only when ``update_actor`` is False."""
    critic, actor = agent.critic, agent.actor
    t, bs = sup.obs.shape[0], sup.obs.shape[1]
    alpha = agent.alpha

    with torch.no_grad():  # Bellman targets of both levels from the global actor and target critics
        def flat(b: Batch) -> Batch:
            return b.map(lambda x: x.reshape(-1, *x.shape[2:]))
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
        for _ in range(cfg.inner_steps):
            p = _sgd_step(p, grad(critic_loss)(p, obs, act, y), cfg)
        return p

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

    use_ref = agent.reference is not None and cfg.bc_weight > 0
    with torch.no_grad():  # the warm-start clone's mean actions (bc_weight trust region)
        ref_s = agent.reference.act_mean(sup.obs) if use_ref else torch.zeros(t, bs, actor.n_act)  # type: ignore[union-attr]
        ref_q = agent.reference.act_mean(qry.obs) if use_ref else torch.zeros(t, qry.obs.shape[1], actor.n_act)  # type: ignore[union-attr]
    bc_w = cfg.bc_weight if use_ref else 0.0

    def actor_loss(p: dict[str, torch.Tensor], c: dict[str, torch.Tensor], obs: torch.Tensor,
                   eps: torch.Tensor, ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a, logp, mean = functional_call(actor, p, (obs, eps))
        q1, q2 = functional_call(critic, c, (obs, a))
        bc = bc_w * ((mean - ref) ** 2).sum(-1).mean()
        qmin = torch.minimum(q1, q2)
        scale = qmin.abs().mean().detach().clamp_min(1e-3) if use_ref else torch.ones(())
        return (alpha * logp - qmin).mean() / scale + bc, logp.mean()

    def inner_actor(p: dict[str, torch.Tensor], obs: torch.Tensor, eps: torch.Tensor,
                    ref: torch.Tensor) -> dict[str, torch.Tensor]:
        for _ in range(cfg.inner_steps):
            p = _sgd_step(p, grad(actor_loss, has_aux=True)(p, pc_fixed, obs, eps, ref)[0], cfg)
        return p

    if not update_actor:  # critic-only phase of a warm-started run (cfg.actor_delay)
        polyak(agent.critic_target, critic, cfg.tau)
        return {"loss/critic": outer_c.item(), "alpha": agent.alpha.item()}
    adapted_a = vmap(inner_actor, in_dims=(None, 0, 0, 0))(pa, sup.obs, eps_s, ref_s)
    outer_a, logp_q = vmap(actor_loss, in_dims=(0, 0, 0, 0, 0))(adapted_a, adapted_c_fixed, qry.obs, eps_q, ref_q)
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
        self.warm_stats: dict[str, float] | None = None
        self._start_episode()

    def ensure_warm(self) -> None:
        """The warm start (cfg.warm_start), once, before the first env step."""
        if self.warm_stats is None:
            self.warm_stats = warm_start_agent(self.agent, self.params, self.cfg, self.seed) if self.env_steps == 0 else {}

    def _start_episode(self) -> None:
        rep = [self.tasks[i] for i in self.task_of_env.tolist()]
        self.obs = self.env.reset(rep)
        self._ep: dict[str, Any] = {"ret": torch.zeros(self.env.n_envs), "feas": 0.0, "p": 0.0, "ee": 0.0, "n": 0}

    def iteration(self) -> dict[str, float]:
        self.ensure_warm()
        if self.env_steps < self.cfg.learning_starts and self.cfg.warm_start == "none":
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
                out = meta_update(self.agent, sup, qry, self.cfg, update_actor=self.updates >= self.cfg.actor_delay)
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
        self.warm_stats = {}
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


def adaptation_data(agent: SACAgent, task: Task, params: SystemParams, *, missions: int = 4,
                    action_mode: str = "structured", seed: int = 0) -> ReplayBuffer:
    """The new task's own data ``D_ada``: ``missions`` missions of ``task`` flown in parallel
    by ``agent``'s stochastic policy before any adaptation (CSI noise from ``seed``)."""
    env = BatchedUavVlcEnv(params, missions, action_mode=action_mode, seed=seed)  # type: ignore[arg-type]
    buf = ReplayBuffer(agent.n_obs, agent.n_act, params.flight.n_slots * missions)
    obs = env.reset(TaskBatch.from_tasks([task] * missions))
    for _ in range(params.flight.n_slots):
        act = agent.act(obs)
        nxt, r, done, _ = env.step(act)
        buf.add(obs, act, r, nxt, done)
        obs = nxt
    return buf


def inner_adapt(agent: SACAgent, data: ReplayBuffer, k: int, cfg: MetaSACConfig, seed: int = 0) -> SACAgent:
    """``k`` inner updates (the meta-training inner rule: SGD with ``cfg.inner_lr``, gradient
    clip ``cfg.inner_clip``, support batches of ``cfg.support_size`` from ``data``) on a clone
    of ``agent``: per update one critic step on the Bellman targets of the (fixed) target
    critics, and one actor step on the critics as they were before that step. ``agent`` is
    untouched. The same function fine-tunes a SAC agent (the fair baseline)."""
    a = agent.clone()
    gen = torch.Generator().manual_seed(seed)
    alpha = a.alpha
    for _ in range(k):
        b = data.sample(cfg.support_size, gen)
        y = a.critic_targets(b)
        pc = dict(a.critic.named_parameters())
        q1, q2 = a.critic(b.obs, b.act)
        gc = torch.autograd.grad(((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean(), list(pc.values()))
        pa = dict(a.actor.named_parameters())
        act, logp, mean = a.actor(b.obs)
        qa1, qa2 = a.critic(b.obs, act)
        qmin = torch.minimum(qa1, qa2)
        loss_a = (alpha * logp - qmin).mean() / a.q_scale(qmin) + a.bc_penalty(b.obs, mean)
        ga = torch.autograd.grad(loss_a, list(pa.values()))
        with torch.no_grad():
            for params_, grads in ((pc, gc), (pa, ga)):
                new = _sgd_step({n: v.detach() for n, v in params_.items()}, dict(zip(params_, grads, strict=True)), cfg)
                for n, v in params_.items():
                    v.copy_(new[n])
    return a


def adapt(agent: SACAgent, task: Task, params: SystemParams, ks: tuple[int, ...], cfg: MetaSACConfig, *,
          missions: int = 4, seed: int = 0) -> dict[int, dict[str, float]]:
    """The paper's protocol on one unseen task: collect ``D_ada`` (:func:`adaptation_data`),
    then for each k in ``ks`` run k inner updates from ``agent`` (:func:`inner_adapt`) and
    fly the task once with the deterministic adapted policy (CSI seed apart from the data's).
    Returns ``{k: {"return", "feasible", "power_w", "ee"}}``."""
    # the stochastic policy's and the critic targets' draws come from torch's global generator:
    # seeded here (and restored after), so a run is repeatable and every k starts alike
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        data = adaptation_data(agent, task, params, missions=missions, action_mode=cfg.action_mode, seed=seed)
    out: dict[int, dict[str, float]] = {}
    for k in ks:
        with torch.random.fork_rng():
            torch.manual_seed(seed + 1)
            a = inner_adapt(agent, data, k, cfg, seed=seed + 1)
        ev = evaluate_on_tasks(a.actor, params, [task], cfg.action_mode, seed=seed + 99)
        out[int(k)] = {n: float(v[0]) for n, v in ev.items()}
    return out
