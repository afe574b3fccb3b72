"""Fly ``uav-vlc fly`` as its own process against an autopilot, watch the vehicle on a second
link, optionally ``kill -9`` the companion at the fastest point, and measure.

Used by the mock tests (tests/companion/test_safety_*.py) and the real-SITL tests
(tests/real_sitl/). The stopping budget of a crash is the vehicle's braking distance from
its speed at the kill at the autopilot's default deceleration (ArduCopter WPNAV_ACCEL
default 250 cm/s^2) plus 3 m: ``v^2 / (2 * 2.5) + 3``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link import MavlinkLink
from companion.vehicle import VehicleState

BUDGET_DECEL_M_S2 = 2.5  # ArduCopter WPNAV_ACCEL default (AC_WPNav.h: WPNAV_ACCELERATION 250 cm/s^2)
BUDGET_EXTRA_M = 3.0

#: The autopilot parameters docs/deploy.md asks for (section 4), as set on the vehicle.
ARDUPILOT_PARAMS = {"GUID_TIMEOUT": 0.1, "PSC_JERK_XY": 10.0, "WPNAV_ACCEL": 350, "WPNAV_ACCEL_Z": 250, "MAV_GCS_SYSID": 1,
                    "FS_GCS_ENABLE": 5, "PSC_ANGLE_MAX": 25}
PX4_PARAMS = {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5}


def braking_budget_m(speed_m_s: float) -> float:
    return speed_m_s ** 2 / (2.0 * BUDGET_DECEL_M_S2) + BUDGET_EXTRA_M


class Observer:
    """A second MAVLink client (sysid 255): records LOCAL_POSITION_NED and modes, sends no
    heartbeat (so it never keeps a GCS failsafe quiet)."""

    def __init__(self, url: str) -> None:
        self.link = MavlinkLink(url, system_id=255, component_id=190)
        self.state = VehicleState()
        self.link.add_listener(self.state.on_message)
        self.samples: list[tuple[float, np.ndarray, np.ndarray, str]] = []  # unix s, pos, vel, mode
        self.link.add_listener(self._on)

    def _on(self, m: Any) -> None:
        if m.get_type() == "LOCAL_POSITION_NED" and self.state.target_system and \
                m.get_srcSystem() == self.state.target_system:
            self.samples.append((time.time(), self.state.pos_m.copy(), self.state.vel_m_s.copy(),
                                 self.state.mode_name))

    async def open(self, rate_hz: float = 20.0) -> None:
        await self.link.open()
        # Real ArduPilot streams nothing until asked, per link; the mock answers whoever
        # spoke last on a udpout link.
        self.link.send(self.link.mav.request_data_stream_encode(1, 1, 0, 4, 1))
        for _ in range(3):
            self.link.send(self.link.mav.command_long_encode(
                1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / rate_hz, 0, 0, 0, 0, 0))
            await asyncio.sleep(0.2)

    def speed(self) -> float:
        return float(np.linalg.norm(self.state.vel_m_s)) if self.state.have_position else 0.0

    def close(self) -> None:
        self.link.close()


@dataclass
class FlightRun:
    out: Path
    summary: dict[str, Any] = field(default_factory=dict)
    slots: list[dict[str, Any]] = field(default_factory=list)
    returncode: int | None = None
    killed: bool = False
    kill_pos_m: np.ndarray | None = None
    kill_speed_m_s: float = float("nan")
    excursion_m: float = float("nan")
    kill_mode: str = ""
    final_mode: str = ""  # the observer's view when the watch ended
    after_kill: list[tuple[float, np.ndarray, np.ndarray, str]] = field(default_factory=list)


def companion_config(path: Path, url: str, n_slots: int, extra: str = "", policy: str = "greedy") -> Path:
    """``policy``: "greedy" (what the safety figures were first measured with), or "" for the
    companion's default (meta-sac)."""
    pol = f'policy = "{policy}"\n' if policy else ""
    path.write_text(f'[link]\nurl = "{url}"\nconnect_timeout_s = 120.0\n'
                    f'[mission]\nn_slots = {n_slots}\n{pol}auto_arm = true\n'
                    f'takeoff_timeout_s = 120.0\n[log]\nplots = false\n{extra}')
    return path


async def fly_and_act(cfg: Path, out: Path, speedup: float, observer: Observer, after_slots: int,
                      act: Any, mission_timeout_s: float = 900.0, min_speed_m_s: float = 0.0) -> FlightRun:
    """Run the companion (stdout a pipe: its console); once ``after_slots`` slots are logged,
    the vehicle is in our mode and at least ``min_speed_m_s`` fast, ``await act(proc)`` (a
    signal, a stop, the console dropped); then wait until the companion has exited and the
    vehicle is disarmed. The run's ``after_kill`` holds the observer's samples from the act on."""
    run = FlightRun(out)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    log = open(out.parent / f"{out.name}.companion.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "companion", "fly", "--config", str(cfg),
                             "--speedup", repr(float(speedup)), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=log, env=env)
    try:
        journal = out / "slots.jsonl"
        async with asyncio.timeout(mission_timeout_s):
            while not (journal.exists() and journal.read_bytes().count(b"\n") >= after_slots
                       and observer.state.in_our_mode and observer.speed() >= min_speed_m_s):
                if proc.poll() is not None:
                    raise AssertionError(f"the companion ended before slot {after_slots}")
                await asyncio.sleep(0.05)
            n0 = len(observer.samples)
            run.kill_pos_m = observer.state.pos_m.copy()
            run.kill_speed_m_s = observer.speed()
            run.kill_mode = observer.state.mode_name
            await act(proc)
            while proc.poll() is None:
                await asyncio.sleep(0.1)
            while observer.state.armed:
                await asyncio.sleep(0.1)
        run.returncode = proc.returncode
        run.after_kill = observer.samples[n0:]
        run.final_mode = observer.state.mode_name
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()
    if (out / "summary.json").exists():
        run.summary = json.loads((out / "summary.json").read_text())
    if (out / "slots.jsonl").exists():
        run.slots = [json.loads(line) for line in (out / "slots.jsonl").read_text().splitlines() if line.strip()]
    return run


async def fly_companion(cfg: Path, out: Path, speedup: float, observer: Observer, *,
                        kill_min_speed_m_s: float | None = None, kill_late_speed_m_s: float = 0.0,
                        kill_late_slot: int = 10 ** 9, mission_timeout_s: float = 600.0,
                        settle_s: float = 20.0) -> FlightRun:
    """Run the companion; with ``kill_min_speed_m_s`` kill -9 it at the fastest point: once
    the vehicle, in the mission, is at least that fast (80 % of the nominal mission's peak),
    at its first speed maximum (as soon as the speed falls 0.05 m/s below the highest seen).
    A flight is not repeated exactly: from slot ``kill_late_slot`` on, ``kill_late_speed_m_s``
    is enough. Then watch until the vehicle has stopped (or for ``settle_s`` mission s)."""
    run = FlightRun(out)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    log = open(out.parent / f"{out.name}.companion.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "companion", "fly", "--config", str(cfg),
                             "--speedup", repr(float(speedup)), "--out", str(out)],
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        if kill_min_speed_m_s is None:
            async with asyncio.timeout(mission_timeout_s):
                while proc.poll() is None:
                    await asyncio.sleep(0.1)
            run.returncode = proc.returncode
        else:
            journal = out / "slots.jsonl"  # one line at the end of each slot
            top = 0.0
            async with asyncio.timeout(mission_timeout_s):
                while True:
                    done = journal.read_bytes().count(b"\n") if journal.exists() else 0
                    if done > 0 and observer.state.in_our_mode:
                        speed = observer.speed()
                        need = kill_min_speed_m_s if done < kill_late_slot else kill_late_speed_m_s
                        if speed >= need or top > 0.0:
                            top = max(top, speed)
                        if top > 0.0 and speed < top - 0.05:
                            break
                    if proc.poll() is not None:
                        raise AssertionError(f"the mission ended before the vehicle was "
                                             f"{kill_min_speed_m_s:.2f} m/s fast")
                    await asyncio.sleep(0.005)
            os.kill(proc.pid, signal.SIGKILL)
            n0 = len(observer.samples)
            run.killed = True
            run.kill_pos_m = observer.state.pos_m.copy()
            run.kill_speed_m_s = observer.speed()
            run.kill_mode = observer.state.mode_name
            proc.wait(10)
            await _watch_stop(observer, settle_s / speedup, run.kill_mode)
            run.after_kill = observer.samples[n0:]
            run.final_mode = observer.state.mode_name
            (out.parent / f"{out.name}.after_kill.json").write_text(json.dumps(
                [[t, p.tolist(), v.tolist(), m] for t, p, v, m in run.after_kill]))
            run.excursion_m = max((float(np.linalg.norm(p - run.kill_pos_m)) for _, p, _, m in run.after_kill
                                   if m == run.kill_mode or m in _STOP_MODES), default=float("nan"))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()
    if (out / "summary.json").exists():
        run.summary = json.loads((out / "summary.json").read_text())
    if (out / "slots.jsonl").exists():
        run.slots = [json.loads(line) for line in (out / "slots.jsonl").read_text().splitlines() if line.strip()]
    return run


# Modes that stop the vehicle where it is (their braking belongs to the excursion): PX4 Hold
# (COM_OBL_RC_ACT 5), ArduCopter BRAKE. RTL and LAND move on purpose and end the watch.
_STOP_MODES = ("AUTO.LOITER", "LOITER", "BRAKE", "POSCTL")


async def _watch_stop(observer: Observer, max_wall_s: float, kill_mode: str) -> None:
    """Until the vehicle has been still for a while, or left for a mode that moves it."""
    t_end = time.monotonic() + max_wall_s
    still_since = math.inf
    while time.monotonic() < t_end:
        mode = observer.state.mode_name
        if mode != kill_mode and mode not in _STOP_MODES:
            return
        if observer.speed() < 0.2:
            still_since = min(still_since, time.monotonic())
            if time.monotonic() - still_since > max_wall_s / 10:
                return
        else:
            still_since = math.inf
        await asyncio.sleep(0.01)


def mission_peak(run: FlightRun) -> tuple[int, float]:
    """(slot, speed) of the fastest speed of the vehicle's own telemetry over the mission."""
    best = (-1, float("nan"))
    for r in run.slots:
        v = r.get("max_speed_m_s")
        if isinstance(v, float) and math.isfinite(v) and not v <= best[1]:
            best = (int(r["slot"]), v)
    return best


def stopped_advancing(run: FlightRun) -> bool:
    """After the kill the vehicle's velocity along its direction at the kill reached zero."""
    if not run.after_kill:
        return False
    v0 = run.after_kill[0][2]
    d = v0 / max(float(np.linalg.norm(v0)), 1e-9)
    return min(float(np.dot(v, d)) for _, _, v, _ in run.after_kill) <= 0.05


def limit_violations(run: FlightRun, params: Any) -> list[str]:
    """Every slot within V_max, a_max and the box, from the vehicle's telemetry."""
    f = params.flight
    bad = []
    for r in run.slots:
        if r.get("tel_samples", 0) < 5:
            bad.append(f"slot {r['slot']}: only {r.get('tel_samples')} telemetry samples")
            continue
        if not r["max_speed_m_s"] <= f.v_max_m_s:
            bad.append(f"slot {r['slot']}: speed {r['max_speed_m_s']:.2f} > V_max {f.v_max_m_s}")
        if not r["max_accel_m_s2"] <= f.a_max_m_s2:
            bad.append(f"slot {r['slot']}: acceleration {r['max_accel_m_s2']:.2f} > a_max {f.a_max_m_s2}")
        if not r["in_box"]:
            bad.append(f"slot {r['slot']}: outside the box")
    return bad


@contextlib.contextmanager
def closing(obj: Any) -> Any:
    try:
        yield obj
    finally:
        obj.close()


def mission_figures(run: FlightRun, observer: Observer, slot_s_wall: float) -> dict[str, Any]:
    """The figures docs/deploy.md reports: from the vehicle's telemetry during the slots
    (watched on the second link) and from summary.json."""
    t0 = run.slots[0]["wall_unix_s"] if run.slots else math.inf
    t1 = run.slots[-1]["wall_unix_s"] + slot_s_wall if run.slots else -math.inf
    zs = [float(p[2]) for t, p, _, _ in observer.samples if t0 <= t <= t1]
    s = run.summary
    return {
        "slots": len(run.slots),
        "max_speed_m_s": s.get("max_speed_m_s"), "max_accel_m_s2": s.get("max_accel_m_s2"),
        "min_altitude_m": min(zs) if zs else float("nan"), "max_altitude_m": max(zs) if zs else float("nan"),
        "tracking_error_m_median": s.get("tracking_error_m_median"),
        "tracking_error_m_p95": s.get("tracking_error_m_p95"),
        "tracking_error_m_max": s.get("tracking_error_m_max"),
        "home_error_m": s.get("home_error_m"), "setpoint_interval_ms_p99": s.get("setpoint_interval_ms_p99"),
        "setpoints_guarded": s.get("setpoints_guarded"),
    }
