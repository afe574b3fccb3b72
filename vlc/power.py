"""Power model (DESIGN 3.4): LED power (E5), circuit power, rotary-wing propulsion.

Propulsion follows Zeng, Xu, Zhang, "Energy minimization for wireless communication with
rotary-wing UAV", IEEE TWC 18(4), 2019, eq. (12):

    P(V) = P0 (1 + 3 V^2 / U_tip^2)
         + Pi (sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))^(1/2)
         + 0.5 d0 rho s A V^3

with V the horizontal speed. All functions broadcast over a leading batch and accept
numpy arrays or torch tensors (returning the same kind).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vlc._backend import is_torch, xp_of
from vlc.params import CommParams, LedParams, RotorParams


def propulsion_power_w(speed_m_s: Any, rotor: RotorParams) -> Any:
    """Propulsion power [W] at horizontal speed ``speed_m_s`` [m/s], shape [...] -> [...].

    With Zeng's table: 168.5 W in hover, 126.0 W at 10 m/s.
    """
    xp = xp_of(speed_m_s)
    v = speed_m_s if is_torch(speed_m_s) else np.asarray(speed_m_s, dtype=float)
    p0 = rotor.blade_profile_power_w
    pi = rotor.induced_power_w
    u_tip = rotor.tip_speed_m_s
    v0 = rotor.mean_induced_velocity_m_s
    v2 = v * v
    blade = p0 * (1.0 + 3.0 * v2 / u_tip**2)
    induced = pi * xp.sqrt(xp.sqrt(1.0 + v2 * v2 / (4.0 * v0**4)) - v2 / (2.0 * v0**2))
    parasite = 0.5 * rotor.fuselage_drag_ratio * rotor.air_density_kg_m3 * rotor.rotor_solidity \
        * rotor.rotor_disc_area_m2 * v2 * v
    return blade + induced + parasite


def led_power_w(precoder_a: Any, led_mask: Any, i_dc_a: Any, led: LedParams) -> Any:
    """LED power [W] (E5): V_led (zeta_amp sum_n a_n sum_k |w_nk| + phi_conv N_a I_DC).

    precoder_a: [..., N, K] amperes; led_mask: [..., N] 0/1; i_dc_a: [...] amperes.
    """
    xp = xp_of(precoder_a, led_mask, i_dc_a)
    mask = led_mask * 1.0
    swing = xp.sum(mask * xp.sum(xp.abs(precoder_a), -1), -1)
    n_active = xp.sum(mask, -1)
    return led.v_led_v * (led.zeta_amp * swing + led.phi_conv * n_active * i_dc_a)


def circuit_power_w(n_active: Any, comm: CommParams) -> Any:
    """Circuit power [W]: p_cir_fixed_w + p_cir_per_led_w N_a."""
    return comm.p_cir_fixed_w + comm.p_cir_per_led_w * n_active
