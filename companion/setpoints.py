"""The setpoint stream: position + velocity targets at a fixed rate (20 Hz default).

The stream samples the current :class:`Target` on the mission clock and sends
SET_POSITION_TARGET_LOCAL_NED. Ticks are scheduled on absolute times (no drift); the wall
interval between consecutive sends is recorded for the benchmark and ``summary.json``.
Targets are swapped atomically by the slot loop (``stream.target = ...``); a paused
stream sends nothing (pilot takeover: we never fight the pilot).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Any, Protocol

import numpy as np

from companion.autopilot import Autopilot
from companion.clock import Clock

log = logging.getLogger(__name__)


class Target(Protocol):
    """Something that gives (pos_m [3], vel_m_s [3]) ENU at mission time ``t_s``."""

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]: ...


class HoldTarget:
    """Hold a fixed position (velocity 0)."""

    def __init__(self, pos_m: Any) -> None:
        self.pos_m = np.asarray(pos_m, dtype=float).copy()

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        return self.pos_m, np.zeros(3)


class RampTarget:
    """Straight line from ``start_m`` to ``end_m`` at ``speed_m_s``, starting at ``t0_s``."""

    def __init__(self, start_m: Any, end_m: Any, speed_m_s: float, t0_s: float) -> None:
        self.start = np.asarray(start_m, dtype=float)
        self.end = np.asarray(end_m, dtype=float)
        d = self.end - self.start
        self.length = float(np.linalg.norm(d))
        self.dir = d / self.length if self.length > 0 else np.zeros(3)
        self.speed = float(speed_m_s)
        self.t0 = t0_s

    @property
    def duration_s(self) -> float:
        return self.length / self.speed if self.speed > 0 else 0.0

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        s = min(max(0.0, (t_s - self.t0) * self.speed), self.length)
        vel = self.dir * self.speed if s < self.length else np.zeros(3)
        return self.start + self.dir * s, vel


class TrajectoryTarget:
    """A planner Trajectory (``sample(t)`` valid on [0, t_s[-1]]) started at mission time t0."""

    def __init__(self, trajectory: Any, t0_s: float) -> None:
        self.trajectory = trajectory
        self.t0 = t0_s
        self.t_end = float(trajectory.t_s[-1])

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        t = min(max(0.0, t_s - self.t0), self.t_end)
        pos, vel, _acc = self.trajectory.sample(t)
        if t >= self.t_end:
            vel = np.zeros(3)  # the plan is over: hold its end point
        return np.asarray(pos, dtype=float), np.asarray(vel, dtype=float)


class SetpointStream:
    """Streams ``target`` to the autopilot at ``rate_hz`` (mission time) while ``running``."""

    def __init__(self, autopilot: Autopilot, clock: Clock, rate_hz: float = 20.0) -> None:
        self.autopilot = autopilot
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.target: Target | None = None
        self.running = False
        self.intervals_wall_s: deque[float] = deque(maxlen=100_000)
        self._last_send_wall: float | None = None
        self.sent = 0
        self.last_setpoint: tuple[np.ndarray, np.ndarray] | None = None

    def start(self, target: Target | None = None) -> None:
        if target is not None:
            self.target = target
        if not self.running:
            self._last_send_wall = None
        self.running = True

    def pause(self) -> None:
        self.running = False
        self._last_send_wall = None

    def send_now(self) -> None:
        """Send one setpoint for the current target at the current mission time."""
        if self.target is None:
            return
        pos, vel = self.target.at(self.clock.now())
        self.autopilot.send_setpoint(pos, vel)
        self.last_setpoint = (pos, vel)
        self.sent += 1
        now = time.perf_counter()
        if self._last_send_wall is not None:
            self.intervals_wall_s.append(now - self._last_send_wall)
        self._last_send_wall = now

    async def run(self) -> None:
        """Forever: tick on absolute mission times; skip ticks that were missed."""
        next_t = self.clock.now()
        while True:
            if self.running and self.target is not None:
                try:
                    self.send_now()
                except Exception:  # a bad target must not stop the stream
                    log.exception("setpoint stream: target failed")
            next_t += self.period_s
            now = self.clock.now()
            if next_t < now - self.period_s:  # we fell behind (loaded machine): do not burst
                next_t = now
            await self.clock.sleep_until(next_t)

    def interval_stats_ms(self) -> dict[str, float]:
        """Wall-clock send intervals: median, p99, max [ms], and the rate in mission Hz."""
        if not self.intervals_wall_s:
            return {"median_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan"),
                    "rate_hz": float("nan")}
        a = np.asarray(self.intervals_wall_s) * 1000.0
        med = float(np.median(a))
        return {"median_ms": med, "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
                "rate_hz": float(1000.0 / np.mean(a) / self.clock.speedup)}
