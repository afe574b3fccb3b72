"""Assembling a flight from a config: parameters, policy, planner, users, LEDs, outputs.

Shared by ``uav-vlc demo`` and ``uav-vlc fly``.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import CompanionConfig
from companion.errors import ConfigError

log = logging.getLogger(__name__)


def build_params(cfg: CompanionConfig) -> Any:
    """vlc SystemParams from the mission section (0 = the profile's value)."""
    from vlc.params import profile

    p = profile(cfg.mission.profile)
    changes: dict[str, dict[str, Any]] = {}
    if cfg.mission.n_leds:
        changes["led"] = {"n_leds": cfg.mission.n_leds}
    if cfg.mission.n_users:
        changes["comm"] = {"n_users": cfg.mission.n_users}
    if cfg.mission.n_slots:
        changes["flight"] = {"n_slots": cfg.mission.n_slots}
    try:
        return p.with_(**changes) if changes else p
    except ValueError as exc:
        raise ConfigError(f"mission: {exc}") from exc


def load_policy(spec: str, params: Any) -> tuple[Any, str]:
    """(allocator, note). ``greedy`` needs nothing else; other specs go through
    ``vlc.alloc.policy.load_allocator``. A missing committed model is a ConfigError."""
    if spec == "greedy":
        from vlc.alloc.baselines import GreedyAllocator

        return GreedyAllocator(params), ""
    if spec == "random":
        from vlc.alloc.baselines import RandomAllocator

        return RandomAllocator(params, seed=0), ""
    try:
        from vlc.alloc.policy import load_allocator
    except ImportError as exc:
        raise ConfigError(f"cannot use policy {spec!r}: the policy loader is not available ({exc})") from exc
    try:
        return load_allocator(spec, params), ""
    except ImportError as exc:  # e.g. the oracle on the flight install (no cvxpy)
        raise ConfigError(f"policy {spec!r} needs {exc.name or 'a package'}, which is not "
                          f"installed (pip install 'uav-vlc[experiments]')") from exc
    except (FileNotFoundError, ValueError, KeyError, RuntimeError) as exc:
        raise ConfigError(f"cannot use policy {spec!r}: {exc}") from exc


def build_planner(params: Any, horizon_slots: int = 0, margin: float = 1.0,
                  accel_margin: float | None = None) -> Any:
    """The CasADi planner, built once; ``horizon_slots`` 0 = whole-mission solves.

    ``margin`` scales V_max (and a_max unless ``accel_margin`` is given) for planning: the
    autopilot's tracking controller overshoots a reference whose acceleration jumps at slot
    boundaries and adds its own correction to our feed-forward, so the reference keeps
    headroom and the vehicle's own telemetry stays within the limits."""
    from planner import Planner, PlannerConfig

    h = min(horizon_slots, params.flight.n_slots) if horizon_slots else None
    f = params.flight
    return Planner(PlannerConfig.from_params(params, horizon_slots=h, v_max_m_s=f.v_max_m_s * margin,
                                             a_max_m_s2=f.a_max_m_s2 * (margin if accel_margin is None
                                                                        else accel_margin)))


class Progress:
    """Live progress on stdout: one line per slot (overwritten in place on a terminal).

    The console may go away during a flight (the ssh session running ``fly`` drops: SIGHUP,
    then every write fails): a failed write silences the console for the rest of the run,
    never the flight."""

    def __init__(self, n_slots: int, stream: Any = None) -> None:
        self.n = n_slots
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.gone = False

    def _write(self, text: str) -> None:
        if self.gone:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError) as exc:  # EIO / EPIPE of a lost terminal, a closed stream
            self.gone = True
            log.warning("console output stopped: %s", exc)

    def phase(self, p: str) -> None:
        self._write(("\n" if self.tty else "") + f"[{p}]\n")

    def info(self, text: str) -> None:
        """A start-up progress line."""
        self._write(("\n" if self.tty else "") + f"  {text}\n")

    def slot(self, r: dict[str, Any]) -> None:
        feas = r.get("feasible")
        line = (f"slot {r['slot'] + 1:3d}/{self.n}  pos ({r['x_m']:6.1f},{r['y_m']:6.1f},{r['z_m']:5.1f}) m"
                f"  {r['mode']:<9s} N_a {r['n_active']:2d}  sum rate {_f(r.get('sum_rate_bit_s_hz')):>6s} bit/s/Hz"
                f"  P {_f(r.get('p_tot_w')):>6s} W  feasible {'yes' if feas else 'no ' if feas is not None else '?'}"
                f"  {r['allocator']}{' (fallback: ' + r['fallback'] + ')' if r.get('fallback') else ''}")
        self._write("\r" + line[:180].ljust(180) if self.tty else line + "\n")


def _f(v: Any) -> str:
    return f"{v:.2f}" if isinstance(v, int | float) and math.isfinite(v) else "-"


def write_summary(out: Path, summary: dict[str, Any]) -> Path | None:
    """``summary.json``, written whole or not at all (temporary file, fsync, rename: never
    empty or half-written); a failing disk (full, read-only) is reported in one log line and
    in ``summary["log_failures"]`` and never raises: the flight has ended normally anyway."""
    from companion.outputs import FinalWrites, atomic_write
    from companion.records import _jsonable

    final = FinalWrites()
    text = json.dumps(_jsonable(summary), indent=2, sort_keys=True) + "\n"
    p = final.run("summary.json", lambda: atomic_write(out / "summary.json", text))
    if final.failures:
        summary.setdefault("log_failures", {}).update(final.failures)
    return p


def write_closing_files(out: Path, summary: dict[str, Any], plots: Any = None, reserve: Any = None) -> None:
    """The files of the end of a flight, each in its own guard (one failing does not stop the
    next): the plots (``plots(failures)``), then, with the disk ``reserve`` released for it,
    ``summary.json``, which says what failed before it."""
    if plots is not None:
        failures: dict[str, str] = {}
        try:
            plots(failures)
        except Exception as exc:  # plot_flight guards each file; this is its set-up
            failures["plots"] = f"{type(exc).__name__}: {exc}"
            log.error("plots not written: %s", failures["plots"])
        if failures:
            summary.setdefault("log_failures", {}).update(failures)
    if reserve is not None:
        reserve.release()
    write_summary(out, summary)


def flight_track(comp: Any) -> np.ndarray:
    """[T, 3] ENU track of the flight: the autopilot's positions the companion accepted
    (its own record; re-reading the tlog would replay the flight's messages)."""
    return np.array([s.pos_m for s in comp.state.history], float).reshape(-1, 3)
