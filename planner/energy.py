"""Smooth form of Zeng's rotary-wing propulsion power for the planner's objective.

Zeng, Xu, Zhang (TWC 2019), eq. (12), with V the horizontal speed (``vlc.power`` has the
exact form):

    P(V) = P0 (1 + 3 V^2/U_tip^2) + Pi (sqrt(1 + V^4/(4 v0^4)) - V^2/(2 v0^2))^(1/2)
           + c3 V^3,    c3 = 0.5 d0 rho s A.

The first two terms are analytic functions of V^2 = vx^2 + vy^2 (the induced term is
evaluated as Pi / sqrt(sqrt(1 + x^2) + x), x = V^2/(2 v0^2), the same value without
cancellation), hence smooth in the velocity vector, also at V = 0. Only
c3 V^3 = c3 |v_h|^3 is not twice differentiable at 0 (and sqrt(vx^2 + vy^2) has no
derivative there at all). It is replaced by

    c3 ((V^2 + eps^2)^(3/2) - eps^3),

which equals c3 V^3 at V = 0, is C-infinity, and exceeds it by
e(V) = c3 ((V^2 + eps^2)^(3/2) - eps^3 - V^3), increasing in V, below c3 (3/2) eps^2 V.
With Zeng's table and eps = 0.1 m/s: e(10 m/s) = 1.4 mW against P(10 m/s) = 126 W
(relative 1.1e-5). :func:`max_error_w` returns the exact bound for a config.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vlc.params import RotorParams


def _coeffs(rotor: RotorParams) -> tuple[float, float, float, float, float]:
    c3 = 0.5 * rotor.fuselage_drag_ratio * rotor.air_density_kg_m3 * rotor.rotor_solidity \
        * rotor.rotor_disc_area_m2
    return (rotor.blade_profile_power_w, rotor.induced_power_w, rotor.tip_speed_m_s,
            rotor.mean_induced_velocity_m_s, c3)


def smooth_power_w(v2: Any, rotor: RotorParams, eps_m_s: float, sqrt: Any = np.sqrt) -> Any:
    """Smoothed propulsion power [W] from the squared horizontal speed ``v2`` [m^2/s^2].

    ``sqrt`` is the square root to use (``numpy.sqrt`` or ``casadi.sqrt``), so the same
    formula builds the CasADi objective and the numpy reference; shape [...] -> [...].
    """
    p0, pi, u_tip, v0, c3 = _coeffs(rotor)
    blade = p0 * (1.0 + 3.0 * v2 / u_tip**2)
    # sqrt(1 + x^2) - x = 1 / (sqrt(1 + x^2) + x), x = V^2 / (2 v0^2): the same value
    # without the cancellation that turns the difference into 0 (and the gradient into
    # NaN) at large speeds, which an iterate of the solver may visit.
    x = v2 / (2.0 * v0**2)
    induced = pi / sqrt(sqrt(1.0 + x * x) + x)
    e2 = eps_m_s * eps_m_s
    parasite = c3 * ((v2 + e2) * sqrt(v2 + e2) - e2 * eps_m_s)
    return blade + induced + parasite


def hover_power_w(rotor: RotorParams) -> float:
    """P(0) = P0 + Pi [W] (168.5 W with Zeng's table); the objective's power unit."""
    return rotor.blade_profile_power_w + rotor.induced_power_w


def max_error_w(rotor: RotorParams, eps_m_s: float, v_max_m_s: float) -> float:
    """max over 0 <= V <= v_max of smooth - exact power [W] (attained at v_max; >= 0)."""
    *_, c3 = _coeffs(rotor)
    v = float(v_max_m_s)
    return c3 * ((v * v + eps_m_s**2) ** 1.5 - eps_m_s**3 - v**3)
