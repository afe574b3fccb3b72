"""Reachability of home under C4-C7 and the box (docs/planner.md, "Constraint set").

All functions are pure numpy on one state. Conventions: node velocities, constant
acceleration per slot, so a slot's displacement is tau (v(l) + v(l+1)) / 2.
"""

from __future__ import annotations

import math

import numpy as np

from planner.config import PlannerConfig


def max_speeds(n: int, cfg: PlannerConfig, stop: bool) -> np.ndarray:
    """Node speeds s_0..s_n [n+1] of the fastest straight flight from rest, m/s.

    s_j = min(j a tau, V), and also <= (n - j) a tau when the flight ends at rest.
    """
    j = np.arange(n + 1, dtype=float)
    s = np.minimum(j * cfg.a_max_m_s2 * cfg.slot_s, cfg.v_max_m_s)
    if stop:
        s = np.minimum(s, (n - j) * cfg.a_max_m_s2 * cfg.slot_s)
    return s


def max_distance_m(n: int, cfg: PlannerConfig, stop: bool) -> float:
    """D(n) [m]: the longest straight flight from rest in n slots (ending at rest if ``stop``).

    D(n) = tau (sum_{j=1}^{n-1} s_j + s_n / 2) with s from :func:`max_speeds`; exact (no
    flight under C6/C7 covers more, this one attains it). tau=1, V=10, a=6, stop:
    D(0)=D(1)=0, D(2)=6, D(n)=10 n - 18 for n >= 3.
    """
    if n <= 0:
        return 0.0
    s = max_speeds(n, cfg, stop)
    return float(cfg.slot_s * (s[1:n].sum() + 0.5 * s[n]))


def rule_terms(r: int, cfg: PlannerConfig) -> tuple[int, float, float, float]:
    """Terminal rule for r >= 1 slots after the horizon: (m, speed cap, c_p, D).

    m = min(ceil(V / (a tau)), r); |v(H)| <= min(V, m a tau); p = q(H) + c_p v(H) with
    c_p = m tau / 2 must lie in the box with margin; |p - home| <= D = D(r - m).
    """
    m = min(cfg.brake_slots, r)
    cap = min(cfg.v_max_m_s, m * cfg.a_max_m_s2 * cfg.slot_s)
    return m, cap, 0.5 * m * cfg.slot_s, max_distance_m(r - m, cfg, cfg.stop_at_home)


def _in_box(p: np.ndarray, cfg: PlannerConfig, tol: float) -> bool:
    return bool(np.all(p >= np.asarray(cfg.lo_m) - tol) and np.all(p <= np.asarray(cfg.hi_m) + tol))


def rule_holds(q: np.ndarray, v: np.ndarray, home: np.ndarray, r: int, cfg: PlannerConfig,
               tol: float = 1e-9) -> bool:
    """True if the terminal rule holds at (q, v) [3], [3] with r slots to go (r >= 1)."""
    _m, cap, c_p, dist = rule_terms(r, cfg)
    if np.linalg.norm(v) > cap + tol:
        return False
    p = q + c_p * v
    return _in_box(p, cfg, tol) and float(np.linalg.norm(p - home)) <= dist + tol


def _brake_slots(v0: np.ndarray, cfg: PlannerConfig) -> int:
    """m0 = ceil(|v0| / (a tau)): slots to brake from v0 to rest (0 at rest)."""
    speed = float(np.linalg.norm(v0))
    return math.ceil(speed / (cfg.a_max_m_s2 * cfg.slot_s) - 1e-12) if speed > 0 else 0


def surely_reachable(q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
                     cfg: PlannerConfig, tol: float = 1e-9) -> bool:
    """Sufficient test: home is reachable from (q0, v0) in ``slots`` slots.

    Brake along v0 to rest in m0 = ceil(|v0| / (a tau)) slots (stop point q0 + m0 tau v0 / 2,
    must be in the box), then fly straight home in the remaining slots.
    """
    speed = float(np.linalg.norm(v0))
    m0 = _brake_slots(v0, cfg)
    if m0 > slots or speed > cfg.v_max_m_s + tol:
        return False
    p = q0 + 0.5 * m0 * cfg.slot_s * v0
    return _in_box(p, cfg, tol) and float(np.linalg.norm(p - home)) <= \
        max_distance_m(slots - m0, cfg, cfg.stop_at_home) + tol


def surely_unreachable(q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
                       cfg: PlannerConfig, tol: float = 1e-9) -> bool:
    """Necessary test failed: home cannot be reached in ``slots`` slots whatever is flown.

    Along e = (home - q0) / |home - q0| the node velocities u_j obey u_0.e = v0.e,
    u_j.e <= min(v0.e + j a tau, V) (and <= (slots - j) a tau, u_slots = 0 when stopping),
    so no flight gets further along e than tau (u_0.e/2 + sum_j u_j.e + u_slots.e/2).
    """
    at = cfg.a_max_m_s2 * cfg.slot_s
    if cfg.stop_at_home and float(np.linalg.norm(v0)) > slots * at + tol:
        return True
    d = home - q0
    dist = float(np.linalg.norm(d))
    if dist <= tol:
        return False
    s0 = float(v0 @ d) / dist
    j = np.arange(slots + 1, dtype=float)
    s = np.minimum(s0 + j * at, cfg.v_max_m_s)
    if cfg.stop_at_home:
        s = np.minimum(s, (slots - j) * at)
    s[0] = s0
    reach = cfg.slot_s * (0.5 * s[0] + s[1:slots].sum() + 0.5 * s[slots])
    return dist > reach + tol


def brake_then_fly(q: np.ndarray, v: np.ndarray, home: np.ndarray, slots: int, m: int,
                   cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Brake, then fly straight home: positions [slots+1, 3], node velocities [slots+1, 3].

    Brake linearly along v in m slots (0 <= m <= slots) to rest at p = q + (m tau / 2) v,
    then fly the straight rest-to-rest (or rest-to-home) profile of :func:`max_speeds`
    over the n = slots - m slots left, scaled by lam = min(1, |home - p| / D(n)). Every
    constraint holds (C4 exactly, the speeds of the profile, the braking at |v| / (m tau))
    and the flight ends at home exactly when |v| <= m a tau, p is in the box and
    |home - p| <= D(n); otherwise it is the closest such straight flight, ending short of
    home (or braking harder than a_max).
    """
    vel = np.zeros((slots + 1, 3))
    if m > 0:
        vel[: m + 1] = (1.0 - np.arange(m + 1) / m)[:, None] * v[None, :]
    p = q + 0.5 * m * cfg.slot_s * v
    n = slots - m
    d = home - p
    dn = float(np.linalg.norm(d))
    dist = max_distance_m(n, cfg, cfg.stop_at_home)
    if n > 0 and dn > 0 and dist > 0:
        s = min(1.0, dn / dist) * max_speeds(n, cfg, cfg.stop_at_home)
        vel[m:] = s[:, None] * (d / dn)[None, :]
    vel[0] = v  # (m = 0 only below 1e-12 a tau: a speed the braking tolerance neglects)
    pos = np.empty((slots + 1, 3))
    pos[0] = q
    pos[1:] = q + np.cumsum(0.5 * cfg.slot_s * (vel[:-1] + vel[1:]), axis=0)
    return pos, vel


def continuation(q: np.ndarray, v: np.ndarray, home: np.ndarray, r: int,
                 cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The flight the terminal rule promises: positions [r+1, 3], node velocities [r+1, 3].

    :func:`brake_then_fly` with the rule's m = min(ceil(V / (a tau)), r) braking slots.
    Used by the tests to check the rule constructively.
    """
    return brake_then_fly(q, v, home, r, rule_terms(r, cfg)[0], cfg)


def return_flight(q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
                  cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The flight :func:`surely_reachable` proves possible: [slots+1, 3] positions and velocities.

    :func:`brake_then_fly` with m0 = ceil(|v0| / (a tau)) braking slots (at most ``slots``):
    flyable and ending at home whenever :func:`surely_reachable` holds; the planner's
    cold start.
    """
    return brake_then_fly(q0, v0, home, slots, min(_brake_slots(v0, cfg), slots), cfg)


def step_ok(q0: np.ndarray, v0: np.ndarray, w: np.ndarray, home: np.ndarray, slots_left: int,
            cfg: PlannerConfig, tol: float = 1e-9) -> bool:
    """True if flying slot-mean velocity ``w`` [3] m/s from node state (q0, v0) in the
    coming slot keeps every constraint and home reachable (the one-step version of the
    set in docs/planner.md, for checking an MDP projection against the planner).

    v1 = 2 w - v0; C6 |w - v0| <= a tau / 2; C7 |v1| <= V; q1 = q0 + tau w in the box with
    margin; if slots follow, c(1) = q1 + tau v1 / 2 in the box and the reachability rule at
    (q1, v1) with r = slots_left - 1; on the last slot q1 = home (and v1 = 0 when stopping).
    The rule is sufficient, so an action that passes is always flyable by the planner.
    """
    tau = cfg.slot_s
    v1 = 2.0 * w - v0
    q1 = q0 + tau * w
    if np.linalg.norm(w - v0) > 0.5 * cfg.a_max_m_s2 * tau + tol:
        return False
    if np.linalg.norm(v1) > cfg.v_max_m_s + tol or not _in_box(q1, cfg, tol):
        return False
    r = slots_left - 1
    if r <= 0:
        return bool(np.abs(q1 - home).max() <= tol
                    and (not cfg.stop_at_home or np.abs(v1).max() <= tol))
    return _in_box(q1 + 0.5 * tau * v1, cfg, tol) and rule_holds(q1, v1, home, r, cfg, tol)
