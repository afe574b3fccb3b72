"""What one slot leaves behind, and the mission figures made from it.

:class:`SlotRecord` is one line of ``slots.jsonl`` (and one row of ``slots.parquet``): the
observation, the decision, the plan's status, the LED command, the score of the slot and
the vehicle's own kinematics over it. :meth:`SlotRecord.row` gives the on-disk form; its
keys and their order are the file format that ``uav-vlc analyze``, the plots and the tests
read. :func:`summarize` turns those rows into the ``summary.json`` figures.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


@dataclass
class SlotScore:
    """Slot metrics from the LED command actually applied (``vlc.system.evaluate_slot``)."""

    scored_on: str  # "truth" (simulated users) | "estimate" (reported CSI)
    sum_rate_bit_s_hz: float
    rates_bit_s_hz: list[float]
    p_led_w: float
    p_cir_w: float
    p_prop_w: float
    p_tot_w: float
    ee_bit_j_hz: float
    feasible: bool
    violation: list[float]


@dataclass
class Kinematics:
    """Speed, acceleration and box check over one slot from the vehicle's LOCAL_POSITION_NED."""

    tel_samples: int
    max_speed_m_s: float = float("nan")
    max_accel_m_s2: float = float("nan")
    in_box: bool = True
    mean_vel_m_s: list[float] | None = None  # ENU mean of the reported velocity over the slot


@dataclass
class SlotRecord:
    """One slot: what was observed, decided, planned and commanded, and how it went."""

    slot: int
    t_s: float
    wall_unix_s: float
    mode: str
    slots_left: int
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    wish_vel_m_s: np.ndarray
    allocator: str
    fallback: str
    decision_ms: float
    planner_ms: float
    planner_status: str
    n_active: int
    i_dc_a: float
    led_mask: list[bool]
    battery_pct: float
    user_pos_m: list[float] | None
    score: SlotScore | None = None  # None: scoring failed (logged)
    kinematics: Kinematics | None = None  # filled at the end of the slot
    interrupted: bool = False  # the slot's wait ended early on a supervisor alarm
    led_swing_a: list[float] | None = None  # [N] signal swing sum_k |w_nk| of each LED [A] (0: off)
    plan_m: list[list[float]] | None = None  # [M+1, 3] the plan's nodes from t_s + slot_s on [m ENU]
    rejected_frames: int = 0  # frames refused at the link and telemetry checks so far (cumulative)
    plan_pos_m: np.ndarray | None = None  # the reference at the slot start (where the plan has the vehicle)
    plan_score: SlotScore | None = None  # the slot decided and scored there (SlotLoop.score_at_plan)
    # measured at the end of the slot from the autopilot's battery telemetry
    # (companion.battery.PowerReading; None: no meter)
    power: Any = None
    avionics_power_w: float = 0.0  # the constant load beside propulsion and LEDs (RotorParams)
    wind_estimate_m_s: np.ndarray | None = None  # the autopilot's (east, north) estimate the policy saw
    policy_input: np.ndarray | None = None  # the policy's input vector [O] (Allocation.policy_input)
    action_raw: np.ndarray | None = None  # its raw action [D] (None: a fallback or a rule-based allocator)

    def measured(self) -> dict[str, Any]:
        """The slot's measured power: ``p_battery_w`` (mean V x I over the slot),
        ``p_tot_measured_w`` (minus the avionics: LEDs, circuits and propulsion as measured)
        and ``p_prop_measured_w`` (minus the model's LED and circuit power too); None where
        the battery telemetry did not measure the slot (``p_battery_reason``)."""
        r = self.power
        pb = None if r is None else r.power_w
        out: dict[str, Any] = {
            "p_battery_w": pb, "p_battery_samples": 0 if r is None else r.samples,
            "p_battery_source": "" if r is None else r.source,
            "p_battery_coverage": 0.0 if r is None else round(float(r.coverage), 4),
            "p_battery_reason": "no_meter" if r is None else r.reason,
            "p_tot_measured_w": None, "p_prop_measured_w": None,
        }
        if pb is not None:
            out["p_tot_measured_w"] = pb - self.avionics_power_w
            if self.score is not None:
                out["p_prop_measured_w"] = pb - self.avionics_power_w - self.score.p_led_w - self.score.p_cir_w
        return out

    def row(self) -> dict[str, Any]:
        """The on-disk record (``slots.jsonl`` line / ``slots.parquet`` row)."""
        p, v, w = self.pos_m, self.vel_m_s, self.wish_vel_m_s
        out: dict[str, Any] = {
            "slot": self.slot, "t_s": round(self.t_s, 4), "wall_unix_s": self.wall_unix_s,
            "mode": self.mode, "slots_left": self.slots_left,
            "x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]),
            "vx_m_s": float(v[0]), "vy_m_s": float(v[1]), "vz_m_s": float(v[2]),
            "wish_vx_m_s": float(w[0]), "wish_vy_m_s": float(w[1]), "wish_vz_m_s": float(w[2]),
            "allocator": self.allocator, "fallback": self.fallback, "decision_ms": self.decision_ms,
            "planner_ms": self.planner_ms, "planner_status": self.planner_status,
            "n_active": self.n_active, "i_dc_a": self.i_dc_a, "led_mask": list(self.led_mask),
            "battery_pct": self.battery_pct, "user_pos_m": self.user_pos_m,
        }
        out.update(asdict(self.score) if self.score is not None else {"scored_on": "none"})
        if self.kinematics is not None:
            out.update(asdict(self.kinematics))
        out["interrupted"] = self.interrupted
        # added for the operator view (companion.view); readers take them as optional
        out["led_swing_a"] = self.led_swing_a
        out["plan_m"] = self.plan_m
        out["rejected_frames"] = self.rejected_frames
        if self.plan_pos_m is not None:
            q = self.plan_pos_m
            out.update({"plan_x_m": float(q[0]), "plan_y_m": float(q[1]), "plan_z_m": float(q[2])})
        if self.plan_score is not None:
            out["plan_sum_rate_bit_s_hz"] = self.plan_score.sum_rate_bit_s_hz
            out["plan_feasible"] = self.plan_score.feasible
        out.update(self.measured())
        we = self.wind_estimate_m_s
        out["wind_est_east_m_s"] = None if we is None else float(we[0])
        out["wind_est_north_m_s"] = None if we is None else float(we[1])
        return out


def kinematics(history: Any, t_a: float, t_b: float, box_min_m: Any, box_max_m: Any) -> Kinematics:
    """Speed, acceleration and box check over [t_a, t_b] (vehicle boot time) from telemetry
    samples (``t_s``, ``pos_m``, ``vel_m_s``). Acceleration is the finite difference of the
    reported velocity over >= 0.2 s."""
    samples = [s for s in history if t_a <= s.t_s <= t_b]
    if len(samples) < 2:
        return Kinematics(tel_samples=len(samples),
                          mean_vel_m_s=[float(x) for x in samples[0].vel_m_s] if samples else None)
    t = np.array([s.t_s for s in samples])
    v = np.array([s.vel_m_s for s in samples])
    p = np.array([s.pos_m for s in samples])
    speed = float(np.max(np.linalg.norm(v, axis=1)))
    acc = 0.0
    j = 0
    for i in range(len(t)):
        while j < len(t) and t[j] - t[i] < 0.2:
            j += 1
        if j >= len(t):
            break
        acc = max(acc, float(np.linalg.norm(v[j] - v[i]) / (t[j] - t[i])))
    lo, hi = np.asarray(box_min_m), np.asarray(box_max_m)
    in_box = bool(np.all(p >= lo - 1e-6) and np.all(p <= hi + 1e-6))
    return Kinematics(tel_samples=len(samples), max_speed_m_s=speed, max_accel_m_s2=acc, in_box=in_box,
                      mean_vel_m_s=[float(x) for x in v.mean(0)])


#: the per-slot fields published on MQTT (``<prefix>/<sysid>/slot``); the first line is the
#: original set, the rest were added for the operator view (new fields only, never renamed)
MQTT_SLOT_KEYS = ("slot", "t_s", "x_m", "y_m", "z_m", "n_active", "sum_rate_bit_s_hz", "p_tot_w",
                  "feasible", "allocator", "fallback", "decision_ms", "planner_ms",
                  "wall_unix_s", "mode", "slots_left", "vx_m_s", "vy_m_s", "vz_m_s", "planner_status",
                  "i_dc_a", "led_mask", "led_swing_a", "battery_pct", "user_pos_m", "rates_bit_s_hz",
                  "p_led_w", "p_cir_w", "p_prop_w", "ee_bit_j_hz", "plan_m", "rejected_frames")


@dataclass
class FlightResult:
    """Outcome of one flight; ``summary`` is what goes to ``summary.json``.

    ``failed_stage``: the stage the flight ended in when it did not end normally
    (``"startup"``: no autopilot, or it never became ready); ``stop_reason``: the signal
    (``"SIGTERM"``, ``"SIGINT"``) that ended it early, if any.
    """

    mission_complete: bool = False
    landed_home: bool = False
    disarmed: bool = False
    home_error_m: float = float("nan")
    abort_reason: str = ""
    slots: int = 0
    failed_stage: str = ""
    stop_reason: str = ""
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.mission_complete and self.landed_home and self.disarmed


def pct(a: list[float], q: float) -> float:
    return float(np.percentile(a, q)) if a else float("nan")


def summarize(slots: list[dict[str, Any]], events: list[dict[str, Any]], params: Any = None) -> dict[str, Any]:
    """Mission figures from the per-slot records (also used by ``uav-vlc analyze``)."""

    def col(k: str) -> np.ndarray:
        return np.array([r[k] for r in slots if isinstance(r.get(k), int | float) and r.get(k) is not None],
                        dtype=float)

    sr, pt, ee = col("sum_rate_bit_s_hz"), col("p_tot_w"), col("ee_bit_j_hz")
    feas = [bool(r["feasible"]) for r in slots if "feasible" in r]
    vs, acc = col("max_speed_m_s"), col("max_accel_m_s2")
    pb, pm = col("p_battery_w"), col("p_tot_measured_w")
    out: dict[str, Any] = {
        "feasible_slot_fraction": float(np.mean(feas)) if feas else float("nan"),
        # measured from the autopilot's battery telemetry over the slots it covered
        "mean_p_battery_w": float(np.mean(pb)) if pb.size else float("nan"),
        "mean_p_tot_measured_w": float(np.mean(pm)) if pm.size else float("nan"),
        "p_battery_slots": int(pb.size),
        "mean_sum_rate_bit_s_hz": float(np.nanmean(sr)) if sr.size else float("nan"),
        "mean_power_w": float(np.nanmean(pt)) if pt.size else float("nan"),
        # EE of the mission: total bits per Hz over total energy (both summed over slots).
        "energy_efficiency_bit_j_hz": float(np.nansum(sr) / np.nansum(pt)) if pt.size and np.nansum(pt) > 0 else float("nan"),
        "mean_slot_ee_bit_j_hz": float(np.nanmean(ee)) if ee.size else float("nan"),
        "max_speed_m_s": float(np.nanmax(vs)) if vs.size and np.any(np.isfinite(vs)) else float("nan"),
        "max_accel_m_s2": float(np.nanmax(acc)) if acc.size and np.any(np.isfinite(acc)) else float("nan"),
        "slots_out_of_box": int(sum(1 for r in slots if r.get("in_box") is False)),
        "events": len(events),
    }
    out["tracking_cost"] = tracking_cost(slots)
    if params is not None:
        out["v_max_m_s"] = params.flight.v_max_m_s
        out["a_max_m_s2"] = params.flight.a_max_m_s2
        out["r_min_bit_s_hz"] = params.comm.r_min_bit_s_hz
    return out


def tracking_cost(slots: list[dict[str, Any]]) -> dict[str, Any]:
    """What the tracking error cost the link, over the slots scored both as flown and as the
    plan had them (the vehicle at the reference position, SlotLoop.score_at_plan): the
    distance from the plan at the slot start, the sum rate as planned and as flown, the loss
    (planned - flown, per slot), and the feasible fractions."""
    both = [r for r in slots if isinstance(r.get("plan_sum_rate_bit_s_hz"), int | float)
            and isinstance(r.get("sum_rate_bit_s_hz"), int | float) and "plan_x_m" in r]
    if not both:
        return {"slots": 0}
    off = np.array([math.dist((r["x_m"], r["y_m"], r["z_m"]), (r["plan_x_m"], r["plan_y_m"], r["plan_z_m"]))
                    for r in both])
    plan = np.array([r["plan_sum_rate_bit_s_hz"] for r in both], float)
    flown = np.array([r["sum_rate_bit_s_hz"] for r in both], float)
    loss = plan - flown
    return {"slots": len(both),
            "off_plan_m_median": float(np.median(off)), "off_plan_m_p95": float(np.percentile(off, 95)),
            "sum_rate_planned_mean": float(np.mean(plan)), "sum_rate_flown_mean": float(np.mean(flown)),
            "sum_rate_loss_median": float(np.median(loss)), "sum_rate_loss_p95": float(np.percentile(loss, 95)),
            "feasible_planned": float(np.mean([bool(r.get("plan_feasible")) for r in both])),
            "feasible_flown": float(np.mean([bool(r.get("feasible")) for r in both]))}


def check_allocation(alloc: Any, obs: Any) -> str:
    """'' when the allocation fits the observation, else what is wrong."""
    try:
        k, n = obs.n_users, obs.n_leds
        w = np.asarray(alloc.precoder_a, float)
        m = np.asarray(alloc.led_mask)
        v = np.asarray(alloc.velocity_wish_m_s, float)
        if w.shape != (n, k) or m.shape != (n,) or v.shape != (3,):
            return f"shapes W {w.shape}, mask {m.shape}, v {v.shape}"
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(v)) and math.isfinite(float(alloc.i_dc_a))):
            return "non-finite values"
    except (AttributeError, TypeError, ValueError) as exc:
        return str(exc)
    return ""
