"""Meta-adaptation with the committed N = 10 Meta-SAC model beats SAC from scratch.

On tasks no training run has seen, the meta-trained initialisation and a freshly
initialised SAC agent get the same adaptation procedure (``vlc.alloc.meta_sac.adapt``: the
same number of env steps and SAC updates on the new task's own buffer). The goal return
is half-way between the untrained policy's and the greedy allocator's mission return on
that task (both measured here, on the same env). Several tasks and seeds, not one.
"""

from __future__ import annotations

import statistics

import pytest
import torch

from vlc.alloc.baselines import GreedyAllocator
from vlc.alloc.meta_sac import adapt
from vlc.alloc.policy import MODELS_DIR, agent_from_policy, load_policy, model_path
from vlc.alloc.sac import SACAgent, SACConfig
from vlc.alloc.train import heldout_tasks
from vlc.env import UavVlcEnv, action_dim, observation_dim
from vlc.params import profile

UPDATES, EVERY, N_TASKS = 30, 5, 3


def _mission_return(alloc, params, task, seed):
    env = UavVlcEnv(params)
    env.reset(seed=seed, options={"task": task})
    total, done = 0.0, False
    while not done:
        _, r, done, _, _ = env.step_allocation(alloc.decide(env.observation()))
        total += r
    return total


def test_meta_adaptation_reaches_goal_in_fewer_updates_than_sac_from_scratch():
    params = profile("physical").with_(led={"n_leds": 10})
    path = model_path("meta-sac", params)
    assert path.is_file(), f"committed model {path.name} missing from {MODELS_DIR}"
    pol = load_policy(path, params)
    meta = agent_from_policy(pol)
    tasks = heldout_tasks(params, 100)[-N_TASKS:]
    hits = {"meta-sac": [], "scratch": []}
    for i, task in enumerate(tasks):
        torch.manual_seed(i)
        scratch = SACAgent(observation_dim(params), action_dim(params, pol.action_mode),
                           SACConfig(hidden=pol.hidden, action_mode=pol.action_mode))
        greedy = _mission_return(GreedyAllocator(params), params, task, seed=i + 99)
        curves = {name: adapt(agent, task, params, UPDATES, eval_every=EVERY, seed=i,
                              action_mode=pol.action_mode)[1]
                  for name, agent in (("meta-sac", meta), ("scratch", scratch))}
        untrained = curves["scratch"][0][1]
        goal = 0.5 * (untrained + greedy)
        for name, c in curves.items():
            hits[name].append(next((u for u, r in c if r >= goal), UPDATES + EVERY))
    assert statistics.mean(hits["meta-sac"]) < statistics.mean(hits["scratch"]), hits


@pytest.mark.parametrize("algo", ["meta-sac", "sac"])
def test_committed_models_can_be_adapted(algo):
    params = profile("physical").with_(led={"n_leds": 10})
    agent = agent_from_policy(load_policy(model_path(algo, params), params))
    before = [p.detach().clone() for p in agent.actor.parameters()]
    task = heldout_tasks(params, 100)[-1]
    adapted, curve = adapt(agent, task, params, 3, eval_every=3, seed=0, action_mode="structured")
    assert len(curve) == 2
    # adapt works on a clone: the initialisation is untouched, the clone moved
    assert all(torch.equal(b, p) for b, p in zip(before, agent.actor.parameters(), strict=True))
    assert any(not torch.equal(b, p) for b, p in zip(before, adapted.actor.parameters(), strict=True))
