"""Field conditions: what a deployed vehicle meets per sortie and its allocator cannot read
from its observation (the ``field`` profile, docs/field.md).

Per task (one integer seed, :func:`sample_conditions`):

- the airframe's power curve: a payload beside the LED array (all-up weight
  W = W_base + m_payload g) and the equivalent flat-plate drag area S_FP (Zeng's
  fuselage term d0 s A; parasite power 0.5 rho S_FP V_air^3);
- the wind: a steady part (ENU east, north) and gusts (Dryden low-altitude intensity and
  length scale, MIL-F-8785C 3.7.2; first-order spectrum, a sum of random-frequency
  sinusoids so that the wind is a deterministic function of the seed and the time);
- the autopilot's wind estimate: the steady wind plus a constant error (the estimate is
  observable, its error is not);
- the CSI-error level delta_csi of this sortie (the profile's ``optics.csi_error_rel`` is
  the design bound the baselines' margins assume);
- the receivers' noise variance relative to the design ``comm.noise_var_a2`` (ambient light:
  the shot noise of the background photocurrent, docs/field.md; 1 on the ``field`` profile).

Propulsion in wind is Zeng's model (vlc/power.py) evaluated at the airspeed (ground
velocity minus wind) for the blade-profile and parasite terms, with the induced term on
the all-up weight (:func:`propulsion_power_airspeed_w`). Time ``t_s`` is seconds since the
start of the mission's first slot (slot l covers [l tau, (l + 1) tau)); the wind is
stationary, so any other origin gives the same statistics, and the same origin gives the
same wind.

numpy only at import (the flight install has no torch); the power functions also take
torch tensors (vlc/_backend.py).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from functools import cached_property
from typing import Any

import numpy as np

from vlc._backend import is_torch, xp_of
from vlc.params import FieldRanges, RotorParams, SystemParams
from vlc.power import propulsion_power_w

__all__ = ["G_M_S2", "FieldConditions", "dryden_gust", "propulsion_power_airspeed_w",
           "propulsion_power_field_w", "sample_conditions"]

G_M_S2 = 9.80665  # standard gravity
N_GUST_MODES = 32  # sinusoids per horizontal axis
GUST_F_MAX_HZ = 1.0  # gust spectrum cut off here (the vehicle's position loop does not see faster)
_CONDITIONS_STREAM = 20  # numpy SeedSequence entropy [seed, stream]: apart from the users' draw
_GUST_STREAM = 21
_FT = 0.3048


def dryden_gust(mean_speed_m_s: float, altitude_m: float) -> tuple[float, float]:
    """Dryden low-altitude turbulence (MIL-F-8785C 3.7.2.3, h < 1000 ft): (sigma_u [m/s],
    tau_u [s]) of the along-wind component at ``altitude_m`` with the wind at 20 ft taken as
    ``mean_speed_m_s``: sigma_w = 0.1 W20, sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4,
    L_u = h / (0.177 + 0.000823 h)^1.2 (h, L in feet), tau_u = L_u / U with the mean wind U
    (frozen turbulence advected past a vehicle that holds its position; U floored at 1 m/s)."""
    h_ft = max(float(altitude_m), 3.0) / _FT
    f = 0.177 + 0.000823 * h_ft
    sigma_u = 0.1 * float(mean_speed_m_s) / f**0.4
    l_u_m = h_ft / f**1.2 * _FT
    return sigma_u, l_u_m / max(float(mean_speed_m_s), 1.0)


@dataclass(frozen=True)
class FieldConditions:
    """The hidden conditions of one task (see the module docstring).

    payload_kg: mass carried beside the airframe's own (added to RotorParams.aircraft_weight_n);
    drag_area_m2: equivalent flat-plate area S_FP (replaces Zeng's d0 s A = 0.0151 m^2);
    wind_mean_m_s: steady wind (east, north) the air moves with; gust_std_m_s, gust_tau_s:
    the along-wind gust's standard deviation and correlation time (the cross-wind gust has
    the same deviation and half the time, Dryden's L_v = L_u / 2); wind_estimate_error_m_s:
    what the autopilot's wind estimate is off by (estimate = steady wind + error);
    csi_error_rel: this sortie's delta_csi (|e_nk| <= delta |h_nk|); noise_rel: the receivers'
    noise variance over the design sigma^2 (ambient light; 1.0 in records written before it).
    """

    seed: int
    payload_kg: float
    drag_area_m2: float
    wind_mean_m_s: tuple[float, float]
    gust_std_m_s: float
    gust_tau_s: float
    wind_estimate_error_m_s: tuple[float, float]
    csi_error_rel: float
    noise_rel: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"FieldConditions.seed must be an integer, got {self.seed!r}")
        for name in ("wind_mean_m_s", "wind_estimate_error_m_s"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 2:
                raise ValueError(f"FieldConditions.{name} must be a pair (east, north), got {v!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            for x in (v if isinstance(v, tuple) else (v,)):
                if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating) \
                        or not math.isfinite(float(x)):
                    raise ValueError(f"FieldConditions.{f.name} must be finite numbers, got {v!r}")
        for name in ("payload_kg", "gust_std_m_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"FieldConditions.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("drag_area_m2", "gust_tau_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FieldConditions.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 <= self.csi_error_rel < 1:
            raise ValueError(f"FieldConditions.csi_error_rel must be in [0, 1), got {self.csi_error_rel!r}")
        if not self.noise_rel > 0:
            raise ValueError(f"FieldConditions.noise_rel must be > 0, got {self.noise_rel!r}")

    # -- wind
    @cached_property
    def _gust_modes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(omega [2, M] rad/s, phase [2, M], axes [2, 2]) of the along- and cross-wind gusts.

        Random-frequency spectral representation: omega drawn from the normalised first-order
        (Dryden u) spectrum 1 / (1 + (omega tau)^2), cut at GUST_F_MAX_HZ; each mode has
        amplitude sigma sqrt(2 / M), so the variance is sigma^2 and the autocorrelation
        exp(-|dt| / tau) in expectation over the modes."""
        g = np.random.default_rng([int(self.seed), _GUST_STREAM])
        taus = np.array([self.gust_tau_s, 0.5 * self.gust_tau_s])
        w_max = 2.0 * math.pi * GUST_F_MAX_HZ
        u_max = (2.0 / math.pi) * np.arctan(w_max * taus)  # [2]
        u = g.uniform(0.0, 1.0, (2, N_GUST_MODES)) * u_max[:, None]
        omega = np.tan(0.5 * math.pi * u) / taus[:, None]
        phase = g.uniform(0.0, 2.0 * math.pi, (2, N_GUST_MODES))
        mean = np.asarray(self.wind_mean_m_s, float)
        sp = float(np.linalg.norm(mean))
        e_u = mean / sp if sp > 1e-9 else np.array([1.0, 0.0])
        axes = np.stack([e_u, np.array([-e_u[1], e_u[0]])])  # rows: along, cross (ENU)
        return omega, phase, axes

    def gust_at(self, t_s: Any) -> np.ndarray:
        """Gust velocity [..., 2] (east, north) m/s at times ``t_s`` [...] s."""
        t = np.asarray(t_s, dtype=float)
        omega, phase, axes = self._gust_modes
        amp = self.gust_std_m_s * math.sqrt(2.0 / N_GUST_MODES)
        comp = amp * np.cos(t[..., None, None] * omega + phase).sum(-1)  # [..., 2] along, cross
        return comp @ axes

    def wind_at(self, t_s: Any) -> np.ndarray:
        """True wind [..., 2] (east, north) m/s at times ``t_s`` [...] s: steady + gust."""
        return np.asarray(self.wind_mean_m_s, float) + self.gust_at(t_s)

    def wind_estimate_at(self, t_s: Any) -> np.ndarray:
        """What the autopilot reports [..., 2] (east, north) m/s: the steady wind plus this
        sortie's estimate error (the estimate does not follow the gusts)."""
        t = np.asarray(t_s, dtype=float)
        est = np.asarray(self.wind_mean_m_s, float) + np.asarray(self.wind_estimate_error_m_s, float)
        return np.broadcast_to(est, (*t.shape, 2)).copy()

    # -- airframe
    def weight_n(self, base: RotorParams) -> float:
        """All-up weight [N]: the airframe's plus the payload's."""
        return float(base.aircraft_weight_n + self.payload_kg * G_M_S2)

    def rotor(self, base: RotorParams) -> RotorParams:
        """``base`` with the all-up weight and the drag area of these conditions
        (fuselage_drag_ratio = S_FP / (s A), Zeng's parametrisation)."""
        return replace(base, aircraft_weight_n=self.weight_n(base),
                       fuselage_drag_ratio=self.drag_area_m2 / (base.rotor_solidity * base.rotor_disc_area_m2))

    # -- JSON
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["wind_mean_m_s"] = [float(x) for x in self.wind_mean_m_s]
        d["wind_estimate_error_m_s"] = [float(x) for x in self.wind_estimate_error_m_s]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FieldConditions:
        if not isinstance(d, dict):
            raise ValueError(f"field conditions must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown field condition {unknown[0]!r}")
        missing = sorted(names - set(d) - {"noise_rel"})  # noise_rel: 1.0 before ambient light
        if missing:
            raise ValueError(f"field conditions lack {missing[0]!r}")
        kw = dict(d)
        for name in ("wind_mean_m_s", "wind_estimate_error_m_s"):
            v = kw[name]
            if not isinstance(v, list | tuple) or len(v) != 2:
                raise ValueError(f"FieldConditions.{name} must be a pair (east, north), got {v!r}")
            kw[name] = (float(v[0]), float(v[1]))
        return cls(**kw)


def sample_conditions(seed: int, params: SystemParams) -> FieldConditions:
    """The field conditions of task ``seed`` under ``params.field_ranges`` (the defaults of
    :class:`vlc.params.FieldRanges` when the profile has none; docs/field.md gives each
    range's source):

    - payload uniform in [0, payload_max_kg];
    - drag area uniform in drag_area_m2 (min, max);
    - steady wind speed Rayleigh with mean wind_mean_m_s, redrawn above wind_max_m_s (the
      airframe's operating limit), or uniform in [0, wind_max_m_s] (wind_distribution),
      direction uniform;
    - gusts from :func:`dryden_gust` at the profile's home altitude (sigma, tau), the
      standard deviation scaled by gust_scale;
    - wind-estimate error normal with wind_estimate_std_m_s per axis;
    - delta_csi uniform in csi_error_rel (min, max);
    - the noise ratio log-uniform in noise_rel (min, max), drawn last (a degenerate range draws
      nothing, so the field profile's tasks are those drawn before it existed).

    Drawn from numpy's generator seeded ``[seed, 20]``: apart from the users' draw of
    :func:`vlc.env.tasks.sample_task`, so the field profile's tasks have the physical
    profile's users for the same seed.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    tp = params.field_ranges or FieldRanges()
    g = np.random.default_rng([int(seed), _CONDITIONS_STREAM])
    payload = float(g.uniform(0.0, tp.payload_max_kg))
    drag = float(g.uniform(*tp.drag_area_m2))
    if tp.wind_distribution == "uniform":
        speed = float(g.uniform(0.0, tp.wind_max_m_s))
    else:
        scale = tp.wind_mean_m_s / math.sqrt(math.pi / 2.0)  # Rayleigh mean = scale sqrt(pi / 2)
        speed = math.inf
        for _ in range(1000):
            speed = float(g.rayleigh(scale)) if scale > 0 else 0.0
            if speed <= tp.wind_max_m_s:
                break
        speed = min(speed, tp.wind_max_m_s)
    heading = float(g.uniform(0.0, 2.0 * math.pi))
    mean = (speed * math.cos(heading), speed * math.sin(heading))
    sigma, tau = dryden_gust(speed, params.flight.home_m[2])
    err = g.normal(0.0, tp.wind_estimate_std_m_s, 2) if tp.wind_estimate_std_m_s > 0 else np.zeros(2)
    csi = float(g.uniform(*tp.csi_error_rel))
    lo, hi = tp.noise_rel
    noise = float(math.exp(g.uniform(math.log(lo), math.log(hi)))) if lo < hi else float(lo)
    return FieldConditions(seed=int(seed), payload_kg=payload, drag_area_m2=drag, wind_mean_m_s=mean,
                           gust_std_m_s=sigma * tp.gust_scale, gust_tau_s=tau,
                           wind_estimate_error_m_s=(float(err[0]), float(err[1])), csi_error_rel=csi,
                           noise_rel=noise)


# ----------------------------------------------------------------------------- propulsion
def _airspeed(ground_vel_m_s: Any, wind_m_s: Any) -> Any:
    xp = xp_of(ground_vel_m_s, wind_m_s)
    if xp is np:
        gv = np.asarray(ground_vel_m_s, dtype=float)[..., :2]
        w = np.asarray(wind_m_s, dtype=float)[..., :2]
        return np.linalg.norm(gv - w, axis=-1)
    gv = ground_vel_m_s[..., :2]
    w = wind_m_s[..., :2] if is_torch(wind_m_s) else xp.as_tensor(np.asarray(wind_m_s, float)[..., :2],
                                                                  dtype=gv.dtype)
    return xp.linalg.vector_norm(gv - w, dim=-1)


def propulsion_power_airspeed_w(ground_vel_m_s: Any, wind_m_s: Any, rotor: RotorParams) -> Any:
    """Propulsion power [W] of a vehicle flying ``ground_vel_m_s`` [..., 2 or 3] (ENU; only
    the horizontal part counts, as in Zeng's model) in the wind ``wind_m_s`` [..., 2]: Zeng's
    P(V) at the airspeed V = |v_ground - wind| with ``rotor``'s weight and drag (use
    :meth:`FieldConditions.rotor`). numpy or torch; broadcasts."""
    return propulsion_power_w(_airspeed(ground_vel_m_s, wind_m_s), rotor)


def propulsion_power_field_w(airspeed_m_s: Any, weight_n: Any, drag_area_m2: Any, base: RotorParams) -> Any:
    """Zeng's P(V) [...] with a per-element all-up weight [N] and flat-plate area [m^2]
    (broadcast against ``airspeed_m_s``), the other rotor numbers from ``base``: the batched
    environment's form of :func:`propulsion_power_airspeed_w`. numpy or torch."""
    xp = xp_of(airspeed_m_s, weight_n, drag_area_m2)
    v = airspeed_m_s if is_torch(airspeed_m_s) else np.asarray(airspeed_m_s, dtype=float)
    w = weight_n if is_torch(weight_n) or xp is np else xp.as_tensor(weight_n, dtype=v.dtype)
    s = drag_area_m2 if is_torch(drag_area_m2) or xp is np else xp.as_tensor(drag_area_m2, dtype=v.dtype)
    rho, area = base.air_density_kg_m3, base.rotor_disc_area_m2
    p0 = base.blade_profile_power_w
    pi = (1.0 + base.induced_power_correction) * w**1.5 / math.sqrt(2.0 * rho * area)
    v0sq = w / (2.0 * rho * area)
    v2 = v * v
    blade = p0 * (1.0 + 3.0 * v2 / base.tip_speed_m_s**2)
    induced = pi * xp.sqrt(xp.sqrt(1.0 + v2 * v2 / (4.0 * v0sq * v0sq)) - v2 / (2.0 * v0sq))
    return blade + induced + 0.5 * rho * s * v2 * v
