"""The torch-free policy file (.npz): written beside every .pt, read without torch, and
decide() gives exactly the numbers of the .pt it came from."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from vlc.alloc.common import Actor
from vlc.alloc.convert import _same
from vlc.alloc.policy import (
    MODELS_DIR,
    PolicyError,
    load_allocator,
    load_policy,
    model_path,
    save_policy,
)
from vlc.env import BatchedUavVlcEnv, action_dim, observation_dim
from vlc.params import profile

# what the flight install does not have (pyproject.toml: not in the default dependencies)
NOT_ON_THE_VEHICLE = ("torch", "gymnasium", "scipy", "cvxpy", "tensorboard", "tqdm", "mavsdk",
                      "pyarrow", "matplotlib", "pandas", "polars", "stable_baselines3")


@pytest.fixture(scope="module")
def params():
    return profile("physical")


def _assert_same_allocation(a, b):
    np.testing.assert_array_equal(a.precoder_a, b.precoder_a)
    np.testing.assert_array_equal(a.led_mask, b.led_mask)
    np.testing.assert_array_equal(a.velocity_wish_m_s, b.velocity_wish_m_s)
    if a.sic_order is None:
        assert b.sic_order is None
    else:
        np.testing.assert_array_equal(a.sic_order, b.sic_order)
    assert a.i_dc_a == b.i_dc_a


@pytest.mark.parametrize("mode", ["structured", "full", "common-beam"])
def test_save_writes_an_npz_twin_that_decides_identically(tmp_path, params, mode):
    torch.manual_seed(1)
    actor = Actor(observation_dim(params), action_dim(params, mode), (32, 16))
    pt = save_policy(tmp_path / "p.pt", actor, params, algo="sac", action_mode=mode, hidden=(32, 16),
                     info={"command": "test"})
    npz = pt.with_suffix(".npz")
    assert npz.is_file()
    a, b = load_policy(pt, params), load_policy(npz, params)
    assert b.meta["command"] == "test" and b.hidden == (32, 16) and b.critic_state is None
    env = BatchedUavVlcEnv(params, 1, action_mode=mode, seed=5)
    env.reset()
    for _ in range(20):
        obs = env.observation(0)
        _assert_same_allocation(a.decide(obs), b.decide(obs))
        # and the .npz's rebuilt torch actor runs the batched reference path too
        _assert_same_allocation(a.decide_torch(obs), b.decide_torch(obs))
        env.step(torch.rand(1, env.act_dim) * 2 - 1)


def test_committed_models_have_up_to_date_npz_twins(params):
    """`uav-vlc convert-policy --check`: each committed .pt has an .npz with its exact weights
    and metadata, and both decide the same on a mission's observations."""
    pts = sorted([*MODELS_DIR.glob("meta-sac_*.pt"), *MODELS_DIR.glob("sac_*.pt")])
    assert pts
    for pt in pts:
        assert _same(pt.with_suffix(".npz"), pt), f"{pt.name}: run `uav-vlc convert-policy`"
    p = params  # the default mission's model
    a, b = load_policy(model_path("meta-sac", p), p), load_allocator("meta-sac", p)
    assert b.meta["path"].endswith(".npz")  # load_allocator prefers the torch-free file
    env = BatchedUavVlcEnv(p, 1, action_mode=a.action_mode, seed=2)
    env.reset()
    for _ in range(10):
        obs = env.observation(0)
        _assert_same_allocation(a.decide(obs), b.decide(obs))
        env.step(torch.rand(1, env.act_dim) * 2 - 1)


def test_text_file_is_not_a_policy_file(tmp_path, params):
    f = tmp_path / "notes.txt"
    f.write_text("these are notes, not weights\n")
    with pytest.raises(PolicyError, match=r"not a policy file \(expected a \.npz or \.pt") as e:
        load_allocator(str(f), params)
    assert "\n" not in str(e.value) and "KeyError" not in str(e.value)
    z = tmp_path / "other.npz"
    np.savez(z, x=np.zeros(3))  # a numpy file, but not ours
    with pytest.raises(PolicyError, match="not a policy file"):
        load_policy(z, params)


def test_flight_path_runs_without_the_research_stack():
    """A fresh interpreter in which torch, Gymnasium, SciPy, ... cannot be imported (as on
    the flight install) loads the default policy, decides a slot from simulated users and
    scores it; the physics never imports torch."""
    code = textwrap.dedent(f"""
        import sys
        for m in {NOT_ON_THE_VEHICLE!r}:
            sys.modules[m] = None  # import fails, as when the package is absent
        import numpy as np
        import vlc._backend, vlc.system, vlc.channel, vlc.noma
        from companion.app import build_params, load_policy
        from companion.config import load
        from companion.users import SimulatedUsers, observation
        import companion.fly, companion.mission, companion.demo, planner
        from vlc.system import evaluate_slot
        cfg = load(None, {{}})
        params = build_params(cfg)
        pol, _ = load_policy(cfg.mission.policy, params)
        users = SimulatedUsers(params, seed=0)
        ch = users.channel(0, np.asarray(params.flight.home_m) + [0, 0, 10])
        a = pol.decide(observation(ch, np.asarray(params.flight.home_m) + [0, 0, 10], np.zeros(3),
                                   params.flight.n_slots))
        m = evaluate_slot(ch.h_true, ch.h_hat, a.precoder_a, a.led_mask, a.i_dc_a, params, speed_m_s=0.0)
        print(pol.meta["path"].rsplit(".", 1)[1], a.n_active, bool(np.isfinite(m.p_tot_w)))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    ext, n_active, finite = r.stdout.split()
    assert ext == "npz" and int(n_active) > 0 and finite == "True"


def test_a_stale_npz_beside_a_retrained_pt_is_not_used(tmp_path, params, caplog):
    """Retraining replaces the .pt; an .npz made from the old one must not be flown."""
    torch.manual_seed(2)
    mode = "structured"
    pt = save_policy(model_path("sac", params, tmp_path), Actor(observation_dim(params), action_dim(params, mode), (8,)),
                     params, algo="sac", action_mode=mode, hidden=(8,))
    assert load_allocator("sac", params, models_dir=tmp_path).meta["path"].endswith(".npz")
    blob = torch.load(pt, weights_only=True)
    blob["actor"] = {k: v + 1.0 for k, v in blob["actor"].items()}  # "retrained", .pt only
    torch.save(blob, pt)
    pol = load_allocator("sac", params, models_dir=tmp_path)
    assert pol.meta["path"].endswith(".pt")
    assert "run `uav-vlc convert-policy`" in caplog.text
    assert not _same(pt.with_suffix(".npz"), pt)  # and `convert-policy --check` says so
