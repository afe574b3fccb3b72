"""The common-beam precoder (vlc/env/beam.py) and the ``common-beam`` action mode: zero LED
residuals and 0 dB margins decode to greedy's allocation, torch batch equal to numpy,
admission that meets every admitted user's target exactly (the SIC recursion solved by hand
below)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vlc.alloc.baselines import GreedyAllocator
from vlc.alloc.policy import _np_decode
from vlc.alloc.warmstart import raw_action
from vlc.env import BatchedUavVlcEnv, EnvConstants, decode_action
from vlc.env.beam import BeamLimits, common_beam_np, margin_factor
from vlc.params import profile


@pytest.mark.parametrize("name", ["physical", "paper"])
def test_zero_margin_on_greedys_leds_is_greedys_precoder(name):
    p = profile(name)
    c = EnvConstants.from_params(p)
    greedy = GreedyAllocator(p)
    env = BatchedUavVlcEnv(p, 4, action_mode="common-beam", dtype=torch.float64, seed=3)
    env.reset()
    # random flight, seeded; it leaves users out of sight at times (every vote 0: the LED
    # ranking then falls back to the index, in both decoders)
    gen = torch.Generator().manual_seed(11)
    for _ in range(5):
        for i in range(4):
            obs = env.observation(i)
            g = greedy.decide(obs)
            w, order = common_beam_np(obs.csi_hat, g.led_mask, np.full(c.n_users, c.sinr_min), c.beam)
            np.testing.assert_allclose(w, g.precoder_a, rtol=1e-12, atol=0.0)
            np.testing.assert_array_equal(order, g.sic_order)
            # and the demonstrator's raw action decodes to the same allocation, both paths
            raw = raw_action(g, c, "common-beam")
            w2, mask2, _v, order2 = _np_decode(raw.astype(np.float64), np.asarray(obs.csi_hat), c, "common-beam")
            np.testing.assert_array_equal(mask2, g.led_mask)
            np.testing.assert_allclose(w2, g.precoder_a, rtol=1e-12, atol=0.0)
            np.testing.assert_array_equal(order2, g.sic_order)
            # the batched decoder (float64) too
            w3, mask3, _v3, _o3 = decode_action(torch.as_tensor(raw, dtype=torch.float64)[None],
                                                  env.h_hat[i:i + 1], c, "common-beam")
            np.testing.assert_array_equal(mask3[0].numpy() > 0.5, g.led_mask)
            np.testing.assert_allclose(w3[0].numpy(), g.precoder_a, rtol=1e-9, atol=0.0)
        env.step(torch.rand(4, env.act_dim, dtype=torch.float64, generator=gen) * 2 - 1)


@pytest.mark.parametrize("name", ["physical", "paper"])
def test_torch_batch_equals_numpy(name):
    p = profile(name)
    c = EnvConstants.from_params(p)
    env = BatchedUavVlcEnv(p, 16, action_mode="common-beam", dtype=torch.float64, seed=7)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        raw = torch.rand(16, env.act_dim, generator=gen, dtype=torch.float64) * 2 - 1
        w, mask, _v, order = decode_action(raw, env.h_hat, c, "common-beam")
        for i in range(16):
            wn, mn, _vn, on = _np_decode(raw[i].numpy(), env.h_hat[i].numpy(), c, "common-beam")
            np.testing.assert_array_equal(mask[i].numpy() > 0.5, mn)
            np.testing.assert_allclose(w[i].numpy(), wn, rtol=1e-12, atol=1e-300)
            served = wn.sum(0) > 0
            # the order of unserved users is immaterial; the served ones' order must agree
            np.testing.assert_array_equal(order[i].numpy()[np.isin(order[i].numpy(), np.flatnonzero(served))],
                                          on[np.isin(on, np.flatnonzero(served))])
        env.step(raw)


def test_admission_meets_every_admitted_target_and_stays_within_the_swing():
    """Five users with distinct gains on one LED, swing too small for all of them: the
    strongest users are admitted, each at exactly its target SINR
    p_k^2 / (sum_{stronger} p_i^2 + sigma^2 (1 + delta)^2 / (c g_k)^2) = gamma_k, the rest dark."""
    c = EnvConstants.from_params(profile("physical").with_(led={"n_leds": 1}))
    g = np.array([1e-4, 4e-4, 2e-4, 8e-4, 3e-4])  # [K] gains on the one LED
    h = g[:, None]
    gamma = np.array([1.0, 2.0, 1.5, 1.0, 3.0]) * c.sinr_min
    # every user: the same recursion by hand, strongest first (order 3, 1, 4, 2, 0)
    delta = c.params.optics.csi_error_rel
    n_eff = c.noise_amp2 * (1.0 + delta) ** 2 / g**2
    need, acc, amps = [], 0.0, {}
    for u in (3, 1, 4, 2, 0):
        pk2 = gamma[u] * (acc + n_eff[u])
        amps[u] = np.sqrt(pk2)
        acc += pk2
        need.append(sum(amps.values()))
    # a swing between what three and what four users need, P_max not binding
    cut = 0.5 * (need[2] + need[3])
    lim = BeamLimits(noise_robust_a2=c.noise_amp2 * (1.0 + delta) ** 2, swing_a=cut, headroom_w=1e9, w_per_amp=1.0)
    w, order = common_beam_np(h, np.array([True]), gamma, lim)
    amp = w[0]
    assert set(np.flatnonzero(amp > 0)) == {3, 1, 4}
    for u in (3, 1, 4):
        assert amp[u] == pytest.approx(amps[u], rel=1e-12)
    assert amp.sum() <= cut
    stronger = {3: [], 1: [3], 4: [3, 1]}
    for u, s in stronger.items():
        sinr = amp[u] ** 2 / (sum(amp[i] ** 2 for i in s) + n_eff[u])
        assert sinr == pytest.approx(gamma[u], rel=1e-12)
    assert list(order[-3:]) == [4, 1, 3]  # ascending gain: the strongest is decoded last


def test_margin_factor_has_a_zero_db_floor_and_ten_db_at_the_top():
    a = np.array([-1.0, -0.95, -0.9, 0.05, 1.0])
    np.testing.assert_allclose(margin_factor(a), [1.0, 1.0, 1.0, 10 ** 0.5, 10.0], rtol=1e-12)
    np.testing.assert_allclose(margin_factor(torch.as_tensor(a)).numpy(), margin_factor(a), rtol=1e-12)


def test_no_user_in_sight_glows_the_first_leds_in_both_decoders():
    """Every vote 0 and zero residuals: a tie over all LEDs, broken by index in the batched
    decoder as in numpy's stable argsort (the flight path); no signal (nobody to serve)."""
    c = EnvConstants.from_params(profile("physical"))
    raw = np.zeros(c.n_leds + 3 + c.n_users)
    h = np.zeros((c.n_users, c.n_leds))
    w, mask, _v, _o = _np_decode(raw, h, c, "common-beam")
    wt, mt, _vt, _ot = decode_action(torch.as_tensor(raw)[None], torch.as_tensor(h)[None], c, "common-beam")
    np.testing.assert_array_equal(mask, np.arange(c.n_leds) < c.n_active)
    np.testing.assert_array_equal(mt[0].numpy() > 0.5, mask)
    assert not w.any() and not wt.any()
