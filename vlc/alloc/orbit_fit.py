"""The strongest simple adaptive alternative to Meta-SAC (docs/field.md): from one sortie, fit
the power curve's unknowns and fly the circle the fitted model says is best.

1. :func:`fit_airframe`: the slots' measured propulsion power against Zeng's P(V) at the
   airspeed V = |v_ground - wind estimate| (the executed velocity and the autopilot's wind
   estimate: what a vehicle knows), least squares over the all-up weight W and the flat-plate
   area S_FP (a grid, then a local refinement; both enter P non-linearly through v0 and
   linearly through the parasite term).
   On a profile with ambient light (field-ambient) :func:`fit_noise` also estimates the
   receivers' noise ratio from the users' rates: the user of highest SINR in a slot is the
   one decoded last (no interference left after SIC), so its SINR over the split's target is
   the design noise over the true one times ((1 + delta_d) / (1 + e))^2 (the split's robust
   factor for the design CSI bound delta_d over the estimate's true error e); times
   (1 + delta_d)^2 its inverse is kappa (1 + e)^2, and the 90th percentile over the slots (the
   brighter end: a conservative estimate) clipped to the profile's range is the estimate.
2. :func:`best_circle`: every circle of :func:`vlc.alloc.orbit_search.orbit_grid` flown in
   the MDP on this task's user layout with the *fitted* conditions (weight, drag, the
   estimated wind as a steady wind, no gusts, the design CSI bound, the estimated noise), the
   one of best mission return kept (greedy's LEDs and split on it; with ambient light every
   circle also at the SINR margins of :data:`NOISE_MARGINS_DB`, the split's way to assume a
   lower noise).

Before any sortie it flies the profile's tuned orbit (its k = 0 is the tuned orbit).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from vlc.field import G_M_S2, FieldConditions, propulsion_power_field_w
from vlc.params import RotorParams, SystemParams


def fit_airframe(records: Sequence[Mapping[str, Any]], base: RotorParams, *,
                 weight_range_n: tuple[float, float] | None = None,
                 drag_range_m2: tuple[float, float] = (0.002, 0.25)) -> tuple[float, float, float]:
    """(W [N], S_FP [m^2], rms residual [W]) fitted to the records' measured propulsion power
    (keys ``p_prop_measured_w``, ``vel_m_s`` [3], ``wind_estimate_m_s`` [2])."""
    rows = [r for r in records if r.get("vel_m_s") is not None and r.get("wind_estimate_m_s") is not None
            and r.get("p_prop_measured_w") is not None]
    if len(rows) < 3:
        raise ValueError(f"need at least 3 slots with velocity, wind estimate and measured power, got {len(rows)}")
    v = np.array([np.asarray(r["vel_m_s"], float)[:2] for r in rows])
    w = np.array([np.asarray(r["wind_estimate_m_s"], float)[:2] for r in rows])
    p = np.array([float(r["p_prop_measured_w"]) for r in rows])
    air = np.linalg.norm(v - w, axis=1)
    lo_w, hi_w = weight_range_n or (0.5 * base.aircraft_weight_n, 3.0 * base.aircraft_weight_n)

    def sse(wn: np.ndarray, s: np.ndarray) -> np.ndarray:
        pred = propulsion_power_field_w(air[None, None, :], wn[:, None, None], s[None, :, None], base)
        return ((pred - p) ** 2).sum(-1)

    wg = np.linspace(lo_w, hi_w, 121)
    sg = np.linspace(*drag_range_m2, 125)
    for _ in range(3):  # grid, then two finer grids around the best point
        e = sse(wg, sg)
        i, j = np.unravel_index(int(np.argmin(e)), e.shape)
        dw, ds = wg[1] - wg[0], sg[1] - sg[0]
        wg = np.linspace(max(lo_w, wg[i] - 2 * dw), min(hi_w, wg[i] + 2 * dw), 41)
        sg = np.linspace(max(drag_range_m2[0], sg[j] - 2 * ds), min(drag_range_m2[1], sg[j] + 2 * ds), 41)
    e = sse(wg, sg)
    i, j = np.unravel_index(int(np.argmin(e)), e.shape)
    return float(wg[i]), float(sg[j]), float(np.sqrt(e[i, j] / len(p)))


NOISE_MARGINS_DB = (0.0, -3.0, -6.0, -10.0, -15.0, -20.0)


def fit_noise(records: Sequence[Mapping[str, Any]], params: SystemParams) -> float:
    """The receivers' noise ratio estimated from one sortie's ``rates_bit_s_hz`` [K] and
    ``action_raw`` (the SINR margins, vlc/env/orbit.py; none: greedy's targets; module
    docstring, step 1); 1 on a profile without ambient light or without served slots."""
    from vlc.env.orbit import ORBIT_DIMS, margin_factor_db, margin_floor_db
    from vlc.env.spaces import EnvConstants, receiver_feedback

    fr = params.field_ranges
    if fr is None or fr.noise_rel[0] >= 1.0:
        return 1.0
    c = EnvConstants.from_params(params)
    n = params.led.n_leds
    # the split met the target for the worst CSI error of the design bound: the last-decoded
    # user's SINR / target is (1 + delta_d)^2 / ((1 + e)^2 kappa) with its estimate error e, so
    # (1 + delta_d)^2 / (SINR / target) = kappa (1 + e)^2 / ... <= kappa (1 + delta_d)^2 / 1
    robust = (1.0 + params.optics.csi_error_rel) ** 2
    ratios = []
    for r in records:
        rates, act = r.get("rates_bit_s_hz"), r.get("action_raw")
        if rates is None:
            continue
        surplus = 10.0 ** receiver_feedback(np.asarray(rates, float), c)  # SINR / gamma (clipped at 100)
        if act is not None:  # a rule without a raw action (the tuned orbit) aims at greedy's targets
            surplus = surplus / margin_factor_db(np.asarray(act, float)[n + ORBIT_DIMS:], margin_floor_db(params))
        best = float(np.max(surplus))
        if best > 1.0 / 100.0:
            ratios.append(robust / best)
    if not ratios:
        return 1.0
    return float(np.clip(np.quantile(ratios, 0.9), fr.noise_rel[0], 1.0))


def fitted_conditions(task: Any, records: Sequence[Mapping[str, Any]], params: SystemParams) -> FieldConditions:
    """The conditions the heuristic believes after one sortie: fitted weight and drag, the
    wind estimate (mean over the sortie) as a steady wind without gusts, the design CSI bound,
    the estimated noise ratio (:func:`fit_noise`)."""
    wn, s, _rms = fit_airframe(records, params.rotor)
    est = np.mean([np.asarray(r["wind_estimate_m_s"], float) for r in records
                   if r.get("wind_estimate_m_s") is not None], axis=0)
    return FieldConditions(seed=int(task.seed), payload_kg=max(0.0, (wn - params.rotor.aircraft_weight_n) / G_M_S2),
                           drag_area_m2=s, wind_mean_m_s=(float(est[0]), float(est[1])), gust_std_m_s=0.0,
                           gust_tau_s=1.0, wind_estimate_error_m_s=(0.0, 0.0),
                           csi_error_rel=params.optics.csi_error_rel, noise_rel=fit_noise(records, params))


def best_circle(task: Any, conditions: FieldConditions, params: SystemParams, *, seed: int = 0) -> Any:
    """The :class:`~vlc.alloc.orbit_search.ResidualAllocator` of the circle with the best
    mission return on ``task``'s layout under ``conditions`` (the MDP as the model)."""
    from vlc.alloc.orbit_search import (
        ResidualAllocator,
        actions_for,
        full_action,
        margin_raw,
        orbit_grid,
        search,
    )
    from vlc.env.orbit import margin_floor_db

    circles = orbit_grid(params)
    model_task = replace(task, conditions=conditions)
    floor = margin_floor_db(params)
    margins = [m for m in NOISE_MARGINS_DB if m >= floor - 1e-9] if conditions.noise_rel < 1.0 else [0.0]
    acts = np.concatenate([actions_for(params, circles, np.full(1, margin_raw(m, floor))) for m in margins], 1)
    res = search(params, [model_task], acts, seed=seed)
    best = int(np.argmax(res["return"][0]))
    circle, m = circles[best % len(circles)], margins[best // len(circles)]
    return ResidualAllocator(params, full_action(circle, params, margin_raw(m, floor)), name="orbit-fit")
