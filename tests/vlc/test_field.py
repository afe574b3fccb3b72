"""Field conditions (vlc/field.py) and the field profile's MDP: reproducible draws, the wind,
Zeng's power on the airspeed, and the env's use of them (per-task CSI error, slot power)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vlc.env import BatchedUavVlcEnv, TaskBatch, sample_task
from vlc.field import (
    G_M_S2,
    FieldConditions,
    dryden_gust,
    propulsion_power_airspeed_w,
    propulsion_power_field_w,
    sample_conditions,
)
from vlc.params import RotorParams, SystemParams, profile
from vlc.power import propulsion_power_w


def test_profile_and_tasks_carry_the_conditions():
    p = profile("field")
    assert p.field_ranges is not None and profile("physical").field_ranges is None
    assert SystemParams.from_dict(p.to_dict()) == p
    assert "field_ranges" not in profile("physical").to_dict()  # the other profiles' dicts are unchanged
    t, t_phys = sample_task(123, p), sample_task(123, profile("physical"))
    assert t.conditions == sample_conditions(123, p)  # the same integer gives the same conditions anywhere
    assert t_phys.conditions is None
    np.testing.assert_array_equal(t.user_pos0_m, t_phys.user_pos0_m)  # and the physical profile's users
    np.testing.assert_array_equal(t.user_vel_m_s, t_phys.user_vel_m_s)


def test_draws_stay_in_their_ranges_and_round_trip():
    p = profile("field")
    fr = p.field_ranges
    for seed in range(200):
        c = sample_conditions(seed, p)
        assert 0.0 <= c.payload_kg <= fr.payload_max_kg
        assert fr.drag_area_m2[0] <= c.drag_area_m2 <= fr.drag_area_m2[1]
        assert math.hypot(*c.wind_mean_m_s) <= fr.wind_max_m_s + 1e-12
        assert fr.csi_error_rel[0] <= c.csi_error_rel <= fr.csi_error_rel[1]
        assert FieldConditions.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown field condition 'x'"):
        FieldConditions.from_dict({**sample_conditions(0, p).to_dict(), "x": 1})
    with pytest.raises(ValueError, match="must be a pair"):
        FieldConditions.from_dict({**sample_conditions(0, p).to_dict(), "wind_mean_m_s": [1.0]})


def test_dryden_low_altitude_numbers():
    # MIL-F-8785C low altitude, h = 15 m = 49.2 ft: 0.177 + 0.000823 h = 0.2175;
    # sigma_u = 0.1 W20 / 0.2175^0.4 = 0.1841 W20; L_u = 49.2 / 0.2175^1.2 ft = 93.6 m
    sigma, tau = dryden_gust(5.0, 15.0)
    assert sigma == pytest.approx(0.1 * 5.0 / 0.2175 ** 0.4, rel=1e-3)
    assert tau == pytest.approx(93.57 / 5.0, rel=1e-3)


def test_wind_is_deterministic_vectorised_and_has_the_gust_variance():
    c = sample_conditions(7, profile("field"))
    t = np.arange(0.0, 20_000.0, 0.5)
    w = c.wind_at(t)
    np.testing.assert_allclose(w[123], c.wind_at(t[123]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(w, sample_conditions(7, profile("field")).wind_at(t))
    # each axis is a sum of M cosines of amplitude sigma sqrt(2 / M): time-average variance
    # sigma^2 (the cross-wind one too), mean the steady wind
    g = w - np.asarray(c.wind_mean_m_s)
    assert np.var(g @ np.array([[1.0], [0.0]]) ) + np.var(g @ np.array([[0.0], [1.0]])) == pytest.approx(
        2 * c.gust_std_m_s ** 2, rel=0.1)
    np.testing.assert_allclose(g.mean(0), 0.0, atol=0.1 * c.gust_std_m_s + 1e-9)
    np.testing.assert_array_equal(c.wind_estimate_at(3.0), np.add(c.wind_mean_m_s, c.wind_estimate_error_m_s))
    tb = TaskBatch.from_tasks([sample_task(7, profile("field"))], torch.float64, profile("field"))
    np.testing.assert_allclose(tb.conditions.wind_at(torch.tensor(t[:50])).numpy()[0], w[:50], rtol=0, atol=1e-12)


def test_zeng_on_the_airspeed():
    base = RotorParams()
    # no wind: Zeng's P(|v|) (168.5 W hover, 126.0 W at 10 m/s, vlc/power.py)
    assert propulsion_power_airspeed_w(np.zeros(3), np.zeros(2), base) == pytest.approx(168.5, abs=0.05)
    assert propulsion_power_airspeed_w(np.array([6.0, 8.0, 1.0]), np.zeros(2), base) == pytest.approx(126.0, abs=0.05)
    # holding position in a steady 7 m/s wind is flying at 7 m/s: 132.5 W; a 5 m/s circle in it
    # averages P over airspeeds |5 u - w|: 135.9 W (Zeng's table, computed independently)
    assert propulsion_power_airspeed_w(np.zeros(2), np.array([7.0, 0.0]), base) == pytest.approx(132.5, abs=0.05)
    th = np.linspace(0.0, 2 * np.pi, 20_001)[:-1]
    circle = 5.0 * np.stack([np.cos(th), np.sin(th)], -1)
    assert propulsion_power_airspeed_w(circle, np.array([7.0, 0.0]), base).mean() == pytest.approx(135.9, abs=0.05)
    # the conditions' rotor: weight and flat-plate area
    c = FieldConditions(seed=0, payload_kg=1.0, drag_area_m2=0.06, wind_mean_m_s=(0.0, 0.0), gust_std_m_s=0.0,
                        gust_tau_s=1.0, wind_estimate_error_m_s=(0.0, 0.0), csi_error_rel=0.05)
    r = c.rotor(base)
    assert r.aircraft_weight_n == pytest.approx(20.0 + G_M_S2)
    assert r.fuselage_drag_ratio * r.rotor_solidity * r.rotor_disc_area_m2 == pytest.approx(0.06)
    v = np.linspace(0.0, 15.0, 31)
    np.testing.assert_allclose(propulsion_power_field_w(v, r.aircraft_weight_n, 0.06, base),
                               propulsion_power_w(v, r), rtol=1e-12)
    vt = torch.as_tensor(np.stack([v, np.zeros_like(v)], -1))
    np.testing.assert_allclose(propulsion_power_airspeed_w(vt, torch.tensor([1.0, -2.0], dtype=torch.float64), r).numpy(),
                               propulsion_power_airspeed_w(vt.numpy(), np.array([1.0, -2.0]), r), rtol=1e-12)


def test_env_uses_each_tasks_conditions():
    p = profile("field")
    tasks = [sample_task(s, p) for s in (3, 4, 5)]
    env = BatchedUavVlcEnv(p, 3, action_mode="orbit-residual", dtype=torch.float64, seed=2)
    obs = env.reset(tasks)
    for i, t in enumerate(tasks):  # the wind estimate is observed (its last 2 features), its error is not
        est = np.add(t.conditions.wind_mean_m_s, t.conditions.wind_estimate_error_m_s)
        np.testing.assert_allclose(obs[i, -2:].numpy(), est / 10.0, rtol=1e-12)
        np.testing.assert_allclose(env.observation(i).wind_estimate_m_s, est)
    for slot in range(3):
        h, h_hat = env.h_true.numpy(), env.h_hat.numpy()
        _o, _r, _d, info = env.step(torch.zeros(3, env.act_dim, dtype=torch.float64))
        for i, t in enumerate(tasks):
            c = t.conditions
            # CSI error within this task's bound (not the profile's design bound)
            assert np.all(np.abs(h_hat[i] - h[i]) <= c.csi_error_rel * np.abs(h[i]) + 1e-18)
            # the slot's propulsion: Zeng on the airspeed at 4 instants of the slot, averaged
            ts = slot + (np.arange(4) + 0.5) / 4
            v = info["vel_m_s"][i].numpy()
            want = np.mean([propulsion_power_airspeed_w(v, c.wind_at(tt), c.rotor(p.rotor)) for tt in ts])
            assert float(info["metrics"].p_prop_w[i]) == pytest.approx(want, rel=1e-12)
