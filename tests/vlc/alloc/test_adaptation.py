"""Meta-adaptation (the paper's protocol) moves the policy, by the amount the SGD rule says.

The issue this guards against: an inner step of 1e-3 with the gradient clipped to norm 1
moves the actor by at most 1e-3 (against an actor norm of ~10), so "adaptation" changed
nothing. The inner step is p' = p - inner_lr * g * min(1, clip / |g|), so one step moves the
parameters by exactly inner_lr * min(|g|, clip): the tests compute g independently with
autograd and check that number, and that it exceeds the old rule's ceiling of
1e-3 * 1 = 1e-3 on a committed model and a task it has never seen.
"""

from __future__ import annotations

import math

import pytest
import torch

from vlc.alloc.meta_sac import MetaSACConfig, adapt, adaptation_data, inner_adapt
from vlc.alloc.policy import MODELS_DIR, agent_from_policy, load_policy, model_path
from vlc.alloc.train import heldout_tasks
from vlc.params import profile

OLD_CEILING = 1e-3 * 1.0  # old inner_lr times old clip: the most one old inner step could move


def _norm(xs) -> float:
    return math.sqrt(sum(float((x * x).sum()) for x in xs))


def _actor_grad(agent, batch) -> list[torch.Tensor]:
    """The actor's inner-loss gradient on ``batch``, computed here from the loss's definition
    (SAC's alpha log pi - min Q over the critics, divided by mean |Q| and plus the trust
    region when the model has one), with the same noise draw as inner_adapt."""
    params_ = list(agent.actor.parameters())
    agent.critic_targets(batch)  # inner_adapt draws the next-state actions first (same noise order)
    act, logp, mean = agent.actor(batch.obs)
    q1, q2 = agent.critic(batch.obs, act)
    q = torch.minimum(q1, q2)
    loss = (agent.alpha * logp - q).mean() / agent.q_scale(q) + agent.bc_penalty(batch.obs, mean)
    return list(torch.autograd.grad(loss, params_))


@pytest.fixture(scope="module")
def params():
    return profile("physical").with_(led={"n_leds": 10})


@pytest.fixture(scope="module")
def setup(params):
    path = model_path("meta-sac", params)
    assert path.is_file(), f"committed model {path.name} missing from {MODELS_DIR}"
    pol = load_policy(path, params)
    agent = agent_from_policy(pol)
    task = heldout_tasks(params, 200)[-1]  # unseen: the tail of the held-out stream
    data = adaptation_data(agent, task, params, missions=2, action_mode=pol.action_mode, seed=3)
    cfg_info = pol.meta.get("config", {})
    cfg = MetaSACConfig(inner_lr=cfg_info.get("inner_lr", MetaSACConfig.inner_lr),
                        inner_clip=cfg_info.get("inner_clip", MetaSACConfig.inner_clip),
                        action_mode=pol.action_mode, hidden=pol.hidden)
    return pol, agent, task, data, cfg


def test_one_inner_step_moves_the_actor_by_inner_lr_times_the_gradient_norm(setup):
    _pol, agent, _task, data, cfg = setup
    before = [p.detach().clone() for p in agent.actor.parameters()]
    # the batch and noise inner_adapt will draw: same generator seed, same order of draws
    # (the clone's network initialisation, the next-state actions, then the actions)
    gen = torch.Generator().manual_seed(7)
    batch = data.sample(cfg.support_size, gen)
    torch.manual_seed(11)
    g = _actor_grad(agent.clone(), batch)
    gnorm = _norm(g)
    expected = cfg.inner_lr * min(gnorm, cfg.inner_clip) if cfg.inner_clip > 0 else cfg.inner_lr * gnorm
    torch.manual_seed(11)
    adapted = inner_adapt(agent, data, 1, cfg, seed=7)
    moved = _norm([a.detach() - b for a, b in zip(adapted.actor.parameters(), before, strict=True)])
    assert moved == pytest.approx(expected, rel=1e-3), (moved, expected, gnorm)
    assert moved > 10 * OLD_CEILING, f"one inner step moved the actor by {moved:.2e} only"
    # adaptation works on a clone: the meta-trained initialisation is untouched
    assert all(torch.equal(b, p) for b, p in zip(before, agent.actor.parameters(), strict=True))


def test_the_critics_move_too_and_k_steps_move_further(setup):
    _pol, agent, _task, data, cfg = setup
    c0 = [p.detach().clone() for p in agent.critic.parameters()]
    a1, a5 = inner_adapt(agent, data, 1, cfg, seed=1), inner_adapt(agent, data, 5, cfg, seed=1)
    d1 = _norm([p.detach() - q for p, q in zip(a1.critic.parameters(), c0, strict=True)])
    d5 = _norm([p.detach() - q for p, q in zip(a5.critic.parameters(), c0, strict=True)])
    assert d1 > 10 * OLD_CEILING and d5 > d1


def test_protocol_returns_every_k_with_finite_metrics(setup, params):
    _pol, agent, task, _data, cfg = setup
    out = adapt(agent, task, params, (0, 1), cfg, missions=2, seed=0)
    assert set(out) == {0, 1}
    for v in out.values():
        assert 0.0 <= v["feasible"] <= 1.0 and math.isfinite(v["return"]) and v["power_w"] > 0


def test_protocol_is_repeatable_and_leaves_the_global_generator_alone(setup, params):
    """The stochastic policy and the critic targets draw from torch's global generator; the
    protocol seeds it from ``seed`` and restores it, so the same call gives the same numbers
    (before, two runs of the adaptation benchmark differed at k = 5)."""
    _pol, agent, task, _data, cfg = setup
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    a = adapt(agent, task, params, (0, 3), cfg, missions=2, seed=7)
    assert torch.equal(torch.random.get_rng_state(), before)
    torch.manual_seed(999)  # a different global state must not matter
    b = adapt(agent, task, params, (0, 3), cfg, missions=2, seed=7)
    assert a == b
