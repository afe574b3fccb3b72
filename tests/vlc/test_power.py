"""Propulsion model against the numbers of Zeng, Xu, Zhang (TWC 2019), Table I / Fig. 2."""

import numpy as np
import pytest
import torch

from vlc.params import RotorParams, physical
from vlc.power import circuit_power_w, led_power_w, propulsion_power_w


def test_zeng_constants():
    r = RotorParams()
    # P0 = 0.012/8 * 1.225 * 0.05 * 0.503 * 300^3 * 0.4^3 = 79.86 W
    assert r.blade_profile_power_w == pytest.approx(79.86, abs=0.01)
    # Pi = 1.1 * 20^1.5 / sqrt(2 * 1.225 * 0.503) = 88.63 W
    assert r.induced_power_w == pytest.approx(88.63, abs=0.01)
    assert r.tip_speed_m_s == pytest.approx(120.0)
    # v0 = sqrt(20 / (2 * 1.225 * 0.503)) = 4.03 m/s (Zeng, Sec. VI)
    assert r.mean_induced_velocity_m_s == pytest.approx(4.03, abs=0.01)


def test_zeng_hover_and_cruise():
    r = RotorParams()
    assert propulsion_power_w(0.0, r) == pytest.approx(168.49, abs=0.05)
    assert propulsion_power_w(10.0, r) == pytest.approx(126.0, abs=0.1)


def test_numpy_torch_agree():
    r = RotorParams()
    v = np.linspace(0, 30, 31)
    p_np = propulsion_power_w(v, r)
    p_t = propulsion_power_w(torch.tensor(v, dtype=torch.float64), r)
    np.testing.assert_allclose(p_t.numpy(), p_np, rtol=1e-12)


def test_led_and_circuit_power_by_hand():
    p = physical()
    w = np.array([[0.1, -0.2], [0.3, 0.0], [0.5, 0.5]])  # [N=3, K=2] A
    mask = np.array([1.0, 1.0, 0.0])
    # V_led (1.2 * (0.3 + 0.3) + 1.0 * 2 * 0.5) = 3.5 * (0.72 + 1.0) = 6.02 W
    assert led_power_w(w, mask, 0.5, p.led) == pytest.approx(3.5 * (1.2 * 0.6 + 1.0), rel=1e-12)
    assert circuit_power_w(2, p.comm) == pytest.approx(p.comm.p_cir_fixed_w + 2 * p.comm.p_cir_per_led_w)
