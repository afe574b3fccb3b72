"""The companion stopped mid-mission on a real ArduCopter SITL (optional: ARDUPILOT_SITL_BIN,
see conftest), and the default policy's figures (issue 21):

* SIGHUP with its console gone (the ssh session running `uav-vlc fly` drops): the controlled
  end, landed at home, exit status 4;
* a 4 s stop of the companion's process (SIGSTOP ... SIGCONT) mid-mission: a stall, not a
  link loss; with docs/deploy.md's parameters (GUID_TIMEOUT 0.1 s, FS_GCS_TIMEOUT 5 s)
  ArduCopter holds the last target, and the mission resumes and completes;
* the default policy (Meta-SAC): tracking error and what it costs the link, and kill -9 at
  its fastest point against the braking budget.

Figures go to ``figures.json`` in each test's directory and to stdout (``-s``); the measured
values are in docs/deploy.md ("Measured").
"""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from companion import config as cfgmod
from companion.app import build_params
from tests.companion.safety_harness import (
    Observer,
    braking_budget_m,
    companion_config,
    fly_and_act,
    fly_companion,
    limit_violations,
    mission_figures,
    mission_peak,
    stopped_advancing,
)

from .conftest import SPEEDUP

pytestmark = [pytest.mark.real_sitl, pytest.mark.timeout(2400)]

N_SLOTS = 60
STOP_SIM_S = 4.0  # the stop of the companion, in the vehicle's (sim) seconds


def _home_error(obs: Observer) -> float:
    return float(np.linalg.norm(obs.state.pos_m - obs.state.home_enu_m))


async def _act(sitl, tmp_path, name, after_slots, act, min_speed_m_s=0.0):
    obs = Observer(sitl.observer_url)
    await obs.open()
    try:
        cfg = companion_config(tmp_path / f"{name}.toml", sitl.companion_url, N_SLOTS)
        run = await fly_and_act(cfg, tmp_path / name, SPEEDUP, obs, after_slots, act,
                                mission_timeout_s=1500.0 / SPEEDUP + 300.0, min_speed_m_s=min_speed_m_s)
        fig = mission_figures(run, obs, 1.0 / SPEEDUP)
        fig.update({"home_error_observer_m": _home_error(obs), "final_mode": run.final_mode,
                    "returncode": run.returncode, "failsafes": run.summary.get("failsafes"),
                    "own_stalls_s": run.summary.get("own_stalls_s"), "slots_flown": len(run.slots)})
    finally:
        obs.close()
    return run, fig


async def test_sighup_with_the_console_gone_lands_at_home(sitl, tmp_path):
    async def hang_up(proc):
        proc.stdout.close()  # the terminal is gone: every later write to it fails
        os.kill(proc.pid, signal.SIGHUP)

    run, fig = await _act(sitl, tmp_path, "sighup", 5, hang_up, min_speed_m_s=2.5)
    (tmp_path / "figures.json").write_text(json.dumps(fig, indent=1, default=str))
    print("real SITL SIGHUP:", json.dumps(fig, default=str))
    assert run.returncode == 4, (tmp_path / "sighup.companion.log").read_text()[-3000:]
    assert run.summary["stop_reason"] == "SIGHUP" and run.summary["landed_home"] and run.summary["disarmed"]
    assert fig["home_error_observer_m"] < 1.0  # the vehicle's own telemetry on the second link


async def test_a_4s_stop_of_the_companion_resumes_the_mission(sitl, tmp_path):
    drift = {}

    async def stop_4s(proc):
        import asyncio

        os.kill(proc.pid, signal.SIGSTOP)
        await asyncio.sleep(STOP_SIM_S / SPEEDUP)
        os.kill(proc.pid, signal.SIGCONT)

    # stopped while the vehicle moves (the mission's fastest legs are 3.5-4.5 m/s here)
    run, fig = await _act(sitl, tmp_path, "stop4s", 5, stop_4s, min_speed_m_s=2.5)
    # how far the abandoned vehicle went while the companion was stopped (and just after)
    t0 = run.after_kill[0][0] if run.after_kill else 0.0
    during = [p for t, p, _, _ in run.after_kill if t - t0 <= STOP_SIM_S / SPEEDUP + 0.5]
    drift["m"] = max((float(np.linalg.norm(p - run.kill_pos_m)) for p in during), default=float("nan"))
    fig.update({"speed_at_stop_m_s": run.kill_speed_m_s, "drift_during_stop_m": drift["m"],
                "budget_m": braking_budget_m(run.kill_speed_m_s)})
    (tmp_path / "figures.json").write_text(json.dumps(fig, indent=1, default=str))
    print("real SITL 4 s stop:", json.dumps(fig, default=str))
    assert run.returncode == 0, (tmp_path / "stop4s.companion.log").read_text()[-3000:]
    assert run.summary["mission_complete"] and run.summary["landed_home"]
    assert "link_lost" not in (run.summary.get("failsafes") or {})
    assert max(run.summary["own_stalls_s"]) >= 0.8 * STOP_SIM_S
    assert fig["home_error_observer_m"] < 1.0
    assert drift["m"] <= fig["budget_m"]


async def test_default_policy_tracking_and_kill_9(sitl, tmp_path):
    """Meta-SAC, the companion's default: the nominal mission (limits, tracking error, what it
    costs the link), then kill -9 at its fastest point."""
    figs = {}
    for name in ("nominal", "kill"):
        obs = Observer(sitl.observer_url)
        await obs.open()
        try:
            cfg = companion_config(tmp_path / f"{name}.toml", sitl.companion_url, N_SLOTS, policy="")
            kill = None if name == "nominal" else 0.8 * figs["nominal"]["peak"][1]
            run = await fly_companion(cfg, tmp_path / name, SPEEDUP, obs, kill_min_speed_m_s=kill,
                                      kill_late_speed_m_s=0.0 if kill is None else 0.5 * figs["nominal"]["peak"][1],
                                      kill_late_slot=N_SLOTS // 2, mission_timeout_s=1500.0 / SPEEDUP + 300.0)
            fig = mission_figures(run, obs, 1.0 / SPEEDUP)
        finally:
            obs.close()
        fig.update({"policy": run.summary.get("policy"), "tracking_cost": run.summary.get("tracking_cost"),
                    "peak": mission_peak(run)})
        if name == "nominal":
            assert run.returncode == 0, (tmp_path / "nominal.companion.log").read_text()[-3000:]
            params = build_params(cfgmod.load(None, {"mission": {"n_slots": N_SLOTS}}))
            fig["limit_violations"] = limit_violations(run, params)
        else:
            fig.update({"kill_speed_m_s": run.kill_speed_m_s, "excursion_m": run.excursion_m,
                        "budget_m": braking_budget_m(run.kill_speed_m_s), "kill_mode": run.kill_mode,
                        "final_mode": run.final_mode, "stopped": stopped_advancing(run)})
        figs[name] = fig
    (tmp_path / "figures.json").write_text(json.dumps(figs, indent=1, default=str))
    print("real SITL default policy:", json.dumps(figs, default=str))
    assert figs["nominal"]["policy"] not in ("greedy", "?")
    assert figs["nominal"]["limit_violations"] == []
    assert figs["kill"]["excursion_m"] <= figs["kill"]["budget_m"] and figs["kill"]["stopped"]
