"""Where ``FIELD_HOME_TOLERANCE_M`` comes from: the touch-down error of the autopilot's own LAND
in the field envelope's gusts, from the linearised PX4 cascade (not from a flight's output).

PX4 lands where LAND found it (``MissionBlock::set_land_item``: the current position) and holds
that point with PositionControl (``FlightTaskAuto::_prepareLandSetpoints``), so the touch-down
error from home is the hold error at the hand-over plus the drift during the descent from
``APPROACH_ALT_M`` at MPC_LAND_SPEED. Gusts: the field profile's Dryden model at the envelope's
top wind (10 m/s): along-wind sigma, tau; cross-wind sigma, tau / 2 (vlc.field), as first-order
Markov processes. Disturbance per m/s of gust: rotor drag 0.3 1/s + the fuselage's quadratic
drag linearised at the steady wind (2 q W along, q W across, q = 0.5 rho S_FP / m), at the
draggiest, lightest airframe of the ranges (S_FP 0.12 m^2, no payload).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from companion.landing import APPROACH_ALT_M, FIELD_HOME_TOLERANCE_M
from vlc.field import G_M_S2, dryden_gust
from vlc.params import profile

# PX4 defaults (the mock's parameter table): MPC_XY_P, MPC_XY_VEL_P_ACC, MPC_XY_VEL_I_ACC,
# MPC_LAND_SPEED; the attitude response 0.15 s (the mock's VehicleLimits.attitude_tc_s)
PX4 = (0.95, 1.8, 0.4)
LAND_SPEED = 0.7
TAU_ATT = 0.15


def touchdown_errors(sigma: float, tau_g: float, k_along: float, k_cross: float, t_land: float,
                     n: int = 8000, dt: float = 0.05, burn_s: float = 60.0, seed: int = 0) -> np.ndarray:
    """Horizontal distance from home at touch-down [m], n landings: hold home in stationary
    gusts for ``burn_s``, then (LAND) hold the point reached for ``t_land`` s. Exact
    discretisation (matrix exponential; the gust's exact Ornstein-Uhlenbeck step)."""
    pos_p, vel_p, vel_i = PX4
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 2))
    for axis, (tg, k) in enumerate(((tau_g, k_along), (0.5 * tau_g, k_cross))):
        # state: position, velocity, acceleration, velocity integrator, gust; input: the reference
        a = np.array([[0.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, k],
                      [-vel_p * pos_p / TAU_ATT, -vel_p / TAU_ATT, -1.0 / TAU_ATT, 1.0 / TAU_ATT, 0.0],
                      [-vel_i * pos_p, -vel_i, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, -1.0 / tg]])
        b = np.array([0.0, 0.0, vel_p * pos_p / TAU_ATT, vel_i * pos_p, 0.0])
        m = np.zeros((6, 6))
        m[:5, :5], m[:5, 5] = a * dt, b * dt
        e = expm(m)
        f, h = e[:5, :5], e[:5, 5]
        phi = math.exp(-dt / tg)
        x = np.zeros((n, 5))
        x[:, 4] = rng.normal(0.0, sigma, n)
        ref = np.zeros(n)
        for i in range(round((burn_s + t_land) / dt)):
            if i == round(burn_s / dt):
                ref = x[:, 0].copy()  # LAND: the point where it is
            g = x[:, 4].copy()
            x = x @ f.T + np.outer(ref, h)
            x[:, 4] = phi * g + sigma * math.sqrt(1.0 - phi * phi) * rng.normal(size=n)
        out[:, axis] = x[:, 0]
    return np.hypot(out[:, 0], out[:, 1])


def test_the_field_home_tolerance_is_the_99th_percentile_of_land_in_the_envelopes_gusts() -> None:
    p = profile("field")
    sigma, tau = dryden_gust(p.field_ranges.wind_max_m_s, p.flight.home_m[2])
    wind = p.field_ranges.wind_max_m_s
    q = 0.5 * p.rotor.air_density_kg_m3 * p.field_ranges.drag_area_m2[1] * G_M_S2 / p.rotor.aircraft_weight_n
    err = touchdown_errors(sigma, tau, 0.3 + 2.0 * q * wind, 0.3 + q * wind, APPROACH_ALT_M / LAND_SPEED)
    p99 = float(np.percentile(err, 99))
    assert p99 <= FIELD_HOME_TOLERANCE_M <= p99 + 0.3  # covers it, rounded up, not a blanket
    assert float(np.percentile(err, 50)) > 0.5  # half the landings there miss half a metre
    # calm air: the same cascade lands within centimetres (the 1 m default holds)
    calm = touchdown_errors(1e-6, 1.0, 0.3, 0.3, APPROACH_ALT_M / LAND_SPEED, n=200)
    assert float(calm.max()) < 0.01


def test_the_demo_uses_it_in_the_field_conditions_only(tmp_path) -> None:
    import argparse

    from companion import config as cfgmod
    from companion.demo import add_arguments, config_overrides

    p = argparse.ArgumentParser()
    add_arguments(p)

    def tol(*argv: str) -> float:
        args = p.parse_args(["--out", str(tmp_path / "o"), *argv])
        return cfgmod.load(args.config, config_overrides(args)).mission.home_tolerance_m

    assert tol("--profile", "field") == FIELD_HOME_TOLERANCE_M
    assert tol("--field-seed", "3") == FIELD_HOME_TOLERANCE_M
    assert tol() == 1.0 and tol("--profile", "paper") == 1.0  # calm air: the default
    (tmp_path / "c.toml").write_text("[mission]\nhome_tolerance_m = 0.5\n")
    assert tol("--profile", "field", "--config", str(tmp_path / "c.toml")) == 0.5  # the operator's own
