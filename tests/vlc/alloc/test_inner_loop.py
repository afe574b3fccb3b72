"""The inner loops take the right sign: one small inner step descends its own loss.

- Meta-SAC's MAML inner update (vlc/alloc/meta_sac.py ``inner_adapt``) on a committed model
  and a task it never saw: with a step small enough to be in the linear regime, the support
  batch's Bellman loss (critics) and the actor's inner loss both fall (gradient descent: to
  first order the change is -lr |g|^2 < 0). A sign-flipped update raises both.
- The context inner loop (vlc/alloc/cavia.py): one step on phi lowers the support's inner
  loss, for both inner losses.
- On the 2-D point task (vlc/alloc/point_nav.py; the committed checkpoint is made by
  ``python -m vlc.alloc.point_nav``, its command in the file): one inner step on one earlier
  mission of a new goal raises the return of the next (paired over 40 new goals, the 95 %
  interval of the mean gain above 0), and the same step with the wrong sign does not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from vlc.alloc.cavia import CaviaConfig, ContextAgent
from vlc.alloc.common import Batch
from vlc.alloc.meta_sac import MetaSACConfig, adaptation_data, inner_adapt
from vlc.alloc.policy import agent_from_policy, load_policy, model_path
from vlc.alloc.train import heldout_tasks
from vlc.experiments.stats import mean_ci
from vlc.params import profile

POINT_CKPT = Path(__file__).parent / "data" / "point_nav_cavia.pt"


def _losses(agent, b, y, eps):
    q1, q2 = agent.critic(b.obs, b.act)
    lc = float(((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean())
    act, logp, mean = agent.actor(b.obs, eps)
    return lc, act, logp, mean


def test_meta_sac_inner_step_descends_on_a_committed_model():
    params = profile("physical").with_(led={"n_leds": 10})
    pol = load_policy(model_path("meta-sac", params), params)
    agent = agent_from_policy(pol)
    task = heldout_tasks(params, 200)[-2]
    data = adaptation_data(agent, task, params, missions=1, action_mode=pol.action_mode, seed=5)
    cfg = MetaSACConfig(inner_lr=1e-4, inner_clip=0.0, support_size=64, action_mode=pol.action_mode,
                        hidden=pol.hidden)
    seed = 11
    # replay inner_adapt's draws: its batch (generator seeded `seed`), then the global generator's
    # next-state actions (critic_targets) and the actor's own noise, in that order
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        b = data.sample(cfg.support_size, torch.Generator().manual_seed(seed))
        y = agent.critic_targets(b)
        eps = torch.randn(b.obs.shape[0], agent.n_act)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        adapted = inner_adapt(agent, data, 1, cfg, seed=seed)

    def actor_loss(actor_agent, critic_agent) -> float:
        act, logp, mean = actor_agent.actor(b.obs, eps)
        q1, q2 = critic_agent.critic(b.obs, act)
        q = torch.minimum(q1, q2)
        return float((agent.alpha * logp - q).mean() / agent.q_scale(q) + agent.bc_penalty(b.obs, mean))

    with torch.no_grad():
        lc0 = _losses(agent, b, y, eps)[0]
        lc1 = _losses(adapted, b, y, eps)[0]
        la0, la1 = actor_loss(agent, agent), actor_loss(adapted, agent)
    assert lc1 < lc0, f"the critics' inner step raised their support loss ({lc0:.6g} -> {lc1:.6g})"
    assert la1 < la0, f"the actor's inner step raised its inner loss ({la0:.6g} -> {la1:.6g})"


@pytest.mark.parametrize("inner_loss", ["reward", "td"])
def test_context_inner_step_descends(inner_loss):
    torch.manual_seed(0)
    # inner_lr 0.1: a step of norm ~1e-3 (reward) / ~5e-3 (td), small enough for the first-order
    # descent, large enough to move a float32 loss of ~1 by more than its resolution (~1e-7);
    # at 1e-3 the reward step (~8e-6) changes the loss by less than one float32 ulp
    cfg = CaviaConfig(hidden=(32, 32), context_dim=3, inner_lr=0.1, inner_loss=inner_loss, inner_steps=1)
    agent = ContextAgent(5, 2, cfg)
    g = torch.Generator().manual_seed(1)
    b = Batch(torch.randn(1, 40, 5, generator=g), torch.rand(1, 40, 2, generator=g) * 2 - 1,
              torch.randn(1, 40, generator=g), torch.randn(1, 40, 5, generator=g), torch.zeros(1, 40))
    phi = agent.inner(b, 1, gen=torch.Generator().manual_seed(2))
    assert float(phi.norm()) > 0.0

    def loss(p: torch.Tensor) -> float:
        return float(agent.inner_loss(b, p.detach(), torch.Generator().manual_seed(2)).sum().detach())

    assert loss(phi) < loss(torch.zeros_like(phi)) < loss(-phi)  # the step descends; its reverse ascends


@pytest.fixture(scope="module")
def point_agent():
    from vlc.alloc.point_nav import load_agent

    assert POINT_CKPT.is_file(), f"{POINT_CKPT} missing (python -m vlc.alloc.point_nav --out ...)"
    return load_agent(POINT_CKPT)


def test_point_task_one_inner_step_raises_a_new_goals_return(point_agent):
    from vlc.alloc.point_nav import returns_after, sample_goals

    goals = sample_goals(np.random.default_rng(2026), 40)  # not the training stream (seed + 7)
    r = returns_after(point_agent, goals, (0, 1), seed=3)
    gain = mean_ci(r[1] - r[0])
    assert gain.low > 0.0, f"k = 1 does not raise the return: gain {gain.fmt()}"
    flipped = returns_after(point_agent, goals, (1,), seed=3, flip=True)[1]
    worse = mean_ci(r[1] - flipped)
    assert worse.low > 0.0, f"a sign-flipped inner step does as well as the right one: {worse.fmt()}"
