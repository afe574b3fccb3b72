"""The numbers of one planner solve: bounds and parameters of the NLP, the cold-start guess,
the warm start shifted from the previous solution, and the re-check of every constraint of
the solution (docs/planner.md lists the constraint set)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.config import PlannerConfig
from planner.problem import INF, Problem
from planner.reach import return_flight, rule_terms

NORMAL = "normal"
FASTEST = "fastest"


def _rows(arr: np.ndarray, n: int) -> np.ndarray:
    """Row 0 of arr [1, 3] repeated n times."""
    return np.repeat(arr[:1], n, 0)


@dataclass
class Warm:
    """A previous solution (primal and dual) and what it was a solution of."""

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    slots_left: int
    compact: bool
    kind: tuple[str, bool, bool] = ("", False, False)  # mode, velocity wish, position wish


def nlp_bounds(cfg: PlannerConfig, mode: str, q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
            wv: np.ndarray | None, wq: np.ndarray | None, a_prev: np.ndarray | None,
            prob: Problem) -> dict[str, np.ndarray]:
    """Bounds of the decision vector and the rows, and the parameter vector, of one solve of
    ``prob`` in ``mode`` (NORMAL or FASTEST); also M (nodes used) and whether it is receding."""
    lay = prob.lay
    gap_rows_fixed = prob.solver_name != "ipopt"
    H = lay.H
    M = min(slots, H)
    receding = mode == NORMAL and slots > H
    lo, hi = np.asarray(cfg.lo_m), np.asarray(cfg.hi_m)
    v2, a2 = cfg.v_max_m_s**2, cfg.a_max_m_s2**2
    tau = cfg.slot_s

    # --- bounds on the decision vector -----------------------------------------
    lbx = np.full(lay.nx, -INF)
    ubx = np.full(lay.nx, INF)
    qi, vi, ai, dai = lay.q_idx(), lay.v_idx(), lay.a_idx(), lay.da_idx()
    lbx[qi[0]] = ubx[qi[0]] = q0
    lbx[vi[0]] = ubx[vi[0]] = v0
    lbx[qi[1:M + 1]] = lo
    ubx[qi[1:M + 1]] = hi
    # Idle tail after node M (fewer slots left than H): every tail variable is fixed
    # (at home, at rest) and the gap-closing rows of slots M..H-1 are switched off, so
    # node M is free of the tail. (In the stopping modes the fixed tail also satisfies
    # those rows, which is what fatrop, whose gap rows are always equalities, needs.)
    # For fatrop (used only when node M is at rest at home) the tail is left to the gap
    # rows instead: a(M) = 0 and no change of acceleration determine it, non-redundantly.
    if ai is not None and dai is not None:
        lbx[ai[M]] = ubx[ai[M]] = 0.0
        lbx[dai[M:]] = ubx[dai[M:]] = 0.0
    if not gap_rows_fixed:
        lbx[qi[M + 1:]] = ubx[qi[M + 1:]] = home
        lbx[vi[M + 1:]] = ubx[vi[M + 1:]] = 0.0
        if ai is not None:
            lbx[ai[M + 1:]] = ubx[ai[M + 1:]] = 0.0
    if mode == NORMAL and not receding:
        lbx[qi[M]] = ubx[qi[M]] = home  # C: q(L) = home, exactly
        if cfg.stop_at_home:
            lbx[vi[M]] = ubx[vi[M]] = 0.0

    # --- bounds on the constraint rows ------------------------------------------
    lbg = np.full(lay.ng, -INF)
    ubg = np.full(lay.ng, INF)
    G = lay.ngs * H
    gs = lbg[:G].reshape(H, lay.ngs), ubg[:G].reshape(H, lay.ngs)
    n_gap = H if gap_rows_fixed else M
    gs[0][:n_gap, lay.gap] = 0.0  # gap-closing (C4 and the v, a updates)
    gs[1][:n_gap, lay.gap] = 0.0
    gs[1][1:M + 1, lay.r_speed] = v2  # C7 at nodes 1..M (node 0 is the current state)
    gs[1][:M, lay.r_accel] = a2  # C6 on slots 0..M-1
    gs[0][1:M, lay.r_ctrl] = lo  # C5 between nodes (control points of slots 1..M-1)
    gs[1][1:M, lay.r_ctrl] = hi
    c_p = 0.0
    if M == H:
        ubg[G] = v2  # C7 at node H
    if receding:
        r = slots - H
        _m, cap, c_p, dist = rule_terms(r, cfg)
        ubg[G] = cap**2
        if dist > 0:
            lbg[G + 1: G + 4] = lo
            ubg[G + 1: G + 4] = hi
            ubg[G + 4] = dist**2
        else:
            lbg[G + 1: G + 4] = ubg[G + 1: G + 4] = home

    # --- parameters ---------------------------------------------------------------
    p = np.zeros(lay.np_)
    p[0:3] = home
    p[3] = c_p
    if a_prev is not None:
        p[4:7] = a_prev
        p[7] = cfg.w_jerk
    if mode == NORMAL:
        # Slot 0 tracks the wish with w_vel, later slots with w_vel * w_tail (the last
        # wish row held). Without a velocity wish every slot is pulled towards rest with
        # the tail weight. The tail term keeps the problem convex in the velocities where
        # Zeng's power decreases with speed (see docs/planner.md, "Objective").
        blk = p[lay.p_vel: lay.p_vel + 4 * H].reshape(H, 4)
        blk[:M, 0] = cfg.w_vel * cfg.w_tail
        if wv is not None:
            blk[0, 0] = cfg.w_vel
            blk[:M, 1:] = wv[np.minimum(np.arange(M), wv.shape[0] - 1)]
    blk = p[lay.p_pos: lay.p_pos + 4 * (H + 1)].reshape(H + 1, 4)
    if mode == NORMAL and wq is not None:
        rows = _rows(wq, M) if wq.shape[0] == 1 else wq[:M]
        blk[1:rows.shape[0] + 1, 0] = cfg.w_pos
        blk[1:rows.shape[0] + 1, 1:] = rows
    elif mode == FASTEST:
        blk[1:M + 1, 0] = cfg.w_fastest
        blk[1:M + 1, 1:] = home
    if mode == NORMAL:
        we = p[lay.p_energy: lay.p_energy + H + 1]
        we[1:M + 1] = cfg.w_energy * tau
        we[M] *= 0.5  # trapezoid rule over the slots; node 0 is fixed (constant)
    wj = p[lay.p_jerk: lay.p_jerk + H]
    wj[: max(M - 1, 0)] = cfg.w_jerk if mode == NORMAL else 1e-2 * cfg.w_jerk
    return {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": p, "M": np.array(M),
            "receding": np.array(receding)}


def initial_guess(cfg: PlannerConfig, q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
                   prob: Problem) -> np.ndarray:
    """Cold start: the flight that proves home reachable (:func:`planner.reach.return_flight`:
    brake along v0 to rest, then the fastest straight flight home, scaled to the distance),
    its first M = min(slots, H) slots; the idle tail at home, at rest.

    Whenever :func:`planner.reach.surely_reachable` holds this point satisfies every
    constraint of a whole-mission solve (IPOPT then pushes it slightly into the interior of
    its bounds). (The former guess, the straight line at constant speed with v(0) = v0,
    broke C4 and C6 in the first slot and sent IPOPT's adaptive barrier update on a
    200-iteration excursion on some instances, tests/planner/test_properties.py; it took a
    median 2 fewer iterations elsewhere, benchmarks/cold_start.py.) Outside that case it is
    still flyable in its first slots and ends short of home.
    """
    lay, H = prob.lay, prob.H
    M = min(slots, H)
    pos, vel = return_flight(q0, v0, home, slots, cfg)
    x = np.zeros(lay.nx)
    q = np.repeat(home[None, :], H + 1, 0)
    v = np.zeros((H + 1, 3))
    q[: M + 1] = pos[: M + 1]
    v[: M + 1] = vel[: M + 1]
    x[lay.q_idx()] = q
    x[lay.v_idx()] = v
    ai, dai = lay.a_idx(), lay.da_idx()
    if ai is not None and dai is not None:
        a = np.zeros((H + 1, 3))
        a[:M] = np.diff(v[: M + 1], axis=0) / cfg.slot_s
        x[ai] = a
        x[dai] = np.diff(a, axis=0)
    return x


def shifted_warm(w: Warm | None, slots: int, prob: Problem, kind: tuple[str, bool, bool]
                 ) -> Warm | None:
    """The previous solution ``w`` shifted to this call, or None for a cold start.

    Cold when there is none, a new mission began, the layout differs, or the kind of
    problem changed (mode, or which wishes are given): a solution of a different
    objective sits on a different active set, and warm-starting the interior point
    from it took more iterations than a cold start (71 against 31 in one measured case).
    """
    if w is None or slots > w.slots_left or w.compact != prob.lay.compact or w.kind != kind:
        return None
    H = prob.H
    s = min(w.slots_left - slots, H)
    if s == 0:
        return w

    def shift(vec: np.ndarray, nst: int, nlast: int) -> np.ndarray:
        body = vec[: nst * H].reshape(H, nst)
        last = np.zeros(nst)
        last[:nlast] = vec[nst * H:]
        ext = np.vstack([body, last[None, :]])
        new = ext[np.minimum(np.arange(H + 1) + s, H)]
        return np.concatenate([new[:H].ravel(), new[H, :nlast]])

    lay = prob.lay

    def shift_g(vec: np.ndarray) -> np.ndarray:
        body = vec[: lay.ngs * H].reshape(H, lay.ngs)
        new = np.zeros_like(body)
        new[: H - s] = body[s:]
        return np.concatenate([new.ravel(), vec[lay.ngs * H:]])

    return Warm(shift(w.x, lay.nst, lay.nlast), shift(w.lam_x, lay.nst, lay.nlast),
                 shift_g(w.lam_g), slots, lay.compact, kind)


def violations(cfg: PlannerConfig, q: np.ndarray, v: np.ndarray, acc: np.ndarray, home: np.ndarray,
                slots: int, mode: str, receding: bool) -> list[str]:
    """Every constraint of the set re-checked in numpy (absolute tolerance check_tol)."""
    tol, tau = cfg.check_tol, cfg.slot_s
    lo, hi = np.asarray(cfg.lo_m), np.asarray(cfg.hi_m)
    M = q.shape[0] - 1
    out = []
    c4 = np.abs(q[1:] - q[:-1] - 0.5 * tau * (v[:-1] + v[1:])).max(initial=0.0)
    if c4 > tol:
        out.append(f"C4 residual {c4:.3g} m")
    c6 = (np.linalg.norm(acc, axis=1) - cfg.a_max_m_s2).max(initial=-1.0)
    if c6 > tol:
        out.append(f"C6 exceeded by {c6:.3g} m/s^2")
    c7 = (np.linalg.norm(v[1:], axis=1) - cfg.v_max_m_s).max(initial=-1.0)
    if c7 > tol:
        out.append(f"C7 exceeded by {c7:.3g} m/s")
    ctrl = q[1:M] + 0.5 * tau * v[1:M]
    pts = np.vstack([q[1:], ctrl])
    c5 = max(float((lo - pts).max(initial=-1.0)), float((pts - hi).max(initial=-1.0)))
    if c5 > tol:
        out.append(f"C5 exceeded by {c5:.3g} m")
    if receding:
        _m, cap, c_p, dist = rule_terms(slots - M, cfg)
        p = q[M] + c_p * v[M]
        if np.linalg.norm(v[M]) > cap + tol or np.linalg.norm(p - home) > dist + tol \
                or np.any(p < lo - tol) or np.any(p > hi + tol):
            out.append("reachability rule broken at the horizon end")
    if math.isnan(float(q.sum() + v.sum())):
        out.append("NaN in solution")
    return out
