"""evaluate_slot: powers, EE and violations C1-C9 computed by hand; numpy == torch."""

import math

import numpy as np
import pytest
import torch

from vlc.channel import estimate, led_directions, los_gain
from vlc.dimming import hybrid_dimming
from vlc.params import physical
from vlc.power import propulsion_power_w
from vlc.system import CONSTRAINTS, evaluate_slot

P = physical().with_(optics={"responsivity_a_per_w": 0.5},
                     comm={"n_users": 2, "noise_var_a2": 1e-14, "r_min_bit_s_hz": 1.0},
                     led={"n_leds": 2, "dimming_eta": 0.5})
# the two-user case of test_noma on LED 0; LED 1 is off (N = 2, eta = 0.5 -> N_a = 1)
H = np.array([[1e-6, 3e-6], [2e-6, 3e-6]])
W = np.array([[0.3, 0.1], [0.0, 0.0]])
MASK = np.array([1.0, 0.0])
I_DC = 0.5  # eta N (I_0 - I_l) / N_a = 0.5 * 2 * 0.5 / 1


def test_by_hand_hover():
    m = evaluate_slot(H, H, W, MASK, I_DC, P)
    # SINR_0 = 2.25, SINR_1 = 0.1 (see test_noma)
    np.testing.assert_allclose(m.rates_bit_s_hz, [math.log2(3.25), math.log2(1.1)], rtol=1e-12)
    # P_led = V_led (zeta sum|w| + phi N_a I_DC) = 3.5 (1.2 * 0.4 + 1 * 1 * 0.5) = 3.43 W
    assert m.p_led_w == pytest.approx(3.5 * (1.2 * 0.4 + 0.5))
    # P_cir = 1 + 0.1 * 1
    assert m.p_cir_w == pytest.approx(1.1)
    assert m.p_prop_w == pytest.approx(168.484, abs=0.01)  # Zeng hover
    assert m.p_tot_w == pytest.approx(3.43 + 1.1 + m.p_prop_w)
    assert m.ee_bit_j_hz == pytest.approx((math.log2(3.25) + math.log2(1.1)) / m.p_tot_w)
    # C1: user 0 meets 1 bit/s/Hz, user 1 has log2(1.1) = 0.1375: mean shortfall
    assert m.violation[0] == pytest.approx((1 - math.log2(1.1)) / 2)
    np.testing.assert_array_equal(m.violation[1:], 0.0)
    assert not m.feasible
    assert m.n_active == 1


def test_feasible_when_rates_met():
    w = np.array([[0.45, 0.05], [0.0, 0.0]])
    # g_0 = (0.45e-6)^2 > g_1 = (0.1e-6)^2: user 1 first, SINR_1 = 0.25*1e-14/(0.25*0.81e-12+1e-14)
    m = evaluate_slot(H, H, w, MASK, I_DC, P)
    assert m.rates_bit_s_hz[1] < 1  # still infeasible: the NOMA chain needs more SNR
    p2 = P.with_(comm={"r_min_bit_s_hz": 0.01})
    m2 = evaluate_slot(H, H, w, MASK, I_DC, p2)
    assert m2.rates_bit_s_hz.min() >= 0.01 and m2.feasible


def test_each_violation_by_hand():
    p = P.with_(comm={"r_min_bit_s_hz": 0.0, "p_max_w": 4.0})
    # C2: P_led + P_cir = 3.43 + 1.1 = 4.53 > 4 -> (4.53 - 4) / 4
    m = evaluate_slot(H, H, W, MASK, I_DC, p)
    assert m.violation[1] == pytest.approx(0.53 / 4)
    # C3: swing = min(0.5, 0.5) = 0.5, row 0 sum 0.8 -> excess 0.3 / (I_h - I_l = 1)
    w3 = np.array([[0.6, 0.2], [5.0, 5.0]])  # LED 1 is off: its row does not count
    m = evaluate_slot(H, H, w3, MASK, I_DC, P.with_(comm={"r_min_bit_s_hz": 0.0, "p_max_w": 1e3}))
    assert m.violation[2] == pytest.approx(0.3)
    # C4-C7 from motion: box (-60..60, -60..60, 5..40), V_max 10, a_max 6, tau 1
    pos = np.array([0.0, 70.0, 15.0])  # 10 m north of the box: 10 / 120
    vel = np.array([12.0, 0.0, 0.0])  # 12 m/s: (12 - 10) / 10
    prev = np.array([4.0, 0.0, 0.0])  # |dv| = 8 > 6: (8 - 6) / 6
    nxt = pos + vel + np.array([0.0, 0.0, 3.0])  # 3 m off the dynamics: 3 / 10
    m = evaluate_slot(H, H, W, MASK, I_DC, P.with_(comm={"r_min_bit_s_hz": 0.0}),
                      pos_m=pos, vel_m_s=vel, prev_vel_m_s=prev, next_pos_m=nxt)
    np.testing.assert_allclose(m.violation[3:7], [0.3, 10 / 120, 2 / 6, 2 / 10], rtol=1e-12)
    assert m.p_prop_w == pytest.approx(propulsion_power_w(12.0, P.rotor))  # horizontal speed
    # C8: I_DC = 0.4 serves eta = 1 * 0.4 / (2 * 0.5) = 0.4 instead of 0.5 -> 0.2
    m = evaluate_slot(H, H, W, MASK, 0.4, P)
    assert m.violation[7] == pytest.approx(0.2)
    # two LEDs on at I_DC = 0.5 serve eta = 1.0 -> 1.0
    m = evaluate_slot(H, H, W, np.array([1.0, 1.0]), I_DC, P)
    assert m.violation[7] == pytest.approx(1.0)
    # C9: a fractional mask [1, 0.3] is 0.3 away from {0, 1} on LED 1 -> mean 0.15
    m = evaluate_slot(H, H, W, np.array([1.0, 0.3]), I_DC, P)
    assert m.violation[8] == pytest.approx(0.15)
    assert len(CONSTRAINTS) == 9


def _random_batch(rng, b=16, k=5, n=10):
    p = physical().with_(comm={"n_users": k}, led={"n_leds": n})
    dirs = led_directions(n, p.optics.led_tilt_deg)
    uav = rng.uniform([-5, -5, 8], [5, 5, 20], size=(b, 3))
    users = rng.uniform([-10, -10, 0], [10, 10, 0], size=(b, k, 3))
    h = los_gain(uav, users, dirs, p.optics)
    hh = estimate(h, rng, p.optics)
    n_a, i_dc = hybrid_dimming(p.led.dimming_eta, n, p.led)
    mask = np.zeros((b, n))
    for i in range(b):
        mask[i, rng.choice(n, n_a, replace=False)] = 1
    w = rng.uniform(-1, 1, size=(b, n, k)) * (0.5 / k)
    vel = rng.uniform(-8, 8, size=(b, 3))
    return p, (h, hh, w, mask, i_dc), dict(pos_m=uav, vel_m_s=vel, prev_vel_m_s=vel * 0.5)


@pytest.mark.parametrize("dtype,rtol", [(torch.float64, 1e-10), (torch.float32, 2e-4)])
def test_numpy_torch_agree(rng, dtype, rtol):
    p, args, kw = _random_batch(rng)
    m_np = evaluate_slot(*args, p, **kw)
    targs = [torch.tensor(a, dtype=dtype) for a in args[:4]] + [args[4]]
    tkw = {k: torch.tensor(v, dtype=dtype) for k, v in kw.items()}
    m_t = evaluate_slot(*targs, p, **tkw)
    m_fast = evaluate_slot(*targs, p, **tkw, validate=False)
    for name in ("rates_bit_s_hz", "sum_rate_bit_s_hz", "p_led_w", "p_cir_w", "p_prop_w",
                 "p_tot_w", "ee_bit_j_hz", "violation"):
        a, t = getattr(m_np, name), getattr(m_t, name)
        assert isinstance(t, torch.Tensor) and t.dtype == dtype, name
        np.testing.assert_allclose(t.double().numpy(), a, rtol=rtol, atol=rtol * 1e-3, err_msg=name)
        assert torch.equal(getattr(m_fast, name), t)
    np.testing.assert_array_equal(m_t.feasible.numpy(), m_np.feasible)


def test_bad_arguments():
    with pytest.raises(ValueError, match="h_hat"):
        evaluate_slot(H, H[:1], W, MASK, I_DC, P)
    with pytest.raises(ValueError, match="n_leds"):
        evaluate_slot(H[:, :1], H[:, :1], W[:1], MASK[:1], I_DC, P)
    with pytest.raises(ValueError, match="pos_m"):
        evaluate_slot(H, H, W, MASK, I_DC, P, pos_m=np.array([np.nan, 0.0, 10.0]))
    with pytest.raises(ValueError, match="vel_m_s"):
        evaluate_slot(H, H, W, MASK, I_DC, P, vel_m_s=np.zeros(2))
    with pytest.raises(ValueError, match="speed_m_s"):
        evaluate_slot(H, H, W, MASK, I_DC, P, speed_m_s=-1.0)
    with pytest.raises(ValueError, match="i_dc_a"):
        evaluate_slot(H, H, W, MASK, math.nan, P)
