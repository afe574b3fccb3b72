"""A field-conditions mission on the real ArduCopter SITL (optional: ARDUPILOT_SITL_BIN).

The SITL flies ArduPilot's own wind set from the task's FieldConditions
(``sim_wind_params``: SIM_WIND_SPD / _DIR / _TURB, SIM_WIND_T 1), with EKF3's drag fusion on
at the coefficients the SITL prints for its ``+`` frame at start-up ("Suggested
EK3_DRAG_BCOEF_* = 17.209, EK3_DRAG_MCOEF = 0.209"), so that its WIND message carries an
estimate. The companion (the field profile, greedy) flies 60 slots with the same task's
users and CSI error, and reads WIND and the SITL's battery telemetry. Figures (tracking
error, measured battery power against the model, the wind estimate against the set wind)
go to ``figures.json`` and stdout (``-s``); the measured values are in docs/real-sitl.md.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.users import SimulatedUsers
from tests.companion.safety_harness import Observer, fly_companion
from vlc.params import profile

from .conftest import SPEEDUP, running_sitl, sim_wind_params

pytestmark = [pytest.mark.real_sitl, pytest.mark.timeout(1800)]

N_SLOTS = 60
TASK_SEED = 6  # SimulatedUsers' task 6 of the field profile: a moderate wind (below)
SITL_DRAG = {"EK3_DRAG_BCOEF_X": 17.209, "EK3_DRAG_BCOEF_Y": 17.209, "EK3_DRAG_MCOEF": 0.209}


def field_figures(run, cond, set_wind_en) -> dict:
    s = run.summary
    est = np.array([[r["wind_est_east_m_s"], r["wind_est_north_m_s"]] for r in run.slots
                    if r.get("wind_est_east_m_s") is not None])
    meas = np.array([r["p_battery_w"] for r in run.slots if r.get("p_battery_w") is not None])
    model = np.array([r["p_tot_w"] + 15.0 for r in run.slots if r.get("p_battery_w") is not None])
    last = est[-10:] if len(est) else np.zeros((0, 2))
    return {
        "slots": len(run.slots), "mission_complete": s.get("mission_complete"), "home_error_m": s.get("home_error_m"),
        "tracking_error_m_median": s.get("tracking_error_m_median"), "tracking_error_m_p95": s.get("tracking_error_m_p95"),
        "tracking_error_m_max": s.get("tracking_error_m_max"),
        "set_wind_east_north_m_s": list(set_wind_en), "conditions": cond.to_dict(),
        "wind_estimate_slots": len(est),
        "wind_estimate_first_east_north_m_s": est[0].tolist() if len(est) else None,
        "wind_estimate_last10_mean_east_north_m_s": last.mean(0).tolist() if len(last) else None,
        "wind_estimate_last10_error_m_s": float(np.linalg.norm(last.mean(0) - np.asarray(set_wind_en)))
        if len(last) else None,
        "p_battery_slots": len(meas), "mean_p_battery_w": float(meas.mean()) if len(meas) else None,
        "mean_model_p_tot_plus_avionics_w": float(model.mean()) if len(model) else None,
        "battery_over_model": float(meas.mean() / model.mean()) if len(meas) else None,
        "battery_telemetry": s.get("battery_telemetry"), "wind_estimate": s.get("wind_estimate"),
    }


async def test_field_mission_in_arducopters_own_wind(tmp_path):
    params = profile("field")
    cond = SimulatedUsers(params, seed=TASK_SEED).conditions  # the companion's task's conditions
    wind = sim_wind_params(cond)
    async with running_sitl(tmp_path, {**wind, **SITL_DRAG}) as sitl:
        obs = Observer(sitl.observer_url)
        await obs.open()
        try:
            cfg = tmp_path / "field.toml"
            cfg.write_text(f'[link]\nurl = "{sitl.companion_url}"\nconnect_timeout_s = 120.0\n'
                           f'[mission]\nprofile = "field"\nseed = {TASK_SEED}\nn_slots = {N_SLOTS}\n'
                           f'policy = "greedy"\nauto_arm = true\ntakeoff_timeout_s = 120.0\n[log]\nplots = false\n')
            run = await fly_companion(cfg, tmp_path / "field", SPEEDUP, obs, mission_timeout_s=1500.0 / SPEEDUP + 300.0)
        finally:
            obs.close()
    east, north = cond.wind_mean_m_s
    fig = field_figures(run, cond, (east, north))
    (tmp_path / "figures.json").write_text(json.dumps(fig, indent=1, default=str))
    print("real SITL field mission:", json.dumps(fig, default=str))
    assert wind["SIM_WIND_DIR"] == pytest.approx(math.degrees(math.atan2(-east, -north)) % 360.0)
    assert run.summary.get("mission_complete"), (tmp_path / "field.companion.log").read_text()[-3000:]
    assert fig["p_battery_slots"] == N_SLOTS  # every slot measured from the SITL's battery
    assert fig["wind_estimate_slots"] == N_SLOTS and run.summary["wind_estimate"]["source"] == "WIND"
