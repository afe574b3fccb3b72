"""Meta-SAC with a context inner loop (CAVIA: Zintgraf et al. 2019, "Fast context adaptation via
meta-learning"), the field profile's Meta-SAC (docs/field.md).

The actor, the twin critics and a reward model take a small context vector phi beside their
inputs: ``pi(a | s, phi)``, ``Q_j(s, a, phi)``, ``R(s, a, s', phi)``. The inner loop adapts
only phi, from phi_0 = 0, on a *support* batch of one task, by k plain gradient steps

    phi_{i+1} = phi_i - beta * grad_phi L_in(phi_i; support)

with beta a learned step per context dimension (Meta-SGD, Li et al. 2017, on the context;
no clipping, no fixed norm). ``inner_loss="reward"`` (default): L_in is the reward model's
squared error on the support transitions; what differs between tasks here is what the
rewards say (the power the vehicle measured, the point's distance to its goal), so this is
the task identification the context needs, as in CAVIA's supervised inner loop (and as the
reward decoders of VariBAD / PEARL). With ``feedback`` (the ``field-ambient`` profile) the
reward model also predicts the receivers' feedback of each slot (the users' SINR over their
target, :func:`vlc.env.spaces.receiver_feedback`), which the environment reports in
``info["feedback"]`` and a flown sortie records as its rates: the rewards of a sortie whose
users were all served do not depend on the receivers' noise, their SINRs do, so this is how
a sortie's ambient light reaches the context. ``inner_loss="td"``: L_in is the critics' Bellman loss
with the targets from the adapted networks (the actor and the target critics at phi_i).
The support is one mission of the task (what a vehicle has after one sortie); the *query* is
a later mission of the same task, flown with the context adapted on the support (the second
sortie). The outer update (Adam) is the reward model's loss of the query at phi_k (second
order: the gradient flows through the inner steps into the reward model and beta) and SAC's
losses of the query at phi_k (critic targets from the adapted networks), plus the same at
phi = 0 on the support, so that the unadapted policy is the best one that does not know the
task.

A task lives ``task_missions`` missions: the first is flown at phi = 0, each later one with
phi adapted on the previous mission. :func:`adapt_context` is the deployment's adaptation
(deterministic given a seed, milliseconds); the policy file stores the adapted phi
(:mod:`vlc.alloc.policy`), so the numpy actor flies it without torch.

The trainer is generic over a batched environment with ``reset(tasks) -> obs``,
``step(act) -> (obs, reward, done, info)`` and a task sampler: the UAV-VLC MDP, and the 2-D
point that navigates to a hidden goal (:mod:`vlc.alloc.point_nav`, the MAML paper's family),
on which the tests show that the inner steps raise a new task's return.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from vlc.alloc.common import Actor, Batch, mlp, polyak
from vlc.alloc.sac import SACAgent, SACConfig


@dataclass(frozen=True)
class CaviaConfig(SACConfig):
    """SAC's hyper-parameters plus the context inner loop's."""

    context_dim: int = 8
    n_tasks: int = 32  # tasks flown in parallel (one mission each per env step)
    task_missions: int = 2  # missions per task: the first at phi = 0, the others adapted on the one before
    generations: int = 8  # task generations kept in the replay (each n_tasks x task_missions missions)
    meta_batch: int = 8  # tasks per meta-update
    support_size: int = 64  # samples of the support mission per task per meta-update
    query_size: int = 64
    inner_steps: int = 5  # k of the inner loop in meta-training (and by default at adaptation)
    inner_lr: float = 1.0  # initial beta (learned per context dimension)
    learn_inner_lr: bool = True
    inner_loss: str = "reward"  # "reward": the reward model's error; "td": the critics' Bellman loss
    model_hidden: tuple[int, ...] = (64, 64)  # the reward model's layers
    # the reward model also predicts the receivers' feedback of each slot (vlc.env.spaces.receiver_feedback)
    # when the environment reports it: the support's SINRs, not only its rewards, reach the context
    feedback: bool = False
    # where the trust region holds the actor to its warm-start clone: "every-context" (at phi = 0
    # and at the adapted phi, the default) or "unadapted" (at phi = 0 only: the adapted policy
    # may leave the clone where its critics say so)
    trust_region: str = "every-context"
    updates_per_step: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("context_dim", "n_tasks", "task_missions", "generations", "meta_batch", "support_size",
                     "query_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"CaviaConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.task_missions < 2:
            raise ValueError(f"CaviaConfig.task_missions must be >= 2 (support and query), got {self.task_missions}")
        if self.inner_steps < 0 or not self.inner_lr > 0:
            raise ValueError("CaviaConfig.inner_steps must be >= 0 and inner_lr > 0")
        if self.trust_region not in ("every-context", "unadapted"):
            raise ValueError(f"CaviaConfig.trust_region must be 'every-context' or 'unadapted', got {self.trust_region!r}")
        if self.inner_loss not in ("reward", "td"):
            raise ValueError(f"CaviaConfig.inner_loss must be 'reward' or 'td', got {self.inner_loss!r}")
        if self.meta_batch > self.n_tasks * self.generations:
            raise ValueError(f"CaviaConfig.meta_batch={self.meta_batch} exceeds the tasks kept")


class ContextAgent:
    """A :class:`SACAgent` on inputs ``[obs, phi]`` plus the learned inner step ``beta``."""

    def __init__(self, n_obs: int, n_act: int, cfg: CaviaConfig, n_fb: int = 0) -> None:
        """``n_fb``: feedback entries the reward model predicts beside the reward (0: none)."""
        self.cfg, self.n_obs, self.n_act, self.dim = cfg, n_obs, n_act, cfg.context_dim
        self.n_fb = int(n_fb)
        self.sac = SACAgent(n_obs + cfg.context_dim, n_act, cfg)
        self.reward_model = mlp(2 * n_obs + n_act + cfg.context_dim, 1 + self.n_fb, cfg.model_hidden)
        self.log_beta = torch.full((cfg.context_dim,), float(np.log(cfg.inner_lr)), requires_grad=cfg.learn_inner_lr)
        extra = [self.log_beta] if cfg.learn_inner_lr else []
        self.model_opt = torch.optim.Adam([*self.reward_model.parameters(), *extra], lr=cfg.critic_lr)

    # the SAC pieces, for the warm start and the trainers
    @property
    def actor(self) -> Actor:
        return self.sac.actor

    @property
    def beta(self) -> torch.Tensor:
        return self.log_beta.exp()

    @staticmethod
    def cat(obs: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """``[obs, phi]`` with phi [..., C] broadcast over obs' sample axis ([T, B, O] with [T, C])."""
        if phi.ndim == obs.ndim - 1:
            phi = phi.unsqueeze(-2).expand(*obs.shape[:-1], phi.shape[-1])
        return torch.cat([obs, phi.to(obs.dtype)], -1)

    def zeros(self, *lead: int) -> torch.Tensor:
        return torch.zeros(*lead, self.dim)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, phi: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self.sac.act(self.cat(obs, phi), deterministic)

    @torch.no_grad()
    def targets(self, b: Batch, phi: torch.Tensor, eps: torch.Tensor | None = None) -> torch.Tensor:
        """Bellman targets of batch ``b`` [..., B] with the actor and target critics at ``phi``."""
        nxt = self.cat(b.next_obs, phi)
        a2, logp2, _ = self.sac.actor(nxt, eps)
        q1, q2 = self.sac.critic_target(nxt, a2)
        return b.rew + self.cfg.gamma * (1.0 - b.done) * (torch.minimum(q1, q2) - self.sac.alpha * logp2)

    def critic_loss(self, b: Batch, phi: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Bellman loss per task [...] (mean over the batch axis)."""
        q1, q2 = self.sac.critic(self.cat(b.obs, phi), b.act)
        return ((q1 - y) ** 2).mean(-1) + ((q2 - y) ** 2).mean(-1)

    def reward_loss(self, b: Batch, phi: torch.Tensor) -> torch.Tensor:
        """The reward model's squared error per task [...] (mean over the batch axis); with
        feedback, plus its mean squared error on the K feedback entries."""
        x = torch.cat([self.cat(b.obs, phi), b.act, b.next_obs], -1)
        out = self.reward_model(x)
        loss = ((out[..., 0] - b.rew) ** 2).mean(-1)
        if self.n_fb:
            if b.fb is None:
                raise ValueError("this reward model predicts the receivers' feedback: the batch has none")
            loss = loss + ((out[..., 1:] - b.fb) ** 2).mean(-1).mean(-1)
        return loss

    def inner_loss(self, sup: Batch, phi: torch.Tensor, gen: torch.Generator | None) -> torch.Tensor:
        """L_in per task [T] at ``phi`` (see the module docstring)."""
        if self.cfg.inner_loss == "reward":
            return self.reward_loss(sup, phi)
        eps = None if gen is None else torch.randn(*sup.act.shape, generator=gen)
        return self.critic_loss(sup, phi, self.targets(sup, phi.detach(), eps))

    def inner(self, sup: Batch, k: int, *, create_graph: bool = False,
              gen: torch.Generator | None = None) -> torch.Tensor:
        """phi_k [T, C] after ``k`` inner steps from 0 on support ``sup`` ([T, B, *])."""
        t = sup.obs.shape[0]
        phi = torch.zeros(t, self.dim, requires_grad=True)
        beta = self.beta if create_graph else self.beta.detach()
        for _ in range(k):
            loss = self.inner_loss(sup, phi, gen).sum()
            (g,) = torch.autograd.grad(loss, phi, create_graph=create_graph)
            phi = phi - beta * g
            if not create_graph:
                phi = phi.detach().requires_grad_(True)
        return phi if create_graph else phi.detach()

    def actor_loss(self, obs: torch.Tensor, phi: torch.Tensor, trust: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """SAC's actor loss at context phi; with ``trust`` the trust region: the warm-start clone
        at phi = 0 (the demonstrator, whatever the context)."""
        x = self.cat(obs, phi)
        a, logp, mean = self.sac.actor(x)
        q1, q2 = self.sac.critic(x, a)
        qmin = torch.minimum(q1, q2)
        bc = torch.zeros(())
        if trust and self.sac.reference is not None and self.cfg.bc_weight > 0:
            with torch.no_grad():
                ref = self.sac.reference.act_mean(self.cat(obs, torch.zeros_like(phi)))
            bc = self.cfg.bc_weight * ((mean - ref) ** 2).sum(-1).mean()
        return (self.sac.alpha * logp - qmin).mean() / self.sac.q_scale(qmin) + bc, logp

    def update(self, sup: Batch, qry: Batch, actor: bool = True) -> dict[str, float]:
        """One meta-update from support and query batches of T tasks ([T, B, *])."""
        s = self.sac
        t = sup.obs.shape[0]
        phi = self.inner(sup, self.cfg.inner_steps, create_graph=True)
        zero = self.zeros(t)
        # the reward model (and beta) through the inner steps; the critics at the adapted phi
        # (second order through the inner steps with the "td" inner loss)
        lm = self.reward_loss(qry, phi).mean() + self.reward_loss(sup, zero).mean()
        y_q = self.targets(qry, phi.detach())
        y_s = self.targets(sup, zero)
        phi_c = phi if self.cfg.inner_loss == "td" else phi.detach()
        lc = self.critic_loss(qry, phi_c, y_q).mean() + self.critic_loss(sup, zero, y_s).mean()
        s.critic_opt.zero_grad(set_to_none=True)
        self.model_opt.zero_grad(set_to_none=True)
        (lc + lm).backward()
        s.critic_opt.step()
        self.model_opt.step()
        out = {"loss/critic": lc.item(), "loss/reward_model": lm.item(), "beta": float(self.beta.detach().mean()),
               "phi_norm": float(phi.detach().norm(dim=-1).mean())}
        if actor:
            la_q, logp_q = self.actor_loss(qry.obs, phi.detach(), trust=self.cfg.trust_region == "every-context")
            la_s, logp_s = self.actor_loss(sup.obs, zero)
            la = la_q + la_s
            s.actor_opt.zero_grad(set_to_none=True)
            la.backward()
            s.actor_opt.step()
            logp = torch.cat([logp_q.detach().reshape(-1), logp_s.detach().reshape(-1)])
            alpha_loss = -(s.log_alpha * (logp.mean() + s.target_entropy))
            s.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            s.alpha_opt.step()
            out["loss/actor"] = la.item()
        polyak(s.critic_target, s.critic, self.cfg.tau)
        out["alpha"] = s.alpha.item()
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"sac": self.sac.state_dict(), "log_beta": self.log_beta.detach().clone(),
                "reward_model": self.reward_model.state_dict(), "model_opt": self.model_opt.state_dict()}

    def load_state_dict(self, d: dict[str, Any], optimizers: bool = True) -> None:
        self.sac.load_state_dict(d["sac"], optimizers=optimizers)
        self.reward_model.load_state_dict(d["reward_model"])
        with torch.no_grad():
            self.log_beta.copy_(d["log_beta"])
        if optimizers and d.get("model_opt") is not None:
            self.model_opt.load_state_dict(d["model_opt"])


def adapt_context(agent: ContextAgent, data: Batch, k: int, seed: int = 0) -> np.ndarray:
    """The deployment's adaptation: phi [C] after ``k`` inner steps on one task's transitions
    ``data`` ([B, *], e.g. one recorded sortie), deterministic given ``seed`` (the target
    actions' noise). k = 0 gives phi = 0."""
    sup = data.map(lambda x: x[None])
    gen = torch.Generator().manual_seed(int(seed))
    return agent.inner(sup, int(k), gen=gen)[0].numpy().astype(np.float32)


class _MissionStore:
    """Transitions by (generation, task, mission, slot): [G, T, M, L, *]."""

    def __init__(self, g: int, t: int, m: int, length: int, n_obs: int, n_act: int, n_fb: int = 0) -> None:
        shape = (g, t, m, length)
        self.fb = torch.zeros(*shape, n_fb) if n_fb else None
        self.obs = torch.zeros(*shape, n_obs)
        self.act = torch.zeros(*shape, n_act)
        self.rew = torch.zeros(shape)
        self.next_obs = torch.zeros(*shape, n_obs)
        self.done = torch.zeros(shape)
        self.complete = torch.zeros(g, dtype=torch.bool)  # every mission of the generation flown
        self.length = length

    def sample(self, gen_idx: torch.Tensor, task_idx: torch.Tensor, mission: int, n: int,
               rng: torch.Generator) -> Batch:
        slot = torch.randint(0, self.length, (len(gen_idx), n), generator=rng)
        g, t = gen_idx[:, None].expand_as(slot), task_idx[:, None].expand_as(slot)
        return Batch(self.obs[g, t, mission, slot], self.act[g, t, mission, slot], self.rew[g, t, mission, slot],
                     self.next_obs[g, t, mission, slot], self.done[g, t, mission, slot],
                     None if self.fb is None else self.fb[g, t, mission, slot])

    def mission(self, gen: int, mission: int) -> Batch:
        """Every task's whole mission ``mission`` of generation ``gen``: [T, L, *]."""
        return Batch(self.obs[gen, :, mission], self.act[gen, :, mission], self.rew[gen, :, mission],
                     self.next_obs[gen, :, mission], self.done[gen, :, mission],
                     None if self.fb is None else self.fb[gen, :, mission])


class CaviaTrainer:
    """Meta-training loop: ``n_tasks`` tasks fly ``task_missions`` missions each (the first at
    phi = 0, the next with phi adapted on the previous one), then a new generation of tasks.
    :meth:`iteration` = one env step of every mission plus ``updates_per_step`` meta-updates.

    ``make_env(n_envs, seed)`` builds the batched env, ``sample_tasks(rng, n)`` draws tasks,
    ``warm(agent)`` (optional) warm-starts the actor (at phi = 0) and returns statistics."""

    algo = "meta-sac"

    def __init__(self, cfg: CaviaConfig, make_env: Callable[[int, int], Any],
                 sample_tasks: Callable[[np.random.Generator, int], list[Any]], n_slots: int, seed: int = 0,
                 warm: Callable[[ContextAgent], dict[str, float]] | None = None) -> None:
        self.cfg, self.seed, self.n_slots = cfg, int(seed), int(n_slots)
        torch.manual_seed(self.seed)
        self.env = make_env(cfg.n_tasks, self.seed)
        self.n_obs, self.n_act = int(self.env.obs_dim), int(self.env.act_dim)
        self.n_fb = int(getattr(self.env, "feedback_dim", 0)) if cfg.feedback else 0
        self.agent = ContextAgent(self.n_obs, self.n_act, cfg, self.n_fb)
        self.sample_tasks = sample_tasks
        self.task_rng = np.random.default_rng(self.seed + 7)
        self.gen = torch.Generator().manual_seed(self.seed + 1)
        self.store = _MissionStore(cfg.generations, cfg.n_tasks, cfg.task_missions, self.n_slots,
                                   self.n_obs, self.n_act, self.n_fb)
        self.warm_fn = warm
        self.warm_stats: dict[str, float] | None = None if warm is not None else {}
        self.env_steps = self.updates = self.episodes = 0
        self.generation = 0  # index into the ring of the store
        self.mission = 0
        self.slot = 0
        self._new_generation()

    def ensure_warm(self) -> None:
        if self.warm_stats is None:
            self.warm_stats = self.warm_fn(self.agent) if (self.warm_fn and self.env_steps == 0) else {}

    def _new_generation(self) -> None:
        self.tasks = self.sample_tasks(self.task_rng, self.cfg.n_tasks)
        self.store.complete[self.generation] = False
        self.mission = 0
        self._start_mission()

    def _start_mission(self) -> None:
        self.obs = self.env.reset(self.tasks)
        self.slot = 0
        if self.mission == 0:
            self.phi = self.agent.zeros(self.cfg.n_tasks)
        else:  # adapted on the previous mission of each task
            sup = self.store.mission(self.generation, self.mission - 1)
            self.phi = self.agent.inner(sup, self.cfg.inner_steps, gen=self.gen)
        self._ep: dict[str, Any] = {"ret": torch.zeros(self.cfg.n_tasks), "feas": 0.0, "p": 0.0, "n": 0}

    def iteration(self) -> dict[str, float]:
        self.ensure_warm()
        cfg, st, g, m = self.cfg, self.store, self.generation, self.mission
        act = self.agent.act(self.obs, self.phi)
        nxt, r, done, info = self.env.step(act)
        s = self.slot
        st.obs[g, :, m, s], st.act[g, :, m, s], st.rew[g, :, m, s] = self.obs, act, r
        st.next_obs[g, :, m, s], st.done[g, :, m, s] = nxt, done.float()
        if st.fb is not None:
            st.fb[g, :, m, s] = info["feedback"]
        self._ep["ret"] += r
        if "metrics" in info:
            self._ep["feas"] += float(info["metrics"].feasible.float().mean())
            self._ep["p"] += float(info["metrics"].p_tot_w.mean())
        self._ep["n"] += 1
        self.env_steps += cfg.n_tasks
        self.obs, self.slot = nxt, s + 1
        out: dict[str, float] = {}
        if self.env_steps >= cfg.learning_starts and bool(st.complete.any()):
            ready = torch.nonzero(st.complete).flatten()
            for _ in range(cfg.updates_per_step):
                pick = torch.randint(0, len(ready) * cfg.n_tasks, (cfg.meta_batch,), generator=self.gen)
                gi, ti = ready[pick // cfg.n_tasks], pick % cfg.n_tasks
                # support and query from different missions of the same tasks (m_s < m_q)
                mq = int(torch.randint(1, cfg.task_missions, (1,), generator=self.gen))
                ms = int(torch.randint(0, mq, (1,), generator=self.gen))
                sup = st.sample(gi, ti, ms, cfg.support_size, self.gen)
                qry = st.sample(gi, ti, mq, cfg.query_size, self.gen)
                out = self.agent.update(sup, qry, actor=self.updates >= cfg.actor_delay)
                self.updates += 1
        if self.slot >= self.n_slots:
            n = max(self._ep["n"], 1)
            out.update({"train/return": float(self._ep["ret"].mean()), "train/feasible": self._ep["feas"] / n,
                        "train/power_w": self._ep["p"] / n, "train/mission": float(self.mission)})
            self.episodes += cfg.n_tasks
            self.mission += 1
            if self.mission >= cfg.task_missions:
                st.complete[g] = True
                self.generation = (g + 1) % cfg.generations
                self._new_generation()
            else:
                self._start_mission()
        return out

    def policy_actor(self) -> Actor:
        return self.agent.actor

    def state_dict(self) -> dict[str, Any]:
        st = self.store
        return {"agent": self.agent.state_dict(),
                "store": {k: getattr(st, k).clone() for k in ("obs", "act", "rew", "next_obs", "done", "complete", "fb")
                          if getattr(st, k) is not None},
                "env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
                "generation": self.generation, "gen": self.gen.get_state(),
                "task_rng": self.task_rng.bit_generator.state, "torch_rng": torch.get_rng_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.agent.load_state_dict(d["agent"])
        self.warm_stats = {}
        for k, v in d["store"].items():
            getattr(self.store, k).copy_(v)
        self.env_steps, self.updates, self.episodes = int(d["env_steps"]), int(d["updates"]), int(d["episodes"])
        self.generation = int(d["generation"])
        self.gen.set_state(d["gen"])
        self.task_rng.bit_generator.state = d["task_rng"]
        torch.set_rng_state(d["torch_rng"])
        self._new_generation()


def clone_agent(agent: ContextAgent) -> ContextAgent:
    other = ContextAgent(agent.n_obs, agent.n_act, agent.cfg, agent.n_fb)
    other.load_state_dict(copy.deepcopy(agent.state_dict()), optimizers=False)
    if agent.sac.reference is not None:
        other.sac.reference = copy.deepcopy(agent.sac.reference)
    return other


class _PadContext(torch.nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, torch.zeros(*x.shape[:-1], self.dim, dtype=x.dtype)], -1)


class ZeroContextActor(torch.nn.Module):
    """The context actor seen at phi = 0 (the same parameters): what the warm start clones."""

    def __init__(self, actor: Actor, dim: int) -> None:
        super().__init__()
        self.n_act = actor.n_act
        self.trunk = torch.nn.Sequential(_PadContext(dim), actor.trunk)

    @torch.no_grad()
    def act_mean(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.trunk(obs)[..., : self.n_act])


def warm_start_context(agent: ContextAgent, params: Any, cfg: CaviaConfig, seed: int) -> dict[str, float]:
    """Clone ``cfg.warm_start``'s behaviour into the actor at phi = 0 (vlc/alloc/warmstart.py)
    and keep the clone as the trust region's reference."""
    if cfg.warm_start == "none":
        return {}
    from vlc.alloc.warmstart import warm_start

    _o, _a, stats = warm_start(ZeroContextActor(agent.actor, agent.dim), params, cfg.warm_start,  # type: ignore[arg-type]
                               n_tasks=cfg.warm_tasks, steps=cfg.warm_steps, action_mode=cfg.action_mode,
                               seed=seed, dagger_rounds=cfg.dagger_rounds)
    agent.sac.reference = copy.deepcopy(agent.sac.actor).requires_grad_(False)
    agent.sac.reset_optimizers()
    return stats


def evaluate_context(agent: ContextAgent, params: Any, tasks: list[Any], action_mode: str, k: int,
                     seed: int = 0, explore_support: bool = False) -> dict[str, dict[str, torch.Tensor]]:
    """Two sorties per task: sortie 1 at phi = 0 (deterministic, or stochastic with
    ``explore_support``; CSI seed ``seed + 7919``), ``k`` inner steps on it, then sortie 2
    (CSI seed ``seed``) flown both at phi = 0 and at the adapted phi. Returns
    ``{"k0": ..., "adapted": ...}``, each per-task [T] return, feasible, power_w, ee."""
    from vlc.env import BatchedUavVlcEnv, TaskBatch

    n = len(tasks)
    tb = TaskBatch.from_tasks(tasks, params=params)
    env = BatchedUavVlcEnv(params, n, action_mode=action_mode, seed=seed + 7919)  # type: ignore[arg-type]
    obs = env.reset(tb)
    zero = agent.zeros(n)
    rows = []
    for _ in range(params.flight.n_slots):
        act = agent.act(obs, zero, deterministic=not explore_support)
        nxt, r, done, info = env.step(act)
        rows.append((obs, act, r, nxt, done.float(), info["feedback"] if agent.n_fb else r))
        obs = nxt
    cols = [torch.stack([row[j] for row in rows], 1) for j in range(6)]
    sup = Batch(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5] if agent.n_fb else None)
    phi = agent.inner(sup, int(k), gen=torch.Generator().manual_seed(seed)) if k > 0 else zero
    out = {}
    for name, ctx in (("k0", zero), ("adapted", phi)):
        env = BatchedUavVlcEnv(params, n, action_mode=action_mode, seed=seed)  # type: ignore[arg-type]
        obs = env.reset(tb)
        acc = {key: torch.zeros(n) for key in ("return", "feasible", "power_w", "ee")}
        for _ in range(params.flight.n_slots):
            obs, r, _d, info = env.step(agent.act(obs, ctx, deterministic=True))
            m = info["metrics"]
            acc["return"] += r
            acc["feasible"] += m.feasible.float()
            acc["power_w"] += m.p_tot_w
            acc["ee"] += m.ee_bit_j_hz
        for key in ("feasible", "power_w", "ee"):
            acc[key] /= params.flight.n_slots
        out[name] = acc
    return out
