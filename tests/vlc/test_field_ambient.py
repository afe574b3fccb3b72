"""The field-ambient profile (docs/field.md, "ambient light"): the receivers' noise drawn per
sortie, the margin floor that lets the split assume it, and the receivers' feedback that
carries it to Meta-SAC's context. Expected values are derived from the formulas cited in
each test, not read off the code."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from vlc import noma
from vlc.env import BatchedUavVlcEnv, sample_task, sample_tasks
from vlc.env.orbit import margin_factor_db, margin_floor_db
from vlc.env.spaces import EnvConstants, receiver_feedback
from vlc.field import FieldConditions, sample_conditions
from vlc.params import FieldRanges, profile


def _gains(k: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    g = np.random.default_rng(seed)
    return g.uniform(1e-6, 1e-5, (k, n)), g.uniform(0.0, 0.05, (n, k))


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_one_user_snr_scales_by_the_inverse_noise_ratio(backend):
    # K = 1: SINR = S^2 / sigma'^2 with sigma'^2 = noise_rel sigma^2 (no interference), so the
    # SINR at noise_rel kappa is the SINR at 1 divided by kappa, for each element of a batch
    p = profile("field-ambient")
    h, w = _gains(1, 10, 0)
    kappa = np.array([1.0, 0.5, 0.01])
    hb, wb = np.repeat(h[None], 3, 0), np.repeat(w[None], 3, 0)
    mask = np.ones((3, 10))
    if backend == "torch":
        hb, wb, mask, kappa_in = (torch.as_tensor(x) for x in (hb, wb, mask, kappa))
    else:
        kappa_in = kappa
    q1 = np.asarray(noma.sinr(hb, wb, mask, p.comm, p.optics))
    qk = np.asarray(noma.sinr(hb, wb, mask, p.comm, p.optics, noise_rel=kappa_in))
    np.testing.assert_allclose(qk[:, 0], q1[:, 0] / kappa, rtol=1e-10)


def test_with_two_users_only_the_noise_term_scales():
    # K = 2, SIC: the user decoded last sees no interference (SINR ~ 1 / kappa); the first sees
    # S^2 / (I + kappa sigma^2): 1 / SINR(kappa) - 1 / SINR(1) = (kappa - 1) sigma^2 / S^2, and
    # S^2 / sigma^2 is that user's SINR without interference, SINR(1) * (I + sigma^2) / sigma^2.
    p = profile("field-ambient")
    h, w = _gains(2, 10, 3)
    mask = np.ones(10)
    order = np.array([0, 1])  # user 0 decoded first (sees user 1's stream), user 1 last
    q1 = noma.sinr(h, w, mask, p.comm, p.optics, order=order)
    kappa = 0.1
    qk = noma.sinr(h, w, mask, p.comm, p.optics, order=order, noise_rel=kappa)
    np.testing.assert_allclose(qk[1], q1[1] / kappa, rtol=1e-10)
    c = (p.optics.responsivity_a_per_w * p.optics.eo_efficiency_w_per_a) ** 2
    s2 = c * float(h[0] @ w[:, 0]) ** 2 / p.comm.noise_var_a2  # user 0's own stream in noise units
    np.testing.assert_allclose(1.0 / qk[0] - 1.0 / q1[0], (kappa - 1.0) / s2, rtol=1e-8)


def test_the_field_profile_keeps_its_tasks_and_the_ambient_one_adds_the_noise_last():
    pf, pa = profile("field"), profile("field-ambient")
    assert pf.field_ranges is not None and pf.field_ranges.noise_rel == (1.0, 1.0)
    for seed in range(50):
        cf, ca = sample_conditions(seed, pf), sample_conditions(seed, pa)
        assert cf.noise_rel == 1.0
        assert replace(ca, noise_rel=1.0) == cf  # drawn last: every other condition is the field profile's
        assert 0.01 <= ca.noise_rel <= 1.0
    # log-uniform over [0.01, 1]: E[ln kappa] = ln(0.01) / 2, sd ln(100) / sqrt(12); 4 standard errors
    logs = np.log([sample_conditions(s, pa).noise_rel for s in range(2000)])
    assert abs(logs.mean() - math.log(0.01) / 2) < 4 * math.log(100) / math.sqrt(12) / math.sqrt(2000)


def test_records_before_the_noise_read_as_the_design_noise_and_bad_values_are_named():
    d = sample_conditions(4, profile("field")).to_dict()
    d.pop("noise_rel")
    assert FieldConditions.from_dict(d).noise_rel == 1.0
    with pytest.raises(ValueError, match=r"noise_rel must be > 0, got -0\.5"):
        FieldConditions.from_dict({**d, "noise_rel": -0.5})
    with pytest.raises(ValueError, match=r"noise_rel must be 0 < min <= max <= 1.*\(0.1, 2.0\)"):
        FieldRanges(noise_rel=(0.1, 2.0))


def test_the_margin_floor_reaches_the_darkest_sortie():
    # a = -1 -> the floor: -3 dB without ambient light, 10 log10(0.01) = -20 dB with it;
    # a >= 0 keeps +3 dB per unit on every profile
    assert margin_floor_db(profile("field")) == -3.0 and margin_floor_db(profile("physical")) == -3.0
    fa = margin_floor_db(profile("field-ambient"))
    assert fa == pytest.approx(-20.0)
    a = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(margin_factor_db(a, fa), 10.0 ** (np.array([-20.0, -10.0, 0.0, 1.5, 3.0]) / 10))
    np.testing.assert_allclose(margin_factor_db(a), 10.0 ** (np.array([-3.0, -1.5, 0.0, 1.5, 3.0]) / 10))
    np.testing.assert_allclose(margin_factor_db(torch.as_tensor(a), fa).numpy(), margin_factor_db(a, fa))


def test_receiver_feedback_is_the_sinr_over_the_target_in_tens_of_db():
    c = EnvConstants.from_params(profile("field-ambient"))
    gamma = c.sinr_min  # 2^R_min - 1 (Shannon)
    rates = np.log2(1.0 + gamma * np.array([10.0, 1.0, 0.1, 1e-6, 1e4]))  # SINR = 10, 1, 0.1 ... x gamma
    rates = np.append(rates, 0.0)  # an unserved user
    fb = receiver_feedback(rates, c)
    np.testing.assert_allclose(fb, [1.0, 0.0, -1.0, -1.0, 2.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(receiver_feedback(torch.as_tensor(rates), c).numpy(), fb, atol=1e-9)


def test_a_darker_sortie_serves_the_same_decisions_at_higher_rates_and_the_same_power():
    pa = profile("field-ambient").with_(led={"n_leds": 10})
    tasks = sample_tasks(np.random.default_rng(5), pa, 6)
    bright = [replace(t, conditions=replace(t.conditions, noise_rel=1.0)) for t in tasks]
    out = []
    for ts in (tasks, bright):
        env = BatchedUavVlcEnv(pa, len(ts), action_mode="orbit-residual", dtype=torch.float64, seed=11)
        env.reset(ts)
        _o, _r, _d, info = env.step(torch.zeros(len(ts), env.act_dim, dtype=torch.float64))
        out.append(info)
    m_dark, m_bright = out[0]["metrics"], out[1]["metrics"]
    torch.testing.assert_close(m_dark.p_tot_w, m_bright.p_tot_w)  # the noise changes no decision
    assert bool((m_dark.rates_bit_s_hz >= m_bright.rates_bit_s_hz - 1e-12).all())
    served = m_bright.rates_bit_s_hz > 0
    kappa = torch.as_tensor([t.conditions.noise_rel for t in tasks], dtype=torch.float64)
    # every served user's SINR grows by at most 1 / kappa (only its noise term shrinks)
    q_d, q_b = torch.exp2(m_dark.rates_bit_s_hz) - 1, torch.exp2(m_bright.rates_bit_s_hz) - 1
    ratio = torch.where(served, q_d / q_b.clamp_min(1e-300), torch.ones_like(q_d))
    assert bool((ratio <= 1.0 / kappa[:, None] * (1 + 1e-9)).all())
    assert out[0]["feedback"].shape == (6, 4)


def test_the_companion_scores_a_slot_with_the_sorties_noise():
    from companion.users import SimulatedUsers

    pa = profile("field-ambient")
    u = SimulatedUsers(pa, seed=3)
    assert u.noise_rel == pytest.approx(sample_task(np.random.default_rng(3), pa).conditions.noise_rel)
    ch = u.channel(0, np.array([0.0, 0.0, 30.0]))
    assert ch.noise_rel == u.noise_rel and u.at_position(ch, np.array([1.0, 0.0, 30.0])).noise_rel == u.noise_rel
    assert SimulatedUsers(profile("field"), seed=3).noise_rel is None  # the design noise: nothing changes
