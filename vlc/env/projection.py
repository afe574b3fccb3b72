"""Projection of a wished velocity onto the trajectory constraints C4-C7 and "still able to
get home in the slots left": the cheap one-step twin of the CasADi planner's constraint set
(planner/, docs/planner.md)."""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import torch

from vlc.env.spaces import EnvConstants

# The planner's one-step constraint set (planner/, docs/planner.md): the state is the node
# velocity v0 at the start of the slot, the MDP's velocity is the slot-mean w = (v0 + v1)/2
# with v1 the node velocity at its end; q1 = q0 + tau w (C4 exactly).
#   C6 |v1 - v0| <= a_max tau;  C7 |v1| <= V_max (so |w| <= V_max too);
#   C5 q1 and the Bezier control point c1 = q1 + tau v1 / 2 in the box with margin;
#   return home: from (q1, v1) with r = slots_left - 1 slots: brake in m = min(ceil(V_max /
#   (a_max tau)), r) slots to p = q1 + (m tau / 2) v1 (in the box, |v1| <= min(V_max, m a_max
#   tau)) and fly rest-to-rest p -> home in r - m slots: |p - home| <= D(r - m),
#   D(n) = tau sum_{j=1}^{n-1} min(j a_max tau, V_max, (n - j) a_max tau); r = 0: q1 = home, v1 = 0.
BISECTIONS = 10  # step from the safe velocity towards the wish resolved to 2^-10
DYKSTRA_ITERS = 30  # alternating-projection sweeps when the bisection segment misses the set
REACH_TOL_M = 1e-3  # slack on the return-home distance test (float rounding of exact endgames)


def _d_table(c: EnvConstants, dtype: torch.dtype) -> torch.Tensor:
    """D(n) [L + 2] m: the longest rest-to-rest flight in n slots."""
    fl = c.params.flight
    return _d_table_cached(fl.n_slots, fl.slot_s, fl.v_max_m_s, fl.a_max_m_s2, dtype)


@functools.lru_cache(maxsize=16)
def _d_table_cached(n_slots: int, tau: float, vmax: float, amax: float, dtype: torch.dtype) -> torch.Tensor:
    out = [tau * sum(min(j * amax * tau, vmax, (n - j) * amax * tau) for j in range(1, n))
           for n in range(n_slots + 2)]
    return torch.tensor(out, dtype=dtype)


def _in_box(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return ((x >= lo - 1e-9) & (x <= hi + 1e-9)).all(-1)


def _brake_slots(c: EnvConstants) -> int:
    """The planner's m = ceil(V_max / (a_max tau)): slots to brake from V_max."""
    fl = c.params.flight
    return int(np.ceil(fl.v_max_m_s / (fl.a_max_m_s2 * fl.slot_s) - 1e-12))


def _reachable(q1: torch.Tensor, v1: torch.Tensor, r: torch.Tensor, c: EnvConstants,
               lo: torch.Tensor, hi: torch.Tensor, home: torch.Tensor, dtab: torch.Tensor) -> torch.Tensor:
    """The planner's return-home rule [B] for states (q1, v1) [B, 3] with r [B] >= 1 slots
    left: m = min(ceil(V / (a tau)), r), |v1| <= min(V, m a tau), p = q1 + (m tau / 2) v1 in
    the box and |p - home| <= D(r - m) (planner/reach.py ``rule_holds``)."""
    fl = c.params.flight
    at = fl.a_max_m_s2 * fl.slot_s
    sp = torch.linalg.vector_norm(v1, dim=-1)
    m = torch.clamp(r, max=float(_brake_slots(c)))
    p = q1 + (0.5 * fl.slot_s * m)[:, None] * v1
    n = (r - m).clamp_min(0).long().clamp_max(len(dtab) - 1)
    ok = (sp <= torch.clamp(m * at, max=fl.v_max_m_s) + 1e-9) & _in_box(p, lo, hi)
    return ok & (torch.linalg.vector_norm(p - home, dim=-1) <= dtab[n] + REACH_TOL_M)


def _home_node_velocity(q0: torch.Tensor, v0: torch.Tensor, r: torch.Tensor, c: EnvConstants,
                        home: torch.Tensor) -> torch.Tensor:
    """A node velocity v1 [B, 3] that heads for home and brakes so that the planner's braking
    point p = q1 + (m tau / 2) v1 lands on home when it can: along home - c0 (c0 = q0 + tau
    v0 / 2, so q1 = c0 + tau v1 / 2), the largest speed s <= min(V, m a tau) on a grid, or the
    exact hit s = 2 |home - c0| / (tau (1 + m)), with tau s (1 + m) / 2 <= |home - c0|.
    ``r`` [B] counts the slots left including this one."""
    fl = c.params.flight
    tau, vmax, at = fl.slot_s, fl.v_max_m_s, fl.a_max_m_s2 * fl.slot_s
    c0 = q0 + 0.5 * tau * v0
    g = home - c0
    dist = torch.linalg.vector_norm(g, dim=-1)
    m = torch.clamp(r - 1.0, min=0.0, max=float(_brake_slots(c)))  # [B]
    cap = torch.clamp(m * at, max=vmax)
    grid = torch.linspace(0.0, vmax, 41, dtype=q0.dtype)[None, :] * torch.ones_like(dist)[:, None]
    exact = (2.0 * dist / (tau * (1.0 + m)))[:, None]
    cand = torch.cat([grid, exact], -1)  # [B, G]
    ok = (tau * cand * (1.0 + m[:, None]) / 2.0 <= dist[:, None] + 1e-12) & (cand <= cap[:, None] + 1e-12)
    s = torch.where(ok, cand, torch.zeros_like(cand)).amax(-1)
    s = torch.where(r <= 1, torch.zeros_like(s), s)  # last slot: stop (q1 = home needs v1 = 0)
    return g * (s / dist.clamp_min(1e-12))[:, None]


def project_velocity(v_wish: torch.Tensor, v_node: torch.Tensor, pos_m: torch.Tensor,
                     slots_left: torch.Tensor, c: EnvConstants,
                     wish_limits: tuple[float, float] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Project wished slot-mean velocities [B, 3] onto the planner's one-step constraints.

    Returns ``(w, v1)``: the executed slot-mean velocity (q1 = q0 + tau w) and the node
    velocity at the end of the slot, both [B, 3] m/s. ``v_node`` [B, 3] is the node
    velocity now, ``pos_m`` [B, 3], ``slots_left`` [B] (this slot included).

    (1) the wish asks for v1 = 2 w_wish - v0, clipped to |v1 - v0| <= a_max tau then |v1| <=
    V_max; (2) per axis, v1 is clamped so that q1 and c1 stay in the box with margin; (3) if
    the result fails the return-home test, the largest step from a safe fly-home node
    velocity towards it that passes is taken (``BISECTIONS`` halvings); (4) if that still
    fails, the wish is projected onto the (convex, for the planner's fixed m) one-step set
    by Dykstra's algorithm; (5) |v1 - v0| <= a_max tau and |v1| <= V_max are enforced last. See the block comment above.
    ``wish_limits`` = (speed, acceleration), when given, first limits the wish itself to
    what the companion's planner flies (|v1| <= speed, |v1 - v0| <= acceleration tau); the
    safety steps (2)-(5) keep the full V_max and a_max, as the planner's own horizon would.
    """
    fl = c.params.flight
    tau, vmax, at = fl.slot_s, fl.v_max_m_s, fl.a_max_m_s2 * fl.slot_s
    dt = pos_m.dtype
    lo, hi = torch.tensor(c.lo_m, dtype=dt), torch.tensor(c.hi_m, dtype=dt)
    home = torch.tensor(c.home_m, dtype=dt)
    dtab = _d_table(c, dt)
    r = (slots_left.to(dt) - 1.0).clamp_min(0.0)

    def limits(v1: torch.Tensor, q0: torch.Tensor = pos_m, v0: torch.Tensor = v_node) -> torch.Tensor:
        v1 = _accel_clip(v1, v0, at)
        vn = torch.linalg.vector_norm(v1, dim=-1, keepdim=True)
        v1 = v1 * (vmax / vn.clamp_min(vmax))
        c0 = q0 + 0.5 * tau * v0
        # q1 = c0 + tau v1 / 2 and c1 = c0 + tau v1 must both lie in [lo, hi]
        v_hi = torch.minimum(2.0 * (hi - c0) / tau, (hi - c0) / tau)
        v_lo = torch.maximum(2.0 * (lo - c0) / tau, (lo - c0) / tau)
        return torch.maximum(torch.minimum(v1, v_hi), torch.minimum(v_lo, v_hi))

    def ok(v1: torch.Tensor, sel: torch.Tensor | None = None) -> torch.Tensor:
        q0, v0, rr = (pos_m, v_node, r) if sel is None else (pos_m[sel], v_node[sel], r[sel])
        q1 = q0 + 0.5 * tau * (v0 + v1)
        good = _reachable(q1, v1, rr, c, lo, hi, home, dtab) & _in_box(q1, lo, hi) & _in_box(
            q1 + 0.5 * tau * v1, lo, hi)
        good &= (torch.linalg.vector_norm(v1 - v0, dim=-1) <= at + 1e-9) & (
            torch.linalg.vector_norm(v1, dim=-1) <= vmax + 1e-9)
        last = rr <= 0
        at_home = (torch.linalg.vector_norm(q1 - home, dim=-1) <= REACH_TOL_M) & (
            torch.linalg.vector_norm(v1, dim=-1) <= 1e-9)
        return torch.where(last, at_home, good)

    raw = 2.0 * v_wish - v_node
    if wish_limits is not None:
        raw = _accel_clip(raw, v_node, wish_limits[1] * tau)
        raw = raw * (wish_limits[0] / torch.linalg.vector_norm(raw, dim=-1, keepdim=True).clamp_min(wish_limits[0]))
    want = limits(raw)
    v1 = want
    bad = torch.nonzero(~ok(want)).flatten()
    if len(bad):  # bisect between the safe fly-home velocity and the wish, only where needed
        q_b, v_b = pos_m[bad], v_node[bad]
        safe = limits(_home_node_velocity(q_b, v_b, slots_left.to(dt)[bad], c, home), q_b, v_b)
        wb = want[bad]
        lo_t, _ = _bisect(lambda t, sel: ok(safe[sel] + t[:, None] * (wb - safe)[sel], bad[sel]), len(bad), dt)
        v1 = want.clone()
        v1[bad] = safe + lo_t[:, None] * (wb - safe)
        still = bad[~ok(v1[bad], bad)]
        if len(still):  # the segment missed the set: Dykstra projection of the wish onto it
            v1[still] = _dykstra(want[still], pos_m[still], v_node[still], r[still], c, lo, hi, home, dtab)
    # C6/C7 take precedence if the set is empty (the one-step rule is only sufficient)
    v1 = _accel_clip(v1, v_node, at)
    v1 = v1 * (vmax / torch.linalg.vector_norm(v1, dim=-1, keepdim=True).clamp_min(vmax))
    return 0.5 * (v_node + v1), v1


def _bisect(ok_at: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], n: int,
            dt: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """``BISECTIONS`` halvings of [0, 1] per row: the midpoint t becomes the lower end where
    ``ok_at(t, rows)`` [len(rows)] holds, else the upper end. The decisions of up to three
    consecutive halvings are taken from one call of ``ok_at`` at all seven points they can
    visit (the midpoints are dyadic fractions, exact in floating point, so every point and
    every decision is the one the halvings one at a time would give, in a third of the
    calls)."""
    lo_t = torch.zeros(n, dtype=dt)
    hi_t = torch.ones(n, dtype=dt)
    rows = torch.arange(n)
    left = BISECTIONS
    while left:
        depth = min(3, left)
        frac = torch.arange(1, 2**depth, dtype=dt) / 2**depth  # [P] interior points of the subtree
        pts = lo_t[:, None] + (hi_t - lo_t)[:, None] * frac  # [n, P]
        good = ok_at(pts.reshape(-1), rows.repeat_interleave(len(frac))).reshape(n, len(frac))
        node = torch.full((n, 1), 2 ** (depth - 1) - 1)  # the midpoint
        for level in range(depth):
            g_mid = torch.gather(good, 1, node)[:, 0]
            mid = torch.gather(pts, 1, node)[:, 0]
            lo_t = torch.where(g_mid, mid, lo_t)
            hi_t = torch.where(g_mid, hi_t, mid)
            if level < depth - 1:
                step = 2 ** (depth - 2 - level)
                node = torch.where(g_mid[:, None], node + step, node - step)
        left -= depth
    return lo_t, hi_t


def _dykstra(x: torch.Tensor, q0: torch.Tensor, v0: torch.Tensor, r: torch.Tensor, c: EnvConstants,
             lo: torch.Tensor, hi: torch.Tensor, home: torch.Tensor, dtab: torch.Tensor,
             iters: int = DYKSTRA_ITERS) -> torch.Tensor:
    """Nearest node velocity v1 [B, 3] to ``x`` in the one-step set, by Dykstra's alternating
    projections. With the planner's fixed m every constraint is convex in v1: C6 and the speed
    cap are balls, q1 = c0 + tau v1 / 2, c1 = c0 + tau v1 and p = c0 + tau (1 + m) v1 / 2 in
    the box are one axis box, |p - home| <= D(r - m) is a ball (c0 = q0 + tau v0 / 2)."""
    fl = c.params.flight
    tau, at = fl.slot_s, fl.a_max_m_s2 * fl.slot_s
    c0 = q0 + 0.5 * tau * v0
    m = torch.clamp(r, min=0.0, max=float(_brake_slots(c)))
    k = (0.5 * tau * (1.0 + m))[:, None]  # p = c0 + k v1
    cap = torch.clamp(m * at, max=fl.v_max_m_s)[:, None]
    n = (r - m).clamp_min(0).long().clamp_max(len(dtab) - 1)
    box_lo = torch.maximum(torch.maximum(2.0 * (lo - c0) / tau, (lo - c0) / tau), (lo - c0) / k)
    box_hi = torch.minimum(torch.minimum(2.0 * (hi - c0) / tau, (hi - c0) / tau), (hi - c0) / k)
    ch, rad = (home - c0) / k, (dtab[n][:, None] + 0.5 * REACH_TOL_M) / k

    def ball(y: torch.Tensor, ctr: torch.Tensor, rr: torch.Tensor) -> torch.Tensor:
        d = y - ctr
        return ctr + d * (rr / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-12)).clamp_max(1.0)

    projs = [lambda y: ball(y, v0, torch.full_like(cap, at)), lambda y: ball(y, torch.zeros_like(y), cap),
             lambda y: torch.maximum(torch.minimum(y, box_hi), box_lo), lambda y: ball(y, ch, rad)]
    incr = [torch.zeros_like(x) for _ in projs]
    y = x
    for _ in range(iters):
        for i, proj in enumerate(projs):
            z = proj(y + incr[i])
            incr[i] = y + incr[i] - z
            y = z
    return y


def return_margin_slots(c: EnvConstants) -> float:
    """Slots a full-speed reversal takes: 2 V_max / (a_max tau)."""
    fl = c.params.flight
    return 2.0 * fl.v_max_m_s / (fl.a_max_m_s2 * fl.slot_s)


def _accel_clip(cmd: torch.Tensor, v_prev: torch.Tensor, dv_max: float) -> torch.Tensor:
    dv = cmd - v_prev
    n = torch.linalg.vector_norm(dv, dim=-1, keepdim=True)
    return v_prev + dv * (dv_max / n.clamp_min(dv_max))
