"""The ``orbit-residual`` action: a policy acts in its demonstrator's own terms.

The demonstrator (:class:`vlc.alloc.baselines.OrbitAllocator`) flies greedy's LED set and
common-beam split on a circle around greedy's hover point. The action is a residual on it:

- N LED residuals on greedy's votes (as the ``common-beam`` action: 0 glows greedy's LEDs);
- 5 orbit residuals a in [-1, 1]: radius, speed, climb, centre offset east, north, decoded
  piecewise linearly around the demonstrator's base circle (:class:`OrbitBase`): a = 0 is the
  base, a = -1 the lower end (radius :data:`RADIUS_MIN_M`, speed 0: hover, climb base -
  CLIMB_RANGE_M), a = +1 the upper end (radius RADIUS_MAX_M, the planner's speed
  0.7 V_max, climb base + CLIMB_RANGE_M); the offsets span +-OFFSET_RANGE_M;
- K SINR margins in dB on greedy's targets, piecewise linear: MARGIN_RANGE_DB a_k above 0,
  :func:`margin_floor_db` |a_k| below (0 at a = 0: greedy's own; below 0 where the CSI or the
  noise is better than the design greedy's split assumes: -MARGIN_RANGE_DB, or the darkest
  sortie's noise ratio in dB on a profile with ambient light).

Zero residual decodes exactly to the demonstrator (tests/vlc/env/test_orbit.py), numpy
(the flight path: vlc/alloc/policy.py) and torch (:func:`orbit_velocity_torch`, training)
alike. The base circle per profile is :func:`orbit_base`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlc._backend import torch  # imported on first use: the numpy decoding needs no torch
from vlc.params import SystemParams

ORBIT_DIMS = 5  # radius, speed, climb, offset east, offset north
RADIUS_MIN_M = 1.0
RADIUS_MAX_M = 30.0
CLIMB_RANGE_M = 10.0
OFFSET_RANGE_M = 10.0
MARGIN_RANGE_DB = 3.0


@dataclass(frozen=True)
class OrbitBase:
    """The demonstrator's circle (zero residual): radius [m], speed [m/s], climb over greedy's
    hover point [m], and its controller's radial gain [1/s] and look-ahead [slots]."""

    radius_m: float = 10.0
    speed_m_s: float = 5.0
    climb_m: float = 6.0
    gain: float = 1.0
    lookahead: float = 1.0


# Per (profile, N; None: any N): the physical default (docs/orbit_sweep.md) and the field
# profile's circles tuned on its training tasks (benchmarks/field_bound.py, docs/field.md).
ORBIT_BASES: dict[tuple[str, int | None], OrbitBase] = {
    ("physical", None): OrbitBase(),
    ("field", 10): OrbitBase(radius_m=4.0, speed_m_s=3.0, climb_m=0.0),
    ("field", 20): OrbitBase(radius_m=4.0, speed_m_s=3.0, climb_m=3.0),
    # the tuned orbits of benchmarks/field_bound.py --profile field-ambient (the same circles)
    ("field-ambient", 10): OrbitBase(radius_m=4.0, speed_m_s=3.0, climb_m=0.0),
    ("field-ambient", 20): OrbitBase(radius_m=4.0, speed_m_s=3.0, climb_m=3.0),
}


def orbit_base(params: SystemParams) -> OrbitBase:
    """The base circle of ``params``' profile and N (the physical one for unknown names)."""
    key = (params.name, params.led.n_leds)
    return ORBIT_BASES.get(key, ORBIT_BASES.get((params.name, None), OrbitBase()))


def _pw(a: Any, lo: float, base: float, hi: float) -> Any:
    """Piecewise-linear map of a in [-1, 1]: -1 -> lo, 0 -> base, 1 -> hi (numpy or torch)."""
    return base + a * ((hi - base) * (a > 0) + (base - lo) * (a <= 0))


def orbit_parameters(a: Any, base: OrbitBase, params: SystemParams) -> tuple[Any, Any, Any, Any]:
    """(radius [...], speed [...], climb [...], offset [..., 2]) of orbit residuals a [..., 5]
    (clipped to [-1, 1]); numpy or torch."""
    a = a.clamp(-1.0, 1.0) if not isinstance(a, np.ndarray) else np.clip(a, -1.0, 1.0)
    v_plan = params.flight.v_max_m_s * params.flight.plan_speed_fraction
    radius = _pw(a[..., 0], RADIUS_MIN_M, base.radius_m, max(RADIUS_MAX_M, base.radius_m))
    speed = _pw(a[..., 1], 0.0, base.speed_m_s, max(v_plan, base.speed_m_s))
    climb = base.climb_m + CLIMB_RANGE_M * a[..., 2]
    return radius, speed, climb, OFFSET_RANGE_M * a[..., 3:5]


def margin_floor_db(params: SystemParams) -> float:
    """The margin at a = -1 [dB]: -MARGIN_RANGE_DB, or lower on a profile whose receivers'
    noise ratio goes lower (10 log10 of the darkest sortie's, field-ambient: -20 dB), so that
    the split can assume the noise a sortie really has."""
    fr = params.field_ranges
    lo = -MARGIN_RANGE_DB if fr is None else min(-MARGIN_RANGE_DB, 10.0 * math.log10(fr.noise_rel[0]))
    return float(lo)


def margin_factor_db(a: Any, floor_db: float = -MARGIN_RANGE_DB) -> Any:
    """SINR margin factor 10^(m / 10) of raw entries a in [-1, 1], m = MARGIN_RANGE_DB a for
    a >= 0 and -floor_db a below (:func:`margin_floor_db`): 1 at a = 0."""
    if isinstance(a, np.ndarray):
        x = np.clip(a, -1.0, 1.0)
        return np.power(10.0, np.where(x >= 0, MARGIN_RANGE_DB * x, -floor_db * x) / 10.0)
    x = a.clamp(-1.0, 1.0)
    return 10.0 ** (torch.where(x >= 0, MARGIN_RANGE_DB * x, -floor_db * x) / 10.0)


# ----------------------------------------------------------------------------- torch twin
def _limit_velocity_torch(v_des: Any, v_now: Any, params: SystemParams) -> Any:
    fl = params.flight
    dv = v_des - v_now
    dv_max = fl.a_max_m_s2 * fl.slot_s
    ndv = torch.linalg.vector_norm(dv, dim=-1, keepdim=True)
    v = torch.where(ndv > dv_max, v_now + dv * (dv_max / ndv.clamp_min(1e-300)), v_des)
    sp = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return torch.where(sp > fl.v_max_m_s, v * (fl.v_max_m_s / sp.clamp_min(1e-300)), v)


def _toward_torch(target: Any, pos: Any, vel: Any, params: SystemParams) -> Any:
    fl = params.flight
    delta = target - pos
    dist = torch.linalg.vector_norm(delta, dim=-1, keepdim=True)
    speed = torch.minimum(torch.minimum(torch.full_like(dist, fl.v_max_m_s), dist / fl.slot_s),
                          torch.sqrt(2.0 * fl.a_max_m_s2 * dist))
    v_des = torch.where(dist < 1e-9, torch.zeros_like(delta), delta * (speed / dist.clamp_min(1e-300)))
    return _limit_velocity_torch(v_des, vel, params)


def hover_point_torch(users: Any, params: SystemParams) -> Any:
    """Batched :func:`vlc.alloc.baselines.hover_point`: users [B, K, 3] -> [B, 3]."""
    fl = params.flight
    centre = users[..., :2].mean(1)
    r_max = torch.linalg.vector_norm(users[..., :2] - centre[:, None], dim=-1).amax(-1)
    tan_fov = math.tan(math.radians(0.9 * params.optics.fov_deg))
    z = users[..., 2].amax(-1) + r_max / tan_fov + 1.0
    lo = torch.tensor(fl.box_min_m, dtype=users.dtype) + fl.box_margin_m
    hi = torch.tensor(fl.box_max_m, dtype=users.dtype) - fl.box_margin_m
    return torch.maximum(torch.minimum(torch.cat([centre, z[:, None]], -1), hi), lo)


def must_go_home_torch(pos: Any, vel: Any, slots_left: Any, params: SystemParams) -> Any:
    """Batched :func:`vlc.alloc.baselines._must_go_home` [B] bool."""
    fl = params.flight
    home = torch.tensor(fl.home_m, dtype=pos.dtype)
    dist = torch.linalg.vector_norm(home - pos, dim=-1)
    speed = torch.linalg.vector_norm(vel, dim=-1)
    needed = dist / (fl.v_max_m_s * fl.slot_s) + (speed + fl.v_max_m_s) / (fl.a_max_m_s2 * fl.slot_s) + 2.0
    return slots_left <= needed


def orbit_velocity_torch(pos: Any, vel: Any, slots_left: Any, users: Any, radius: Any, speed: Any, climb: Any,
                         offset: Any, params: SystemParams, base: OrbitBase) -> Any:
    """The orbit's velocity wish [B, 3] (the numpy :func:`vlc.alloc.baselines.orbit_velocity`
    with greedy's way home), batched: pos, vel [B, 3], slots_left [B], users [B, K, 3],
    radius, speed, climb [B], offset [B, 2]."""
    fl = params.flight
    dt = pos.dtype
    lo = torch.tensor(fl.box_min_m, dtype=dt) + fl.box_margin_m
    hi = torch.tensor(fl.box_max_m, dtype=dt) - fl.box_margin_m
    centre = hover_point_torch(users.to(dt), params)
    centre = centre + torch.cat([offset, climb[:, None]], -1)
    centre = torch.maximum(torch.minimum(centre, hi), lo)
    p_la = pos + base.lookahead * fl.slot_s * vel
    d = p_la[:, :2] - centre[:, :2]
    r = torch.linalg.vector_norm(d, dim=-1)
    # far away: to the circle's nearest point
    entry = torch.cat([centre[:, :2] + radius[:, None] * d / r.clamp_min(1e-9)[:, None], centre[:, 2:]], -1)
    v_far = _toward_torch(torch.maximum(torch.minimum(entry, hi), lo), pos, vel, params)
    # on the circle: its chord plus the radial correction
    ex = torch.tensor([1.0, 0.0], dtype=dt).expand_as(d)
    u = torch.where((r > 1e-6)[:, None], d / r.clamp_min(1e-300)[:, None], ex)
    half = 0.5 * speed * fl.slot_s / radius.clamp_min(1e-9)
    perp = torch.stack([-u[:, 1], u[:, 0]], -1)
    tangent = perp * torch.cos(half)[:, None] - u * torch.sin(half)[:, None]
    vxy = tangent * speed[:, None] + u * (base.gain * (radius - r))[:, None]
    vz = (centre[:, 2] - p_la[:, 2]).clamp(-2.0, 2.0)
    v_on = _limit_velocity_torch(torch.cat([vxy, vz[:, None]], -1), vel, params)
    v = torch.where((r > radius + 6.0)[:, None], v_far, v_on)
    home = torch.tensor(fl.home_m, dtype=dt).expand_as(pos)
    v_home = _toward_torch(home, pos, vel, params)
    return torch.where(must_go_home_torch(pos, vel, slots_left.to(dt), params)[:, None], v_home, v)
