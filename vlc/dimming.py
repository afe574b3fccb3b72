"""Hybrid (spatial + analog) dimming (DESIGN 3.2, paper Sec. II-C, erratum E10).

Given the target dimming level eta in (0, 1] and N LEDs:

    N_a  = max(1, floor(eta N + 1/2))                  (round half up, never 0: E10)
    I_DC = eta N (I_0 - I_l) / N_a + I_l, clipped to [I_l, I_h]

so that the dimming constraint C8, eta = N_a (I_DC - I_l) / (N (I_0 - I_l)), holds. The
peak constraint C3 bounds each active LED's signal swing:
sum_k |w_nk| <= min(I_DC - I_l, I_h - I_DC).
"""

from __future__ import annotations

import math
from typing import Any

from vlc._backend import is_torch, xp_of
from vlc.params import LedParams

__all__ = ["dimming_level", "hybrid_dimming", "peak_swing_a"]

# eta N is computed in floating point; 0.35 * 10 = 3.4999999999999996 must round up to 4.
_ROUND_EPS = 1e-9


def hybrid_dimming(eta: float, n_leds: int, led: LedParams) -> tuple[int, float]:
    """(N_a, I_DC [A]) for dimming level ``eta`` in (0, 1] and ``n_leds`` LEDs."""
    if isinstance(n_leds, bool) or not isinstance(n_leds, int) or n_leds < 1:
        raise ValueError(f"n_leds must be an integer >= 1, got {n_leds!r}")
    try:
        eta_f = float(eta)
    except (TypeError, ValueError):
        raise ValueError(f"eta must be a number in (0, 1], got {eta!r}") from None
    if not (math.isfinite(eta_f) and 0.0 < eta_f <= 1.0):
        raise ValueError(f"eta must be in (0, 1], got {eta!r}")
    n_active = max(1, math.floor(eta_f * n_leds + 0.5 + _ROUND_EPS))
    n_active = min(n_active, n_leds)
    i_dc = eta_f * n_leds * (led.i_dc0_a - led.i_low_a) / n_active + led.i_low_a
    i_dc = min(max(i_dc, led.i_low_a), led.i_high_a)
    return n_active, i_dc


def peak_swing_a(i_dc_a: Any, led: LedParams) -> Any:
    """C3 bound on sum_k |w_nk| [A]: min(I_DC - I_l, I_h - I_DC); float or array [...]."""
    if is_torch(i_dc_a) or hasattr(i_dc_a, "shape"):
        xp = xp_of(i_dc_a)
        return xp.minimum(i_dc_a - led.i_low_a, led.i_high_a - i_dc_a)
    return min(float(i_dc_a) - led.i_low_a, led.i_high_a - float(i_dc_a))


def dimming_level(n_active: Any, i_dc_a: Any, n_leds: int, led: LedParams) -> Any:
    """The dimming level served, N_a (I_DC - I_l) / (N (I_0 - I_l)) (left side of C8).

    ``n_active`` and ``i_dc_a`` may be floats or arrays [...]. When I_0 = I_l every
    configuration serves level 1 by convention.
    """
    span = led.i_dc0_a - led.i_low_a
    if span <= 0:
        return n_active * 0.0 + 1.0
    return n_active * (i_dc_a - led.i_low_a) / (n_leds * span)
