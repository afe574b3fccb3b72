"""The smooth energy term against the exact propulsion model in vlc.power."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from planner.energy import hover_power_w, max_error_w, smooth_power_w
from vlc.params import profile
from vlc.power import propulsion_power_w


@pytest.mark.parametrize("name", ["physical", "paper"])
def test_smooth_power_is_close_to_zeng(name):
    rotor = profile(name).rotor
    v = np.linspace(0.0, 10.0, 10001)  # 1 mm/s grid over [0, V_max]
    err = smooth_power_w(v * v, rotor, 0.1) - propulsion_power_w(v, rotor)
    bound = max_error_w(rotor, 0.1, 10.0)
    assert err.min() >= -1e-9  # never below the exact power
    assert err.max() <= bound + 1e-9
    assert err[0] == pytest.approx(0.0, abs=1e-9)  # equal in hover
    # bound by hand: c3 ((V^2 + eps^2)^1.5 - eps^3 - V^3) <= c3 1.5 eps^2 V
    c3 = 0.5 * rotor.fuselage_drag_ratio * rotor.air_density_kg_m3 * rotor.rotor_solidity \
        * rotor.rotor_disc_area_m2
    assert bound <= c3 * 1.5 * 0.1**2 * 10.0
    assert bound / propulsion_power_w(10.0, rotor) < 2e-5


def test_physical_numbers():
    rotor = profile("physical").rotor
    assert hover_power_w(rotor) == pytest.approx(168.48, abs=0.01)  # P0 + Pi (DESIGN 3.4)
    # c3 = 0.5 * 0.6 * 1.225 * 0.05 * 0.503 = 9.2426e-3; e(10) = c3 * 0.14900 = 1.377e-3 W
    assert max_error_w(rotor, 0.1, 10.0) == pytest.approx(1.377e-3, rel=1e-3)


def test_smooth_power_is_twice_differentiable_at_hover():
    rotor = profile("physical").rotor
    v = ca.SX.sym("v", 3)
    p = smooth_power_w(v[0] ** 2 + v[1] ** 2, rotor, 0.1, ca.sqrt)
    g = ca.Function("g", [v], [ca.gradient(p, v), ca.hessian(p, v)[0]])
    for point in ([0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.0, 0.0, 5.0], [30.0, 40.0, 0.0], [1e4, 0, 0]):
        grad, hess = (np.asarray(x) for x in g(point))
        assert np.all(np.isfinite(grad)) and np.all(np.isfinite(hess)), point
    grad0, hess0 = (np.asarray(x) for x in g([0.0, 0.0, 0.0]))
    np.testing.assert_allclose(grad0, 0.0, atol=1e-12)  # symmetric minimum/maximum at hover
    # d2P/dvx2 at 0 = 2 dP/d(V^2) = 2 (3 P0 / U^2 - Pi / (4 v0^2) + 1.5 c3 eps)
    c3 = 0.5 * rotor.fuselage_drag_ratio * rotor.air_density_kg_m3 * rotor.rotor_solidity \
        * rotor.rotor_disc_area_m2
    expect = 2 * (3 * rotor.blade_profile_power_w / rotor.tip_speed_m_s**2
                  - rotor.induced_power_w / (4 * rotor.mean_induced_velocity_m_s**2) + 1.5 * c3 * 0.1)
    assert hess0[0, 0] == pytest.approx(expect, rel=1e-9)
