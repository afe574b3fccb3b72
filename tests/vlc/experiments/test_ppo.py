"""PPO baseline: tiny training, save/load round trip, input checks, global RNG untouched."""

import numpy as np
import pytest
import torch

from vlc.alloc.ppo import PPOConfig, load_ppo, train_ppo
from vlc.env import UavVlcEnv
from vlc.experiments.claims import propulsion_range, transmit_power_range
from vlc.params import profile


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    p = profile("physical").with_(led={"n_leds": 4})
    out = tmp_path_factory.mktemp("ppo") / "ppo_tiny"
    cfg = PPOConfig(n_envs=4, n_steps=32, batch_size=64, n_epochs=2, hidden=(32, 32))
    np_state = np.random.get_state()[1].copy()
    torch_state = torch.get_rng_state().clone()
    alloc, hist = train_ppo(p, 256, seed=1, cfg=cfg, out_path=out)
    assert np.array_equal(np.random.get_state()[1], np_state)  # global RNGs restored
    assert torch.equal(torch.get_rng_state(), torch_state)
    return p, out, alloc, hist


def test_history_records_episodes_and_power(trained):
    p, _, _, hist = trained
    # 256 steps with 4 missions of L = 60 slots: 240 steps finish one batch of 4 episodes
    assert len(hist) == 1 and hist[0]["episodes"] == 4.0
    # P_tot per slot = P_prop + P_led + P_cir. Propulsion at speeds in [0, V_max = 10 m/s]
    # lies in [126.02, 168.48] W (Zeng's table; least at V_max); at N = 4 hybrid dimming
    # lights N_a = 2 LEDs at I_DC = 0.5 A: bias 3.5 W + circuit 1.2 W, plus at most
    # 3.5 V * 1.2 * 2 * 0.5 A = 4.2 W of swing, so P_led + P_cir lies in [4.7, 8.9] W.
    # The recorded mean must lie in [130.72, 177.38] W (P_tx or the reward alone would not).
    lo_tx, hi_tx = transmit_power_range(p)
    assert (lo_tx, hi_tx) == pytest.approx((4.7, 8.9))
    hover, cruise, _ = propulsion_range(p.rotor, p.flight.v_max_m_s)
    assert cruise + lo_tx <= hist[0]["p_tot_w"] <= hover + hi_tx
    # the feasible fraction is a count of slots over 4 missions x 60 slots
    assert hist[0]["feasible"] * 240 == pytest.approx(round(hist[0]["feasible"] * 240), abs=1e-9)


def test_save_load_round_trip_gives_the_same_decisions(trained):
    p, out, alloc, _ = trained
    loaded = load_ppo(out.with_suffix(".zip"), p)
    assert loaded.action_mode == alloc.action_mode == "common-beam"  # the committed SAC models' mode
    env = UavVlcEnv(p)
    env.reset(seed=0)
    for _ in range(3):
        obs = env.observation()
        a, b = alloc.decide(obs), loaded.decide(obs)
        np.testing.assert_allclose(a.precoder_a, b.precoder_a)
        np.testing.assert_allclose(a.velocity_wish_m_s, b.velocity_wish_m_s)
        assert a.source == "ppo" and a.n_active == env.c.n_active
        env.step_allocation(a)


def test_wrong_size_and_missing_file_are_clear_errors(trained, tmp_path):
    p, out, _, _ = trained
    with pytest.raises(ValueError, match="N=4, K=4"):
        load_ppo(out.with_suffix(".zip"), p.with_(led={"n_leds": 10}))
    with pytest.raises(FileNotFoundError, match="no PPO model"):
        load_ppo(tmp_path / "nothing.zip", p)
    with pytest.raises(ValueError, match="below one rollout"):
        train_ppo(p, 10, cfg=PPOConfig(n_envs=4, n_steps=32))


def test_time_limit_stops_training_at_the_budget(tmp_path):
    """The budget of the committed PPO models is wall time, like the SAC runs' --time-limit:
    with a clock that advances 1 s per reading and a 2 s limit, training stops after the
    first transition batch whose check sees 2 s passed (the start reads the clock once, each
    check once: the third reading), far below the 100 000 steps asked, and the file records
    the steps actually done and the held-out scores."""
    import itertools
    import json

    p = profile("physical").with_(led={"n_leds": 4})
    ticks = itertools.count()
    cfg = PPOConfig(n_envs=4, n_steps=32, batch_size=64, n_epochs=1, hidden=(16, 16))
    train_ppo(p, 100_000, seed=1, cfg=cfg, out_path=tmp_path / "ppo_t", time_limit_s=2.0,
              clock=lambda: float(next(ticks)))
    meta = json.loads((tmp_path / "ppo_t.json").read_text())
    assert meta["total_steps"] == 2 * cfg.n_envs  # two steps of 4 missions: checks at t = 1, 2
    assert meta["time_limit_s"] == 2.0 and meta["action_mode"] == "common-beam"
    assert set(meta["eval"]) == {"return", "feasible", "power_w", "ee", "val_return"}
