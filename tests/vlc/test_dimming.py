"""Hybrid dimming (DESIGN 3.2, erratum E10) against hand-computed values."""

import math

import numpy as np
import pytest

from vlc.dimming import dimming_level, hybrid_dimming, peak_swing_a
from vlc.params import LedParams


def test_half_dimming_ten_leds():
    led = LedParams()  # I_l 0, I_0 0.5 A, I_h 1 A
    # N_a = floor(0.5 * 10 + 0.5) = 5; I_DC = 0.5 * 10 * 0.5 / 5 + 0 = 0.5 A = I_0
    assert hybrid_dimming(0.5, 10, led) == (5, pytest.approx(0.5))


def test_single_led_never_zero():
    led = LedParams()
    for eta in (1e-6, 0.1, 0.3, 0.49, 0.5):
        n_a, i_dc = hybrid_dimming(eta, 1, led)
        assert n_a == 1
        # I_DC = eta * 1 * 0.5 / 1: the analog domain does all the dimming
        assert i_dc == pytest.approx(eta * 0.5)


def test_round_half_up_not_bankers():
    led = LedParams()
    # eta N = 3.5 (0.35 * 10 = 3.4999999999999996 in floating point) rounds up to 4
    n_a, i_dc = hybrid_dimming(0.35, 10, led)
    assert n_a == 4
    assert i_dc == pytest.approx(3.5 * 0.5 / 4)
    assert hybrid_dimming(0.25, 10, led)[0] == 3  # 2.5 -> 3 (Python's round gives 2)
    assert hybrid_dimming(0.24, 10, led)[0] == 2  # 2.4 -> 2
    assert hybrid_dimming(1.0, 20, led) == (20, pytest.approx(0.5))


@pytest.mark.parametrize("n", [1, 2, 7, 10, 20])
@pytest.mark.parametrize("eta", [0.05, 0.33, 0.5, 0.77, 1.0])
def test_c8_holds(n, eta):
    led = LedParams(i_low_a=0.1, i_dc0_a=0.45, i_high_a=0.8)
    n_a, i_dc = hybrid_dimming(eta, n, led)
    assert 1 <= n_a <= n
    assert led.i_low_a <= i_dc <= led.i_high_a
    assert dimming_level(n_a, i_dc, n, led) == pytest.approx(eta, rel=1e-12)


def test_peak_swing():
    led = LedParams()
    assert peak_swing_a(0.5, led) == pytest.approx(0.5)  # min(0.5 - 0, 1 - 0.5)
    assert peak_swing_a(0.8, led) == pytest.approx(0.2)  # min(0.8, 0.2)
    assert peak_swing_a(0.1, led) == pytest.approx(0.1)
    np.testing.assert_allclose(peak_swing_a(np.array([0.25, 0.75]), led), [0.25, 0.25])


@pytest.mark.parametrize("eta", [0.0, -0.1, 1.01, math.nan, math.inf, "half"])
def test_bad_eta(eta):
    with pytest.raises(ValueError, match="eta"):
        hybrid_dimming(eta, 10, LedParams())


def test_bad_n_leds():
    with pytest.raises(ValueError, match="n_leds"):
        hybrid_dimming(0.5, 0, LedParams())
    with pytest.raises(ValueError, match="dimming_eta"):
        LedParams(dimming_eta=1.5)
