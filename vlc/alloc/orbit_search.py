"""Orbit circles searched in the MDP: the field profile's bound and baselines (docs/field.md).

- :func:`residual_for` turns a circle (radius, speed, climb, centre offset) and a margin
  into the orbit-residual action (vlc/env/orbit.py) that flies it;
  :class:`ResidualAllocator` is an allocator that keeps one such action (a fixed orbit);
- :func:`orbit_grid` lists the circles searched (hover included);
- :func:`search` flies every circle on every task in one batched environment and returns
  the per-task mission return, feasible fraction and P_tot of each;
- :func:`informed_margin_raw` is the margin an allocator told the true CSI error would
  use: greedy's robust split assumes the design bound delta_nom, the true bound is delta,
  so the SINR targets can drop by 20 log10((1 + delta) / (1 + delta_nom)) dB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlc.alloc.types import Allocation, Observation
from vlc.env.orbit import MARGIN_RANGE_DB, ORBIT_DIMS, OrbitBase, orbit_base
from vlc.params import SystemParams

_MIN_OK = 1e-9


@dataclass(frozen=True)
class Circle:
    """One orbit: radius [m], speed [m/s] (0: hover), climb over greedy's hover point [m],
    centre offset (east, north) [m]."""

    radius_m: float
    speed_m_s: float
    climb_m: float
    offset_m: tuple[float, float] = (0.0, 0.0)

    def label(self) -> str:
        off = "" if self.offset_m == (0.0, 0.0) else f" off ({self.offset_m[0]:g}, {self.offset_m[1]:g})"
        if self.speed_m_s == 0.0:
            return f"hover +{self.climb_m:g} m{off}"
        return f"r {self.radius_m:g} m, {self.speed_m_s:g} m/s, +{self.climb_m:g} m{off}"


def _inverse_pw(x: float, lo: float, base: float, hi: float) -> float:
    if x >= base:
        return 0.0 if hi == base else (x - base) / (hi - base)
    return (x - base) / (base - lo)


def residual_for(circle: Circle, params: SystemParams, base: OrbitBase | None = None) -> np.ndarray:
    """The 5 orbit residuals [radius, speed, climb, offset e, offset n] that decode to ``circle``
    (vlc/env/orbit.py ``orbit_parameters``); a circle outside the action's range is a ValueError."""
    from vlc.env.orbit import CLIMB_RANGE_M, OFFSET_RANGE_M, RADIUS_MAX_M, RADIUS_MIN_M

    b = base or orbit_base(params)
    v_plan = params.flight.v_max_m_s * params.flight.plan_speed_fraction
    a = np.array([_inverse_pw(circle.radius_m, RADIUS_MIN_M, b.radius_m, max(RADIUS_MAX_M, b.radius_m)),
                  _inverse_pw(circle.speed_m_s, 0.0, b.speed_m_s, max(v_plan, b.speed_m_s)),
                  (circle.climb_m - b.climb_m) / CLIMB_RANGE_M,
                  circle.offset_m[0] / OFFSET_RANGE_M, circle.offset_m[1] / OFFSET_RANGE_M])
    if np.any(np.abs(a) > 1.0 + _MIN_OK):
        raise ValueError(f"circle {circle} is outside the orbit-residual action's range")
    return np.clip(a, -1.0, 1.0)


def margin_raw(margin_db: float, floor_db: float = -MARGIN_RANGE_DB) -> float:
    """The raw margin entry of ``margin_db`` (vlc/env/orbit.py ``margin_factor_db`` with the
    profile's ``floor_db``, :func:`vlc.env.orbit.margin_floor_db`)."""
    return float(np.clip(margin_db / (MARGIN_RANGE_DB if margin_db >= 0 else -floor_db), -1.0, 1.0))


def informed_margin_raw(delta_true: float, params: SystemParams) -> float:
    """The margin entry for a CSI error bound ``delta_true`` instead of the profile's design
    bound (module docstring)."""
    from vlc.env.orbit import margin_floor_db

    d_nom = params.optics.csi_error_rel
    return margin_raw(20.0 * np.log10((1.0 + delta_true) / (1.0 + d_nom)), margin_floor_db(params))


def full_action(circle: Circle, params: SystemParams, margin: float = 0.0) -> np.ndarray:
    """The whole orbit-residual action [N + 5 + K]: greedy's LEDs, ``circle``, every user's
    margin entry ``margin``."""
    n, k = params.led.n_leds, params.comm.n_users
    return np.concatenate([np.zeros(n), residual_for(circle, params), np.full(k, margin)])


class ResidualAllocator:
    """A fixed orbit-residual action as an allocator (a circle flown with greedy's LEDs and a
    margin): what the orbit searches choose, flown through the numpy decoder."""

    def __init__(self, params: SystemParams, action: np.ndarray, name: str = "orbit-fixed") -> None:
        from vlc.env.spaces import EnvConstants, action_dim

        if np.shape(action) != (action_dim(params, "orbit-residual"),):
            raise ValueError(f"ResidualAllocator: action of shape {np.shape(action)}, expected "
                             f"({action_dim(params, 'orbit-residual')},)")
        self.params, self.action, self.name = params, np.asarray(action, float), name
        self.c = EnvConstants.from_params(params)

    def reset(self, seed: int | None = None) -> None:
        """Stateless."""

    def decide(self, observation: Observation) -> Allocation:
        from vlc.alloc.policy import _np_decode

        w, mask, v, order = _np_decode(self.action, np.asarray(observation.csi_hat, float), self.c,
                                       "orbit-residual", observation)
        return Allocation(precoder_a=w, led_mask=mask, i_dc_a=self.c.i_dc_a, velocity_wish_m_s=v,
                          sic_order=order, source=self.name)


# The wind-aware orbit's circle per bin of the autopilot's wind-estimate speed, per (profile, N):
# the circle of best mean return on the field profile's training tasks in that bin
# (benchmarks/field_bound.py, docs/field_bound.json "wind_aware_table"). Entries: (upper bound of the
# bin [m/s], circle); the last bin is open.
WIND_TABLES: dict[tuple[str, int], tuple[tuple[float, Circle], ...]] = {
    ("field", 10): ((2.0, Circle(12.0, 5.0, 6.0)), (4.0, Circle(10.0, 5.0, 3.0)), (math.inf, Circle(1.0, 0.0, 0.0))),
    ("field", 20): ((4.0, Circle(14.0, 6.0, 6.0)), (math.inf, Circle(1.0, 0.0, 3.0))),
    # benchmarks/field_bound.py --profile field-ambient --task-seed 2020 (docs/field_ambient_bound_seed2020.json)
    ("field-ambient", 10): ((2.0, Circle(14.0, 6.0, 6.0)), (4.0, Circle(10.0, 5.0, 3.0)), (math.inf, Circle(1.0, 0.0, 0.0))),
    ("field-ambient", 20): ((2.0, Circle(14.0, 6.0, 6.0)), (4.0, Circle(14.0, 6.0, 6.0)), (math.inf, Circle(1.0, 0.0, 3.0))),
}
# The SINR margin [dB] of each bin's circle where it is not 0 (the same benchmark's "wind_aware_margins_db")
WIND_MARGINS_DB: dict[tuple[str, int], tuple[float, ...]] = {
    ("field-ambient", 10): (-3.0, 0.0, 0.0),
    ("field-ambient", 20): (-3.0, 0.0, 0.0),
}


class WindAwareOrbit:
    """The orbit whose circle is looked up from the autopilot's wind estimate (observable): the
    best uninformed heuristic that reads the wind, and the field models' demonstrator
    (``--warm-start orbit-wind``). Without a wind estimate it flies the first bin's circle."""

    name = "orbit-wind"

    def __init__(self, params: SystemParams, table: tuple[tuple[float, Circle], ...] | None = None,
                 margins: list[float] | None = None) -> None:
        """``margins``: the raw margin entry flown in each bin (default 0: greedy's targets)."""
        table = table if table is not None else WIND_TABLES.get((params.name, params.led.n_leds))
        if not table:
            raise ValueError(f"no wind-aware orbit table for profile {params.name!r}, N={params.led.n_leds}")
        self.params, self.table = params, tuple(table)
        if margins is None:
            from vlc.env.orbit import margin_floor_db

            db = WIND_MARGINS_DB.get((params.name, params.led.n_leds), (0.0,) * len(self.table))
            margins = [margin_raw(m, margin_floor_db(params)) for m in db]
        margins = list(margins)
        if len(margins) != len(self.table):
            raise ValueError(f"WindAwareOrbit: {len(margins)} margins for {len(self.table)} wind bins")
        self._allocs = [ResidualAllocator(params, full_action(c, params, m), name=self.name)
                        for (_, c), m in zip(self.table, margins, strict=True)]

    def reset(self, seed: int | None = None) -> None:
        """Stateless."""

    def circle_index(self, wind_m_s: np.ndarray | None) -> int:
        speed = 0.0 if wind_m_s is None else float(np.hypot(*np.asarray(wind_m_s, float)[:2]))
        for i, (upper, _c) in enumerate(self.table):
            if speed < upper:
                return i
        return len(self.table) - 1

    def decide(self, observation: Observation) -> Allocation:
        from dataclasses import replace

        i = self.circle_index(observation.wind_estimate_m_s)
        a = self._allocs[i].decide(observation)
        return replace(a, action_raw=self._allocs[i].action.astype(np.float32))


def orbit_grid(params: SystemParams, *, climbs: tuple[float, ...] = (0.0, 3.0, 6.0, 9.0),
               max_accel_m_s2: float | None = None) -> list[Circle]:
    """Circles searched: hover and every (radius, speed) of a grid whose centripetal
    acceleration v^2 / r stays within ``max_accel_m_s2`` (default: 1.1 x the planner's
    0.4 a_max), at every climb."""
    fl = params.flight
    amax = 1.1 * fl.a_max_m_s2 * fl.plan_accel_fraction if max_accel_m_s2 is None else max_accel_m_s2
    v_plan = fl.v_max_m_s * fl.plan_speed_fraction
    out = []
    for climb in climbs:
        out.append(Circle(1.0, 0.0, climb))
        for r in (4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 17.0, 20.0, 24.0):
            for v in (2.0, 3.0, 4.0, 5.0, 6.0, v_plan):
                if v <= v_plan + _MIN_OK and v * v / r <= amax:
                    out.append(Circle(r, v, climb))
    return out


def search(params: SystemParams, tasks: list[Any], actions: np.ndarray, *, seed: int = 0,
           chunk: int = 4096) -> dict[str, np.ndarray]:
    """Fly action ``actions[t, c]`` (orbit-residual [T, C, D], constant over the mission) on
    task t, every pair one mission, in batched float64 environments of at most ``chunk``
    missions (CSI draws seeded ``seed``); returns per (t, c) the mission "return", "feasible"
    fraction, mean "p_tot" [W] and mean "p_prop" [W]."""
    import torch

    from vlc.env import BatchedUavVlcEnv

    t_n, c_n, d = actions.shape
    flat_t = np.repeat(np.arange(t_n), c_n)
    flat_a = actions.reshape(t_n * c_n, d)
    out = {k: np.zeros(t_n * c_n) for k in ("return", "feasible", "p_tot", "p_prop")}
    for s in range(0, len(flat_t), chunk):
        idx = np.arange(s, min(s + chunk, len(flat_t)))
        env = BatchedUavVlcEnv(params, len(idx), action_mode="orbit-residual", dtype=torch.float64, seed=seed + s)
        env.reset([tasks[i] for i in flat_t[idx]])
        act = torch.as_tensor(flat_a[idx], dtype=torch.float64)
        for _ in range(params.flight.n_slots):
            _o, r, _d, info = env.step(act)
            m = info["metrics"]
            out["return"][idx] += r.numpy()
            out["feasible"][idx] += m.feasible.double().numpy()
            out["p_tot"][idx] += m.p_tot_w.numpy()
            out["p_prop"][idx] += m.p_prop_w.numpy()
    n = params.flight.n_slots
    res = {k: v.reshape(t_n, c_n) for k, v in out.items()}
    for k in ("feasible", "p_tot", "p_prop"):
        res[k] = res[k] / n
    return res


def actions_for(params: SystemParams, circles: list[Circle], margins: np.ndarray) -> np.ndarray:
    """[T, C, D] actions: every circle with task t's margin entry ``margins[t]``."""
    base = np.stack([full_action(c, params) for c in circles])  # [C, D]
    out = np.repeat(base[None], len(margins), axis=0)
    out[:, :, params.led.n_leds + ORBIT_DIMS:] = np.asarray(margins, float)[:, None, None]
    return out
