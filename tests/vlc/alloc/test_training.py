"""SAC / Meta-SAC: learning happens, the meta-gradient is what it claims, the CLI is safe."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from vlc.alloc.common import Batch, ReplayBuffer, TaskReplayBuffer
from vlc.alloc.meta_sac import MetaSACConfig, MetaSACTrainer, evaluate_on_tasks, meta_update
from vlc.alloc.policy import load_policy
from vlc.alloc.sac import SACAgent, SACConfig, SACTrainer
from vlc.alloc.train import add_arguments, heldout_tasks, run
from vlc.params import profile


@pytest.fixture(scope="module")
def params():
    return profile("physical")


def _smoke_cfg(**kw):
    base = {"hidden": (64, 64), "batch_size": 128, "n_envs": 32, "updates_per_step": 2,
            "learning_starts": 1024, "action_mode": "structured", "buffer_size": 50_000}
    base.update(kw)
    return SACConfig(**base)


def test_smoke_training_improves_held_out_return(params):
    """A seconds-long SAC run beats its own untrained policy on fixed held-out tasks."""
    torch.manual_seed(0)
    tasks = heldout_tasks(params, 16)
    tr = SACTrainer(params, _smoke_cfg(), seed=0)
    before = evaluate_on_tasks(tr.agent.actor, params, tasks, "structured", seed=1)["return"].mean()
    while tr.env_steps < 25_000:
        tr.iteration()
    after = evaluate_on_tasks(tr.agent.actor, params, tasks, "structured", seed=1)["return"].mean()
    assert float(after) > float(before) + 1.0, (float(before), float(after))


def _toy_batches(n_obs, n_act, t=3, b=16, seed=0):
    """Support and query batches of t tasks; done = 1 so the Bellman targets are the rewards
    (deterministic: no sampled next action)."""
    g = torch.Generator().manual_seed(seed)

    def mk():
        return Batch(torch.randn(t, b, n_obs, generator=g), torch.rand(t, b, n_act, generator=g) * 2 - 1,
                     -torch.rand(t, b, generator=g), torch.randn(t, b, n_obs, generator=g), torch.ones(t, b))
    return mk(), mk()


def test_first_order_meta_gradient_is_query_gradient_at_adapted_critic():
    """First order: d(query loss)/d(psi) = grad of the query loss at psi - lr grad(support loss)."""
    n_obs, n_act = 5, 3
    cfg = MetaSACConfig(hidden=(8,), n_tasks=3, meta_batch=3, inner_lr=0.05, first_order=True, refresh_tasks=1,
                        inner_clip=1e9)  # no clipping: the reference below is the plain SGD step
    torch.manual_seed(0)
    agent = SACAgent(n_obs, n_act, cfg)
    sup, qry = _toy_batches(n_obs, n_act)
    with torch.no_grad():
        y_s = agent.critic_targets(sup.map(lambda x: x.reshape(-1, *x.shape[2:]))).reshape(3, -1)
        y_q = agent.critic_targets(qry.map(lambda x: x.reshape(-1, *x.shape[2:]))).reshape(3, -1)
    # reference by hand, task by task with plain autograd
    ref = {k: torch.zeros_like(v) for k, v in agent.critic.named_parameters()}
    for t in range(3):
        import copy
        c = copy.deepcopy(agent.critic)
        q1, q2 = c(sup.obs[t], sup.act[t])
        loss = ((q1 - y_s[t]) ** 2).mean() + ((q2 - y_s[t]) ** 2).mean()
        grads = torch.autograd.grad(loss, list(c.parameters()))
        with torch.no_grad():
            for p, g in zip(c.parameters(), grads, strict=True):
                p -= cfg.inner_lr * g
        q1, q2 = c(qry.obs[t], qry.act[t])
        lq = ((q1 - y_q[t]) ** 2).mean() + ((q2 - y_q[t]) ** 2).mean()
        for (k, _), g in zip(c.named_parameters(), torch.autograd.grad(lq, list(c.parameters())), strict=True):
            ref[k] += g / 3
    # capture the gradient meta_update applies (SGD with lr 1 so the step equals the gradient)
    agent.critic_opt = torch.optim.SGD(agent.critic.parameters(), lr=1.0)
    before = {k: v.detach().clone() for k, v in agent.critic.named_parameters()}
    meta_update(agent, sup, qry, cfg)
    for k, v in agent.critic.named_parameters():
        torch.testing.assert_close(before[k] - v.detach(), ref[k], rtol=1e-4, atol=1e-6)


def test_second_order_differs_from_first_order():
    n_obs, n_act = 5, 3
    sup, qry = _toy_batches(n_obs, n_act)
    steps = {}
    for fo in (True, False):
        cfg = MetaSACConfig(hidden=(8,), n_tasks=3, meta_batch=3, inner_lr=0.5, first_order=fo, refresh_tasks=1)
        torch.manual_seed(0)
        agent = SACAgent(n_obs, n_act, cfg)
        agent.critic_opt = torch.optim.SGD(agent.critic.parameters(), lr=1.0)
        before = [p.detach().clone() for p in agent.critic.parameters()]
        meta_update(agent, sup, qry, cfg)
        steps[fo] = torch.cat([(b - p.detach()).flatten() for b, p in zip(before, agent.critic.parameters(), strict=True)])
        assert torch.isfinite(steps[fo]).all()
    assert not torch.allclose(steps[True], steps[False], rtol=1e-3, atol=1e-7)


def test_task_buffers_keep_tasks_apart():
    buf = TaskReplayBuffer(3, 2, 1, capacity=4)
    task = torch.tensor([0, 0, 1, 2, 2, 2, 2, 2])
    obs = torch.arange(8.0)[:, None].repeat(1, 2)
    buf.add(task, obs, torch.zeros(8, 1), torch.zeros(8), obs, torch.zeros(8))
    assert buf.size.tolist() == [2, 1, 4]
    b = buf.sample(torch.tensor([0, 1, 2]), 50, torch.Generator().manual_seed(0))
    assert set(b.obs[0, :, 0].tolist()) <= {0.0, 1.0}
    assert set(b.obs[1, :, 0].tolist()) == {2.0}
    assert set(b.obs[2, :, 0].tolist()) <= {4.0, 5.0, 6.0, 7.0}  # ring kept the last 4
    rb = ReplayBuffer(2, 1, 3)
    rb.add(obs[:5], torch.zeros(5, 1), torch.zeros(5), obs[:5], torch.zeros(5))
    assert rb.size == 3 and set(rb.obs[:, 0].tolist()) == {2.0, 3.0, 4.0}


def test_meta_sac_trainer_runs_and_refreshes_tasks(params):
    cfg = MetaSACConfig(hidden=(32, 32), n_tasks=4, envs_per_task=2, meta_batch=2, support_size=32,
                        query_size=32, learning_starts=200, action_mode="structured", refresh_tasks=2)
    tr = MetaSACTrainer(params, cfg, seed=0)
    seeds0 = [t.seed for t in tr.tasks]
    for _ in range(params.flight.n_slots):
        out = tr.iteration()
    assert "train/return" in out and tr.updates > 0
    assert sum(a != b for a, b in zip(seeds0, [t.seed for t in tr.tasks], strict=True)) == 2


def _args(tmp_path, *extra):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(["--algo", "sac", "--preset", "smoke", "--out", str(tmp_path / "m.pt"),
                         "--checkpoint", str(tmp_path / "ck.pt"), "--logdir", str(tmp_path / "tb"),
                         "--no-progress", *extra])


def test_train_cli_writes_policy_curve_and_resumes(tmp_path, params, capsys):
    assert run(_args(tmp_path, "--steps", "3000")) == 0
    pol = load_policy(tmp_path / "m.pt", params)
    assert pol.algo == "sac" and pol.critic_state is not None
    curve = json.loads((tmp_path / "m.json").read_text())
    assert curve["info"]["seed"] == 0 and len(curve["curve"]) >= 2
    assert any(f.name.startswith("events") for f in (tmp_path / "tb").iterdir())
    # resume to a larger budget continues from the checkpoint's step count
    assert run(_args(tmp_path, "--steps", "5000", "--resume")) == 0
    err = capsys.readouterr().err
    assert "resumed from" in err
    curve2 = json.loads((tmp_path / "m.json").read_text())
    assert curve2["info"]["env_steps"] >= 5000
    assert curve2["curve"][0] == curve["curve"][0]


def test_ctrl_c_leaves_a_usable_checkpoint(tmp_path, params, monkeypatch):
    calls = {"n": 0}
    orig = SACTrainer.iteration

    def interrupted(self):
        calls["n"] += 1
        if calls["n"] == 40:
            raise KeyboardInterrupt
        return orig(self)

    monkeypatch.setattr(SACTrainer, "iteration", interrupted)
    assert run(_args(tmp_path, "--steps", "100000")) == 130
    assert (tmp_path / "ck.pt").is_file()
    pol = load_policy(tmp_path / "m.pt", params)
    env_obs = np.zeros((params.comm.n_users, params.led.n_leds))
    from vlc.alloc.types import Observation
    alloc = pol.decide(Observation(csi_hat=env_obs, uav_pos_m=np.array(params.flight.home_m),
                                   uav_vel_m_s=np.zeros(3), slots_left=10))
    assert np.all(np.isfinite(alloc.precoder_a))
    monkeypatch.setattr(SACTrainer, "iteration", orig)
    assert run(_args(tmp_path, "--steps", "2000", "--resume")) == 0


def test_field_meta_sac_cli_trains_the_context_loop_and_adapts(tmp_path):
    """The smoke preset on the field profile: Meta-SAC is the context inner loop, the file
    carries phi = 0 and the adaptation state, and `evaluate --adapt` flies it (CI-sized)."""
    from vlc.experiments.evaluate import evaluate

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--algo", "meta-sac", "--profile", "field", "--preset", "smoke", "--steps", "1100",
                         "--eval-every", "1100", "--eval-tasks", "2", "--out", str(tmp_path / "m.pt"),
                         "--checkpoint", str(tmp_path / "ck.pt"), "--no-tensorboard", "--no-progress"])
    assert run(args) == 0
    field = profile("field")
    pol = load_policy(tmp_path / "m.npz", field)
    assert pol.action_mode == "orbit-residual" and pol.context is not None and not pol.context.any()
    info = json.loads((tmp_path / "m.json").read_text())["info"]
    assert info["updates"] > 0 and info["cpu_s"] > 0  # a task generation completed and meta-updates ran
    res = evaluate(str(tmp_path / "m.pt"), field, 2, 0, adapt=2)
    assert res.extra["adapt"]["k"] == 2 and len(res.per_task["p_tot"]) == 2
