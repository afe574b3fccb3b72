"""Users: where they are and what the channel to them looks like, each slot.

- :class:`SimulatedUsers` (demo): a task from ``vlc.env.sample_task`` (seeded) gives the
  users' walk; the true LoS gains come from ``vlc.channel.los_gain`` at the UAV's
  measured position, the allocator sees ``vlc.channel.estimate`` of them (imperfect
  CSI), and the slot is scored on the truth with the LED command the simulation driver
  actually applied.
- :class:`ReportStore` (real flight): user reports from MQTT, validated. A report is a
  JSON object ``{"user": k, "t": unix_s, "pos_m": [x, y, z]}`` (ENU, home origin) and/or
  ``"csi": [h_k1 .. h_kN]`` (measured gains). A malformed, stale or out-of-range report
  is dropped, counted by reason and logged (one line per reason per second); it never
  raises into the flight loop. Nesting deeper than JSON needs (``too_deep``), numbers
  beyond a float (``out_of_range``) and any other failure (``invalid``) are counted too.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.errors import ReportError
from companion.rejections import Rejections
from vlc.alloc.types import Observation
from vlc.params import SystemParams

log = logging.getLogger(__name__)


@dataclass
class SlotChannel:
    """One slot's channel: true gains (None when unknown) and the estimate, both [K, N]."""

    h_true: np.ndarray | None
    h_hat: np.ndarray
    user_pos_m: np.ndarray | None
    noise_rel: float | None = None  # the receivers' noise over the design sigma^2 (field-ambient), None: 1


class SimulatedUsers:
    """Seeded simulated users walking in a hotspot (the demo's user source)."""

    name = "simulated"

    def __init__(self, params: SystemParams, seed: int = 0, *, csi_draw: int = 0, conditions: Any = None) -> None:
        """``seed``: the task (users' walk; on the field profile also its hidden conditions);
        ``csi_draw``: which draw of the CSI errors (0 = the demo's; a second sortie of the
        same task uses 1: the same users and conditions, fresh CSI errors); ``conditions``:
        field conditions that replace the task's own (``vlc.field.FieldConditions``); their
        ``csi_error_rel`` is the CSI error the estimate really has."""
        from dataclasses import replace

        from vlc.channel import led_directions
        from vlc.env.tasks import sample_task

        self.params = params
        self.task = sample_task(np.random.default_rng(seed), params)
        self.conditions = conditions if conditions is not None else self.task.conditions
        self.csi_draw = csi_draw
        self.rng = np.random.default_rng(seed + 1_000_003 if csi_draw == 0 else [seed, 1_000_003, csi_draw])
        self.led_dirs = led_directions(params.led.n_leds, params.optics.led_tilt_deg)
        self._optics = (replace(params.optics, csi_error_rel=float(self.conditions.csi_error_rel))
                        if self.conditions is not None else params.optics)
        rel = None if self.conditions is None else float(self.conditions.noise_rel)
        self.noise_rel = None if rel is None or rel == 1.0 else rel  # scored with the receivers' true noise

    def channel(self, slot: int, uav_pos_m: np.ndarray) -> SlotChannel:
        from vlc.channel import estimate, los_gain

        users = self.task.user_positions_at(slot)
        h = los_gain(np.asarray(uav_pos_m, float), users, self.led_dirs, self.params.optics)
        h_hat = estimate(h, self.rng, self._optics)
        return SlotChannel(np.asarray(h), np.asarray(h_hat), users, self.noise_rel)

    def at_position(self, ch: SlotChannel, uav_pos_m: np.ndarray) -> SlotChannel:
        """``ch`` (this slot's channel) with the vehicle at another position: the same users
        and the same relative estimation error u_nk of E4 (``vlc.channel.estimate``), so the
        two differ by the position alone; draws nothing from the flight's noise stream."""
        from vlc.channel import los_gain

        assert ch.h_true is not None and ch.user_pos_m is not None
        delta = self.params.optics.csi_error_rel
        mag = np.abs(ch.h_true)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(mag > 0, (ch.h_hat - ch.h_true) / (delta * mag), 0.0) if delta > 0 else 0.0
        h = np.asarray(los_gain(np.asarray(uav_pos_m, float), ch.user_pos_m, self.led_dirs, self.params.optics))
        return SlotChannel(h, h + delta * np.abs(h) * u, ch.user_pos_m, ch.noise_rel)


_MAX_PAYLOAD = 4096


@dataclass
class UserReport:
    user: int
    t_unix_s: float
    pos_m: np.ndarray | None
    csi: np.ndarray | None


def parse_report(payload: bytes, *, n_users: int, n_leds: int, now_unix_s: float,
                 max_age_s: float, max_range_m: float, max_csi: float) -> UserReport:
    """Validate one report; raises :class:`ReportError` (reason + detail) when it is bad."""
    if len(payload) > _MAX_PAYLOAD:
        raise ReportError("too_large", f"{len(payload)} bytes")
    try:
        d = json.loads(payload)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ReportError("malformed", str(exc)[:80]) from None
    except RecursionError:  # [[[[...]]]] nested thousands deep
        raise ReportError("too_deep", "nesting beyond the parser's limit") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ReportError("out_of_range", str(exc)[:80]) from None
    if not isinstance(d, dict):
        raise ReportError("malformed", "not a JSON object")
    u = d.get("user")
    if isinstance(u, bool) or not isinstance(u, int) or not 0 <= u < n_users:
        raise ReportError("bad_user", repr(u)[:40])
    t = _number(d.get("t"), "t")
    if now_unix_s - t > max_age_s:
        raise ReportError("stale", f"{now_unix_s - t:.1f} s old")
    if t - now_unix_s > 1.0:
        raise ReportError("from_future", f"{t - now_unix_s:.1f} s ahead")
    pos = _vector(d.get("pos_m"), 3, "pos_m")
    csi = _vector(d.get("csi"), n_leds, "csi")
    if pos is None and csi is None:
        raise ReportError("malformed", "neither pos_m nor csi")
    if pos is not None and (np.max(np.abs(pos[:2])) > max_range_m or np.hypot(pos[0], pos[1]) > max_range_m
                            or not -50.0 <= pos[2] <= 500.0):
        raise ReportError("out_of_range", f"pos_m={pos.tolist()}")
    if csi is not None and (np.any(csi < 0) or np.any(csi > max_csi)):
        raise ReportError("out_of_range", "csi outside [0, max_csi]")
    return UserReport(u, float(t), pos, csi)


def _number(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ReportError("malformed", f"{name}={v!r}"[:60])
    try:
        x = float(v)  # an int beyond 1.8e308 does not fit
    except OverflowError:
        raise ReportError("out_of_range", f"{name} beyond a float") from None
    if not math.isfinite(x):
        raise ReportError("non_finite", f"{name}={x!r}")
    return x


def _vector(v: Any, n: int, name: str) -> np.ndarray | None:
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != n:
        raise ReportError("malformed", f"{name} must be a list of {n} numbers")
    a = np.array([_number(x, name) for x in v], dtype=float)
    if not np.all(np.isfinite(a)):
        raise ReportError("non_finite", f"{name} has NaN/inf")
    return a


class ReportStore:
    """Latest valid report per user (fed by MQTT); counts what it drops and why."""

    name = "mqtt"

    def __init__(self, params: SystemParams, *, max_age_s: float = 3.0, max_range_m: float = 1000.0,
                 max_csi: float = 1e-2, clock: Any = time.time) -> None:
        from vlc.channel import led_directions

        self.params = params
        self.k = params.comm.n_users
        self.n = params.led.n_leds
        self.max_age_s = max_age_s
        self.max_range_m = max_range_m
        self.max_csi = max_csi
        self._time = clock
        self.latest: dict[int, UserReport] = {}
        self.accepted = 0
        self._rejections = Rejections("user report", log, level=logging.INFO)
        self.dropped: Counter[str] = self._rejections.counts
        self.led_dirs = led_directions(self.n, params.optics.led_tilt_deg)

    def ingest(self, payload: bytes) -> bool:
        """Validate and keep one report; False (counted, logged) when dropped."""
        try:
            r = parse_report(payload, n_users=self.k, n_leds=self.n, now_unix_s=self._time(),
                             max_age_s=self.max_age_s, max_range_m=self.max_range_m,
                             max_csi=self.max_csi)
        except ReportError as exc:
            self._rejections.reject(exc.reason, str(exc)[:160])
            return False
        except Exception as exc:  # whatever else a hostile payload finds: counted, never raised
            self._rejections.reject("invalid", f"{type(exc).__name__}: {exc}"[:160])
            return False
        self.latest[r.user] = r
        self.accepted += 1
        return True

    def channel(self, slot: int, uav_pos_m: np.ndarray) -> SlotChannel:
        """CSI for the allocator from fresh reports: measured CSI, or LoS gains from the
        reported position; users without a fresh report get a zero row (not served)."""
        from vlc.channel import los_gain

        now = self._time()
        h_hat = np.zeros((self.k, self.n))
        pos = np.full((self.k, 3), np.nan)
        for k, r in self.latest.items():
            if now - r.t_unix_s > self.max_age_s:
                continue
            if r.pos_m is not None:
                pos[k] = r.pos_m
            if r.csi is not None:
                h_hat[k] = r.csi
            elif r.pos_m is not None and np.linalg.norm(r.pos_m - uav_pos_m) > 1e-6:
                h_hat[k] = los_gain(np.asarray(uav_pos_m, float), r.pos_m[None, :], self.led_dirs,
                                    self.params.optics)[0]
        user_pos = pos if np.all(np.isfinite(pos)) else None
        return SlotChannel(None, h_hat, user_pos)

    def stats(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "dropped": dict(self.dropped),
                "dropped_total": int(sum(self.dropped.values()))}


def observation(ch: SlotChannel, pos_m: np.ndarray, vel_m_s: np.ndarray, slots_left: int,
                wind_estimate_m_s: np.ndarray | None = None) -> Observation:
    """The allocator's view of one slot; ``wind_estimate_m_s``: the autopilot's wind estimate
    (east, north) m/s (companion.wind), None when it sends none."""
    return Observation(csi_hat=ch.h_hat, uav_pos_m=np.asarray(pos_m, float),
                       uav_vel_m_s=np.asarray(vel_m_s, float), slots_left=int(slots_left),
                       user_pos_m=ch.user_pos_m, wind_estimate_m_s=wind_estimate_m_s)
