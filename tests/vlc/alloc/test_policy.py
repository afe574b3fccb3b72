"""Policy files and load_allocator: round trip, one-line errors, decide() contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vlc.alloc.common import Actor
from vlc.alloc.policy import (
    POLICY_VERSION,
    PolicyError,
    load_allocator,
    load_policy,
    model_path,
    save_policy,
)
from vlc.alloc.types import Allocator
from vlc.env import BatchedUavVlcEnv, action_dim, observation_dim
from vlc.params import SystemParams, profile


@pytest.fixture(scope="module")
def params():
    return profile("physical")


def _actor(params, mode="structured", hidden=(32, 32)):
    torch.manual_seed(0)
    return Actor(observation_dim(params), action_dim(params, mode), hidden)


def test_round_trip_and_decide(tmp_path, params):
    actor = _actor(params)
    path = save_policy(tmp_path / "p.pt", actor, params, algo="sac", action_mode="structured",
                       hidden=(32, 32), info={"command": "test"})
    pol = load_policy(path, params)
    assert isinstance(pol, Allocator)
    env = BatchedUavVlcEnv(params, 1, action_mode="structured")
    x = env.reset()
    obs = env.observation(0)
    alloc = pol.decide(obs)
    c = env.c
    assert alloc.precoder_a.shape == (c.n_leds, c.n_users)
    assert alloc.n_active == c.n_active
    assert np.all(alloc.precoder_a[~alloc.led_mask] == 0)
    # C3 holds: every row's swing is within the peak bound
    assert np.all(np.abs(alloc.precoder_a).sum(1) <= c.swing_a * (1 + 1e-6))
    assert np.linalg.norm(alloc.velocity_wish_m_s) <= params.flight.v_max_m_s * (1 + 1e-6)
    assert sorted(alloc.sic_order.tolist()) == list(range(c.n_users))
    # the same numbers as the batched actor on the env's own observation vector
    np.testing.assert_allclose(pol.act(x)[0].numpy(), actor.act_mean(x)[0].numpy(), rtol=1e-6)
    assert pol.meta["command"] == "test"


def test_adapting_a_loaded_policy_keeps_the_warm_start_trust_region(tmp_path, params):
    """A policy file stores the frozen warm-start clone and the training's bc_weight, so an
    agent built from the file (agent_from_policy, the start of the adaptation protocol) has
    the same trust region as the training run: its BC penalty at the stored actor is 0 when
    the actor equals the clone and bc_weight |tanh(mu) - ref|^2 otherwise."""
    from vlc.alloc.common import TwinQ
    from vlc.alloc.policy import agent_from_policy

    actor, ref = _actor(params), _actor(params)
    with torch.no_grad():
        for p in ref.parameters():
            p.add_(0.05)
    n_obs, n_act = observation_dim(params), action_dim(params, "structured")
    critic = TwinQ(n_obs, n_act, (32, 32))
    path = save_policy(tmp_path / "p.pt", actor, params, algo="sac", action_mode="structured", hidden=(32, 32),
                       info={"config": {"bc_weight": 4.0, "gamma": 0.9}}, critic=critic, log_alpha=-1.0,
                       reference=ref)
    agent = agent_from_policy(load_policy(path, params))
    assert agent.cfg.bc_weight == 4.0 and agent.cfg.gamma == 0.9
    assert agent.reference is not None
    for a, b in zip(agent.reference.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b)
        assert not a.requires_grad
    obs = BatchedUavVlcEnv(params, 4, action_mode="structured").reset()
    with torch.no_grad():
        mean = actor.act_mean(obs)
        want = 4.0 * ((mean - ref.act_mean(obs)) ** 2).sum(-1).mean()
        torch.testing.assert_close(agent.bc_penalty(obs, mean), want)
        assert float(want) > 0
    # a policy that is its own clone stores no second copy, and still gets its reference
    same = save_policy(tmp_path / "r.pt", actor, params, algo="sac", action_mode="structured", hidden=(32, 32),
                       critic=critic, reference=actor)
    assert torch.load(same, weights_only=False)["reference"] == "actor"
    ag = agent_from_policy(load_policy(same, params))
    for a, b in zip(ag.reference.parameters(), actor.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    # a file without a clone (older format) adapts without a trust region, as before
    bare = save_policy(tmp_path / "q.pt", actor, params, algo="sac", action_mode="structured", hidden=(32, 32),
                       critic=critic)
    assert agent_from_policy(load_policy(bare, params)).reference is None


def test_wrong_version_or_shape_is_one_line_error(tmp_path, params):
    actor = _actor(params)
    path = save_policy(tmp_path / "p.pt", actor, params, algo="sac", action_mode="structured", hidden=(32, 32))
    other = params.with_(led={"n_leds": params.led.n_leds + 1})
    with pytest.raises(PolicyError, match=r"N=\d+ LEDs") as e:
        load_policy(path, other)
    assert "\n" not in str(e.value)
    blob = torch.load(path, weights_only=True)
    blob["version"] = POLICY_VERSION + 1
    torch.save(blob, tmp_path / "v.pt")
    with pytest.raises(PolicyError, match="version") as e:
        load_policy(tmp_path / "v.pt", params)
    assert "\n" not in str(e.value)
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(PolicyError, match="not a policy file"):
        load_policy(tmp_path / "junk.pt", params)
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "missing.pt", params)


def test_load_allocator_specs(tmp_path, params):
    assert load_allocator("greedy", params).name == "greedy"
    assert load_allocator("random", params).name == "random"
    with pytest.raises(PolicyError, match="no committed sac model"):
        load_allocator("sac", params, models_dir=tmp_path)
    save_policy(model_path("sac", params, tmp_path), _actor(params), params, algo="sac",
                action_mode="structured", hidden=(32, 32))
    assert load_allocator("sac", params, models_dir=tmp_path).name == "sac"
    with pytest.raises(PolicyError, match="unknown allocator"):
        load_allocator("bogus", params)


def test_committed_models_load_for_their_parameters(params):
    """Every committed model (default copies and per-seed files ``..._s<seed>.pt``) loads with
    the parameters its name states, and was trained with exactly the current defaults (the
    demo must never fly a model trained for other parameters)."""
    import re

    from vlc.alloc.policy import MODELS_DIR

    files = sorted(MODELS_DIR.glob("*_n*_k*.pt"))
    assert files, "no committed models"
    for f in files:
        m = re.fullmatch(r"(meta-sac|sac)_(physical|paper|field|field-ambient)_n(\d+)_k(\d+)(_s\d+)?", f.stem)
        assert m is not None, f"unexpected model file name {f.name}"
        algo, prof, n, k = m.group(1), m.group(2), int(m.group(3)), int(m.group(4))
        p = profile(prof).with_(led={"n_leds": n}, comm={"n_users": k})
        pol = load_policy(f, p)
        assert pol.algo == algo
        blob = torch.load(f, map_location="cpu", weights_only=True)
        # read as this code reads it: a parameter added since the file was written takes its default
        assert SystemParams.from_dict(blob["params"]).to_dict() == p.to_dict(), f"{f.name} was trained with other parameters"


@pytest.mark.parametrize("mode", ["structured", "full"])
def test_numpy_decide_equals_batched_torch_decode(params, mode):
    """decide() (numpy, batch 1) gives the allocation the batched training code gives."""
    actor = _actor(params, mode)
    from vlc.alloc.policy import PolicyAllocator

    pol = PolicyAllocator(actor, params, action_mode=mode, algo="sac")
    env = BatchedUavVlcEnv(params, 1, action_mode=mode, seed=3)
    env.reset()
    for _ in range(25):
        obs = env.observation(0)
        a, b = pol.decide(obs), pol.decide_torch(obs)
        np.testing.assert_array_equal(a.led_mask, b.led_mask)
        np.testing.assert_allclose(a.precoder_a, b.precoder_a, rtol=2e-4, atol=1e-7)
        np.testing.assert_allclose(a.velocity_wish_m_s, b.velocity_wish_m_s, rtol=1e-4, atol=1e-5)
        if mode == "structured":
            np.testing.assert_array_equal(a.sic_order, b.sic_order)
        env.step(torch.rand(1, env.act_dim) * 2 - 1)
