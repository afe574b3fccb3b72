"""Baseline allocators: greedy (the paper's greedy comparison, and the companion's fallback)
and random. Both implement ``decide(Observation) -> Allocation`` (vlc/alloc/types.py).

The single-LED UAV of the paper is the same allocators at N = 1.

Greedy rule (one pass, closed form, no optimisation; < 1 ms for N <= 20, K <= 30):

1. Dimming. N_a and I_DC come from hybrid dimming (``vlc.dimming.hybrid_dimming``), the
   per-LED swing bound S = min(I_DC - I_l, I_h - I_DC) from ``vlc.dimming.peak_swing_a`` (C3, C8).
2. LED selection. Every user splits one vote over the LEDs in proportion to its estimated
   gains, v_n = sum_k h_hat_kn / sum_n' h_hat_kn'; the N_a LEDs with the largest votes glow
   (ties by index). Normalising per user keeps the nearest user from choosing alone.
3. Beam. One common beam for all users over the active LEDs, b_n proportional to v_n, scaled
   so max_n b_n = 1; W = b p^T with per-user amplitudes p_k >= 0 [A]. With a common beam the
   interference user k sees from user i is c^2 g_k^2 p_i^2 with g_k = h_k^T A b and
   c = R_pd eta_eo, so SINR_k = p_k^2 / (sum_{i after k} p_i^2 + sigma^2 / (c g_k)^2).
4. SIC order and power split. Users are decoded in ascending order of g_k (weak user first;
   the usual power-domain NOMA order, passed explicitly as ``Allocation.sic_order``). The
   smallest amplitudes meeting R_min follow backwards from the strongest user:
   p_k^2 = gamma (sum_{i after k} p_i^2 + sigma^2 (1 + delta_csi)^2 / (c g_hat_k)^2), with
   gamma the SINR that gives R_min under the profile's rate model (vlc.noma.sinr_target). The factor
   (1 + delta_csi)^2 makes the split robust to the CSI error bound: the true gain is at least
   g_hat / (1 + delta_csi), and only the noise term depends on it.
   Candidate beams glow the j best-voted active LEDs (j = 1..N_a); on each, users are
   admitted strongest first while sum_k p_k stays within S (C3) and the transmit power
   within P_max (C2); the candidate serving the most users, then at the least LED power,
   wins. Users that do not fit get no power (the slot then misses R_min for them, the
   others are served), as do users the array cannot see (g_k = 0). Steps 3-4 are
   vlc/env/beam.py, which the learned policies' ``common-beam`` action shares.
5. Velocity. Towards a hover point above the users' centroid, at the lowest altitude from
   which every user lies inside 90 % of the receiver field of view (and inside the box);
   without reported user positions the UAV brakes to a hover. When the slots left are
   barely enough to get home (distance / V_max plus braking time plus two slots), the
   target is home. Speed min(V_max, dist/tau, sqrt(2 a_max dist)); the change from the
   current velocity is limited to a_max tau (C6), the speed to V_max (C7).

Orbit: greedy's allocation (steps 1-4) with another trajectory: instead of hovering above
the users' centroid it circles that point at ``orbit_speed_m_s`` on a circle of
``orbit_radius_m``, ``orbit_climb_m`` higher than greedy's hover altitude so the users stay in
the field of view (hovering costs 168.5 W with Zeng's rotorcraft, 4 m/s 150.6 W, 5 m/s 143.6 W).
It is the demonstrator the learned allocators are initialised from (vlc/alloc/warmstart.py)
and a baseline of its own in docs/allocators.md.

Random: a uniformly random set of N_a LEDs, a random precoder within C3 (random signs,
random weights, each active row's L1 norm uniform in [0, S]) and a velocity uniform in the
ball |v| <= V_max. It owns its generator (seeded); it never touches the global RNG.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vlc.alloc.types import Allocation, Observation
from vlc.env.beam import BeamLimits, common_beam_np, led_votes_np
from vlc.noma import sinr_target
from vlc.params import SystemParams

_EPS = 1e-300


@dataclass(frozen=True)
class _Dimming:
    n_active: int
    i_dc_a: float
    swing_a: float  # C3 bound on sum_k |w_nk| [A]
    beam: BeamLimits  # the split's noise and C2 / C3 limits



class _DimmingCache:
    """Hybrid dimming per array size, computed once (the physics lives in vlc.dimming)."""

    def __init__(self, params: SystemParams) -> None:
        self._params = params
        self._cache: dict[int, _Dimming] = {}

    def get(self, n_leds: int) -> _Dimming:
        d = self._cache.get(n_leds)
        if d is None:
            from vlc.dimming import hybrid_dimming, peak_swing_a

            led = self._params.led
            n_active, i_dc = hybrid_dimming(led.dimming_eta, n_leds, led)
            swing = float(peak_swing_a(i_dc, led))
            n_a, swing = int(min(max(n_active, 1), n_leds)), max(swing, 0.0)
            d = _Dimming(n_a, float(i_dc), swing, BeamLimits.from_params(self._params, n_a, float(i_dc), swing))
            self._cache[n_leds] = d
        return d


def _limit_velocity(v_des: np.ndarray, v_now: np.ndarray, params: SystemParams) -> np.ndarray:
    """Clip a wished velocity [3] m/s to |v - v_now| <= a_max tau (C6) and |v| <= V_max (C7)."""
    fl = params.flight
    dv = v_des - v_now
    dv_max = fl.a_max_m_s2 * fl.slot_s
    ndv = float(np.linalg.norm(dv))
    v = v_now + dv * (dv_max / ndv) if ndv > dv_max else v_des.copy()
    speed = float(np.linalg.norm(v))
    if speed > fl.v_max_m_s:
        v *= fl.v_max_m_s / speed
    return v


def _toward(target: np.ndarray, obs: Observation, params: SystemParams) -> np.ndarray:
    """Velocity [3] m/s that flies to ``target`` and stops there, within C6/C7."""
    fl = params.flight
    pos = np.asarray(obs.uav_pos_m, dtype=float)
    delta = target - pos
    dist = float(np.linalg.norm(delta))
    if dist < 1e-9:
        v_des = np.zeros(3)
    else:
        speed = min(fl.v_max_m_s, dist / fl.slot_s, math.sqrt(2.0 * fl.a_max_m_s2 * dist))
        v_des = delta * (speed / dist)
    return _limit_velocity(v_des, np.asarray(obs.uav_vel_m_s, dtype=float), params)


def _must_go_home(obs: Observation, params: SystemParams) -> bool:
    fl = params.flight
    home = np.asarray(fl.home_m, dtype=float)
    dist = float(np.linalg.norm(home - np.asarray(obs.uav_pos_m, dtype=float)))
    speed = float(np.linalg.norm(obs.uav_vel_m_s))
    needed = dist / (fl.v_max_m_s * fl.slot_s) + (speed + fl.v_max_m_s) / (fl.a_max_m_s2 * fl.slot_s) + 2.0
    return obs.slots_left <= needed


def hover_point(user_pos_m: np.ndarray, params: SystemParams) -> np.ndarray:
    """Greedy hover point [3] ENU m above the users' centroid (see module docstring, step 5).

    user_pos_m: [K, 3]. The altitude is the lowest from which every user sees the UAV within
    90 % of the receiver FOV, clipped into the box (with its margin).
    """
    fl = params.flight
    users = np.asarray(user_pos_m, dtype=float)
    centre = users[:, :2].mean(axis=0)
    r_max = float(np.max(np.linalg.norm(users[:, :2] - centre, axis=1))) if len(users) else 0.0
    tan_fov = math.tan(math.radians(0.9 * params.optics.fov_deg))
    z = float(np.max(users[:, 2])) + r_max / tan_fov + 1.0 if len(users) else fl.home_m[2]
    lo = np.asarray(fl.box_min_m, dtype=float) + fl.box_margin_m
    hi = np.asarray(fl.box_max_m, dtype=float) - fl.box_margin_m
    return np.clip(np.array([centre[0], centre[1], z]), lo, hi)


class GreedyAllocator:
    """The paper's greedy comparison and the companion's fallback (module docstring).

    ``decide`` never raises on a valid :class:`Observation` (any K and N) and returns finite
    arrays: precoder_a [N, K] A, led_mask [N] bool, velocity_wish_m_s [3] m/s, sic_order [K].
    """

    name = "greedy"

    def __init__(self, params: SystemParams) -> None:
        if not isinstance(params, SystemParams):
            raise ValueError(f"GreedyAllocator needs SystemParams, got {type(params).__name__}")
        self.params = params
        self._dimming = _DimmingCache(params)
        self._gamma = sinr_target(params.comm.r_min_bit_s_hz, params.comm.rate_model)

    def reset(self, seed: int | None = None) -> None:
        """Greedy keeps no state between slots; present for a uniform allocator API."""

    def decide(self, observation: Observation) -> Allocation:
        obs = observation
        p = self.params
        h = np.asarray(obs.csi_hat, dtype=float)  # [K, N]; non-finite, negative entries count as 0
        n_users, n_leds = h.shape
        dim = self._dimming.get(n_leds)

        # 2. LED selection by per-user normalised votes.
        votes = led_votes_np(h)  # [N]
        active = np.argsort(-votes, kind="stable")[: dim.n_active]
        mask = np.zeros(n_leds, dtype=bool)
        mask[active] = True

        # 3-4. Common beam over the active LEDs, strongest-first split with admission
        # (vlc/env/beam.py, shared with the learned policies' common-beam action).
        precoder, order = common_beam_np(h, mask, np.full(n_users, self._gamma), dim.beam, votes)

        # 5. Velocity.
        if _must_go_home(obs, p):
            target = np.asarray(p.flight.home_m, dtype=float)
            vel = _toward(target, obs, p)
        elif obs.user_pos_m is not None and n_users > 0:
            vel = _toward(hover_point(obs.user_pos_m, p), obs, p)
        else:
            vel = _limit_velocity(np.zeros(3), np.asarray(obs.uav_vel_m_s, dtype=float), p)
        return Allocation(precoder_a=precoder, led_mask=mask, i_dc_a=dim.i_dc_a,
                          velocity_wish_m_s=vel, sic_order=order, source=self.name)


class OrbitAllocator:
    """Greedy's allocation, flown on a circle around greedy's hover point (module docstring).

    The velocity wish is the circle's chord at ``orbit_speed_m_s`` plus a radial correction
    of ``radial_gain`` (1/s) times the radius error, computed at the position the UAV will
    have ``lookahead_slots`` later at its observed velocity. The observation is already the
    state the wish acts from (the next slot boundary: FlightParams.actuation_delay_slots);
    the look-ahead leads the turn for the planner's acceleration limit
    (FlightParams.plan_accel_fraction). Far from the circle it flies to a point on it like
    greedy; home when the slots left require it. Centripetal acceleration v^2 / r =
    2.5 m/s^2 at the defaults, about the planner's 0.4 a_max = 2.4 m/s^2. Defaults from
    benchmarks/orbit_sweep.py (docs/orbit_sweep.md: radius 6.5-14 m, speed 4-6 m/s, climb
    2-8 m, validation tasks, N = 10 and 20; the defaults come from vlc.env.orbit.orbit_base per
    profile): 10 m at 5 m/s, 6 m higher than greedy's hover
    point, is feasible within 0.003 of greedy at N = 10 and above it at N = 20 with 8.0 % and
    7.6 % less P_tot; a 4 m climb saves 0.2 points more at 0.002 less feasibility, and the
    wider or faster circles lose 0.015 or more of the feasible slots at N = 10.
    """

    name = "orbit"

    def __init__(self, params: SystemParams, *, orbit_radius_m: float | None = None,
                 orbit_speed_m_s: float | None = None, orbit_climb_m: float | None = None,
                 radial_gain: float | None = None, lookahead_slots: float | None = None) -> None:
        if not isinstance(params, SystemParams):
            raise ValueError(f"OrbitAllocator needs SystemParams, got {type(params).__name__}")
        from vlc.env.orbit import orbit_base  # the profile's circle (None: its value)

        b = orbit_base(params)
        orbit_radius_m = b.radius_m if orbit_radius_m is None else orbit_radius_m
        orbit_speed_m_s = b.speed_m_s if orbit_speed_m_s is None else orbit_speed_m_s
        orbit_climb_m = b.climb_m if orbit_climb_m is None else orbit_climb_m
        radial_gain = b.gain if radial_gain is None else radial_gain
        lookahead_slots = b.lookahead if lookahead_slots is None else lookahead_slots
        for name, v in (("orbit_radius_m", orbit_radius_m), ("orbit_speed_m_s", orbit_speed_m_s)):
            if not v > 0:
                raise ValueError(f"OrbitAllocator.{name} must be > 0, got {v!r}")
        self.params = params
        self.greedy = GreedyAllocator(params)
        self.radius, self.speed = float(orbit_radius_m), float(orbit_speed_m_s)
        self.climb, self.gain = float(orbit_climb_m), float(radial_gain)
        self.lookahead = float(lookahead_slots)

    def reset(self, seed: int | None = None) -> None:
        """Stateless, like greedy."""

    def decide(self, observation: Observation) -> Allocation:
        from dataclasses import replace

        a = self.greedy.decide(observation)
        if observation.user_pos_m is None or len(observation.user_pos_m) == 0 or _must_go_home(observation, self.params):
            return replace(a, source=self.name)
        vel = orbit_velocity(observation, self.params, self.radius, self.speed, self.climb,
                             gain=self.gain, lookahead=self.lookahead)
        return replace(a, velocity_wish_m_s=vel, source=self.name)


def orbit_velocity(obs: Observation, params: SystemParams, radius: float, speed: float, climb: float,
                   offset_m: np.ndarray | None = None, *, gain: float = 1.0, lookahead: float = 1.0) -> np.ndarray:
    """The orbit's velocity wish [3] (OrbitAllocator, with users reported and no need to go
    home): the circle of ``radius`` at ``speed`` around greedy's hover point moved by
    ``offset_m`` (east, north) and ``climb`` up, clipped into the box; the batched torch twin
    is vlc/env/orbit.py ``orbit_velocity_torch``."""
    p = params
    lo = np.asarray(p.flight.box_min_m, dtype=float) + p.flight.box_margin_m
    hi = np.asarray(p.flight.box_max_m, dtype=float) - p.flight.box_margin_m
    centre = hover_point(obs.user_pos_m, p)  # type: ignore[arg-type]
    if offset_m is not None:
        centre[:2] += np.asarray(offset_m, dtype=float)
    centre[2] += climb
    centre = np.clip(centre, lo, hi)
    vel_now = np.asarray(obs.uav_vel_m_s, dtype=float)
    # where the wish will start to act: the companion plans from the next slot boundary
    pos = np.asarray(obs.uav_pos_m, dtype=float) + lookahead * p.flight.slot_s * vel_now
    d = pos[:2] - centre[:2]
    r = float(np.linalg.norm(d))
    if r > radius + 6.0:  # far away: fly to the circle's nearest point first
        entry = centre.copy()
        entry[:2] += radius * d / max(r, 1e-9)
        return _toward(np.clip(entry, lo, hi), obs, p)
    u = d / r if r > 1e-6 else np.array([1.0, 0.0])
    # the slot-mean velocity of a circle is its chord: the tangent turned inwards by half the
    # angle flown in one slot
    half = 0.5 * speed * p.flight.slot_s / max(radius, 1e-9)
    tangent = np.array([-u[1], u[0]]) * math.cos(half) - u * math.sin(half)
    vxy = tangent * speed + u * gain * (radius - r)
    vz = float(np.clip(centre[2] - pos[2], -2.0, 2.0))
    return _limit_velocity(np.array([vxy[0], vxy[1], vz]), vel_now, p)


class RandomAllocator:
    """Random LED set, random precoder within C3, random velocity within V_max.

    seed: seeds the allocator's own ``numpy.random.Generator``; ``reset(seed)`` re-seeds.
    """

    name = "random"

    def __init__(self, params: SystemParams, seed: int | None = 0) -> None:
        if not isinstance(params, SystemParams):
            raise ValueError(f"RandomAllocator needs SystemParams, got {type(params).__name__}")
        self.params = params
        self._dimming = _DimmingCache(params)
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the allocator's generator."""
        self._rng = np.random.default_rng(seed)

    def decide(self, observation: Observation) -> Allocation:
        rng = self._rng
        n_users, n_leds = np.shape(observation.csi_hat)
        dim = self._dimming.get(n_leds)
        active = rng.choice(n_leds, size=dim.n_active, replace=False)
        mask = np.zeros(n_leds, dtype=bool)
        mask[active] = True
        w = rng.uniform(0.0, 1.0, size=(n_leds, n_users)) * rng.choice([-1.0, 1.0], size=(n_leds, n_users))
        l1 = np.abs(w).sum(axis=1, keepdims=True)
        row_norm = rng.uniform(0.0, 1.0, size=(n_leds, 1)) * dim.swing_a
        w = np.where(l1 > 0, w / np.maximum(l1, _EPS) * row_norm, 0.0)
        w[~mask] = 0.0
        d = rng.normal(size=3)
        d /= max(float(np.linalg.norm(d)), _EPS)
        vel = d * self.params.flight.v_max_m_s * rng.uniform() ** (1.0 / 3.0)
        return Allocation(precoder_a=w, led_mask=mask, i_dc_a=dim.i_dc_a, velocity_wish_m_s=vel,
                          sic_order=None, source=self.name)
