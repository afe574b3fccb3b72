"""The planner: validate, check reachability, solve warm-started, verify, return a Trajectory."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.config import PlannerConfig
from planner.errors import PlannerError
from planner.problem import INF, INFEASIBLE_STATUSES, Problem
from planner.reach import rule_terms, surely_reachable, surely_unreachable
from planner.trajectory import Trajectory

log = logging.getLogger(__name__)

NORMAL = "normal"
FASTEST = "fastest"


def _vec3(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 numbers, got {value!r}") from None
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape [3], got shape {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _wish(name: str, value: Any) -> np.ndarray | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array [L, 3] or [3], got {value!r}") from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise ValueError(f"{name} must have shape [L, 3] or [3], got shape {list(np.shape(value))}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def _rows(arr: np.ndarray, n: int) -> np.ndarray:
    """Row 0 of arr [1, 3] repeated n times."""
    return np.repeat(arr[:1], n, 0)


@dataclass
class _Warm:
    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    slots_left: int
    compact: bool
    kind: tuple[str, bool, bool] = ("", False, False)  # mode, velocity wish, position wish


class Planner:
    """CasADi trajectory smoother (DESIGN 5; constraint set in docs/planner.md).

    Build once for ``config.horizon_slots`` = H slots; :meth:`plan` then re-solves warm-
    started (primal and dual values of the previous solution, shifted by the slots that
    have passed). When ``slots_left <= H`` one solve covers the whole remaining mission and
    ends exactly at home; otherwise it is a receding-horizon solve whose last state must
    satisfy the reachability rule.
    """

    def __init__(self, config: PlannerConfig):
        self.config = config
        self.problem = Problem(config, config.horizon_slots)
        self._fallback: Problem | None = None
        self._warm: _Warm | None = None
        # Build every solver now (0.3 s at H = 60, 1.4 s at H = 300), not in the first slots
        # of a flight: the cold and the warm-start variant, and for fatrop the IPOPT that
        # takes over its failures and free-tail modes.
        self.problem.solver(False)
        self.problem.solver(config.warm_duals)
        if self.problem.solver_name != "ipopt":
            self._fallback = Problem(config, config.horizon_slots, "ipopt")
            self._fallback.solver(False)
            self._fallback.solver(config.warm_duals)

    def reset(self) -> None:
        """Forget the previous solution (the next solve is cold)."""
        self._warm = None

    # ------------------------------------------------------------------ public API
    def plan(self, pos_m: Any, vel_m_s: Any, home_m: Any = None, slots_left: Any = None,
             wish_vel_m_s: Any = None, wish_pos_m: Any = None, *, acc_m_s2: Any = None,
             warm_start: bool = True) -> Trajectory:
        """Plan from the current state to home.

        pos_m [3] m, vel_m_s [3] m/s: the vehicle now (ENU). home_m [3] m (default
        config.home_m). slots_left: slots until the mission ends (home must be reached by
        then). wish_vel_m_s [n, 3] | [3] m/s: wished slot-mean velocities, row i for slot i,
        the last row held for later slots; slot 0 is tracked with weight w_vel, later slots
        with w_vel * w_tail (the allocator decides slot by slot); norms clamped to V_max.
        wish_pos_m [n, 3] | [3] m: wished positions, row i for node i+1; a single [3] wish
        is a goal for every node; clamped into the box with margin. Both may be given.
        acc_m_s2 [3]: optional current acceleration; penalises a jerk at the start.
        warm_start: False forgets the previous solution first (a cold solve).

        Returns a Trajectory over min(slots_left, H) slots. When home cannot be reached in
        slots_left slots, returns the fastest flyable return with ``fastest_return=True``.
        Raises ValueError for invalid inputs and PlannerError when the solver fails.
        """
        cfg = self.config
        q0 = _vec3("pos_m", pos_m)
        v0 = _vec3("vel_m_s", vel_m_s)
        home = _vec3("home_m", cfg.home_m if home_m is None else home_m)
        if slots_left is None or isinstance(slots_left, bool) or not isinstance(
                slots_left, int | np.integer) or slots_left < 1:
            raise ValueError(f"slots_left must be an integer >= 1, got {slots_left!r}")
        slots = int(slots_left)
        wv = _wish("wish_vel_m_s", wish_vel_m_s)
        wq = _wish("wish_pos_m", wish_pos_m)
        a_prev = None if acc_m_s2 is None else _vec3("acc_m_s2", acc_m_s2)
        lo, hi = np.asarray(cfg.lo_m), np.asarray(cfg.hi_m)
        if np.any(q0 < np.asarray(cfg.box_min_m)) or np.any(q0 > np.asarray(cfg.box_max_m)):
            raise ValueError(f"pos_m={q0.tolist()} lies outside the box "
                             f"[{list(cfg.box_min_m)}, {list(cfg.box_max_m)}]")
        if np.any(home < lo - 1e-12) or np.any(home > hi + 1e-12):
            raise ValueError(f"home_m={home.tolist()} lies outside the box with margin "
                             f"[{lo.tolist()}, {hi.tolist()}]")
        vcap = cfg.v_max_m_s + cfg.a_max_m_s2 * cfg.slot_s
        if np.linalg.norm(v0) > vcap:
            raise ValueError(f"vel_m_s={v0.tolist()} is faster than V_max + a_max tau = {vcap} m/s: "
                             "no slot can bring it within the speed limit")
        if wv is not None:
            n = np.linalg.norm(wv, axis=1, keepdims=True)
            wv = wv * np.minimum(1.0, cfg.v_max_m_s / np.maximum(n, 1e-300))
        if wq is not None:
            wq = np.clip(wq, lo, hi)

        if not warm_start:
            self._warm = None
        H = cfg.horizon_slots
        if surely_unreachable(q0, v0, home, slots, cfg):
            log.info("home unreachable in %d slots from %s: fastest return", slots, q0.tolist())
            return self._solve(FASTEST, q0, v0, home, slots, None, None, a_prev, 0.0,
                               "home_unreachable")
        if slots == 1:
            one = self._one_slot(q0, v0, home)
            if one is not None:
                return one
            return self._solve(FASTEST, q0, v0, home, slots, None, None, a_prev, 0.0,
                               "home_unreachable")
        sure = surely_reachable(q0, v0, home, slots, cfg)
        try:
            return self._solve(NORMAL, q0, v0, home, slots, wv, wq, a_prev, 0.0, None)
        except PlannerError as err:
            # Only a problem proven feasible beforehand counts as a solver failure; in the
            # band between the two reachability tests (or under the receding rule) a failed
            # solve means "no flyable way home found", and the fastest return is flown.
            if sure and slots <= H:
                raise
            if err.status not in INFEASIBLE_STATUSES:
                log.info("planner solve failed in the unsure band (%s)", err.status)
            total_ms = float(err.stats.get("solve_ms", 0.0))
            reason = "home_unreachable" if slots <= H else "receding_rule_infeasible"
            log.info("planner problem infeasible (%s, %s): fastest return", err.status, reason)
            return self._solve(FASTEST, q0, v0, home, slots, None, None, a_prev, total_ms, reason,
                               float(err.stats.get("cpu_ms", 0.0)))

    # ------------------------------------------------------------------ internals
    def _one_slot(self, q0: np.ndarray, v0: np.ndarray, home: np.ndarray) -> Trajectory | None:
        """The last slot has a unique candidate (q(1) = home fixes a(0)); None if not flyable.

        With stop_at_home the candidate needs q0 + tau v0 / 2 = home (to check_tol, the C4
        tolerance: the state a previous plan left); solving it as an NLP would give IPOPT 6
        equations for 3 unknowns.
        """
        cfg = self.config
        tau = cfg.slot_s
        v1 = np.zeros(3) if cfg.stop_at_home else 2.0 * (home - q0) / tau - v0
        if np.abs(q0 + 0.5 * tau * (v0 + v1) - home).max() > cfg.check_tol:
            return None
        if np.linalg.norm(v1 - v0) > cfg.a_max_m_s2 * tau + cfg.check_tol or \
                np.linalg.norm(v1) > cfg.v_max_m_s + cfg.check_tol:
            return None
        self._warm = None
        q = np.vstack([q0, home])
        v = np.vstack([v0, v1])
        return Trajectory(t_s=np.array([0.0, tau]), pos_m=q, vel_m_s=v,
                          acc_m_s2=(v1 - v0)[None, :] / tau, status="Solve_Succeeded",
                          solver="closed_form", reaches_home=True)

    def _bounds(self, mode: str, q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
                wv: np.ndarray | None, wq: np.ndarray | None, a_prev: np.ndarray | None,
                prob: Problem) -> dict[str, np.ndarray]:
        cfg, lay = self.config, prob.lay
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

    def _initial_guess(self, q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
                       prob: Problem) -> np.ndarray:
        """Cold start: the straight line to home at constant speed (at most 0.9 V_max)."""
        lay, H, cfg = prob.lay, prob.H, self.config
        M = min(slots, H)
        x = np.zeros(lay.nx)
        frac = np.minimum(np.arange(H + 1) / M, 1.0)[:, None]
        x[lay.q_idx()] = q0[None, :] + frac * (home - q0)[None, :]
        vel = (home - q0) / (M * cfg.slot_s)
        sp = float(np.linalg.norm(vel))
        if sp > 0.9 * cfg.v_max_m_s:
            vel *= 0.9 * cfg.v_max_m_s / sp
        v = np.zeros((H + 1, 3))
        v[1:M] = vel
        v[0] = v0
        a = np.zeros((H + 1, 3))
        a[:M] = np.diff(v[: M + 1], axis=0) / cfg.slot_s
        x[lay.v_idx()] = v
        ai, dai = lay.a_idx(), lay.da_idx()
        if ai is not None and dai is not None:
            x[ai] = a
            x[dai] = np.diff(a, axis=0)
        return x

    def _shifted_warm(self, slots: int, prob: Problem, kind: tuple[str, bool, bool]
                      ) -> _Warm | None:
        """The previous solution shifted to this call, or None for a cold start.

        Cold when there is none, a new mission began, the layout differs, or the kind of
        problem changed (mode, or which wishes are given): a solution of a different
        objective sits on a different active set, and warm-starting the interior point
        from it took more iterations than a cold start (71 against 31 in one measured case).
        """
        w = self._warm
        if w is None or slots > w.slots_left or w.compact != prob.lay.compact or w.kind != kind:
            return None
        H = self.problem.H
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

        return _Warm(shift(w.x, lay.nst, lay.nlast), shift(w.lam_x, lay.nst, lay.nlast),
                     shift_g(w.lam_g), slots, lay.compact, kind)

    def _solve(self, mode: str, q0: np.ndarray, v0: np.ndarray, home: np.ndarray, slots: int,
               wv: np.ndarray | None, wq: np.ndarray | None, a_prev: np.ndarray | None,
               prior_ms: float, reason: str | None, prior_cpu_ms: float = 0.0) -> Trajectory:
        cfg, prob = self.config, self.problem
        M = min(slots, prob.H)
        if prob.solver_name != "ipopt" and M < prob.H and not (
                mode == NORMAL and cfg.stop_at_home):
            # a free last node with an idle tail: fatrop's gap rows cannot be switched off
            if self._fallback is None:
                self._fallback = Problem(cfg, cfg.horizon_slots, "ipopt")
            prob = self._fallback
        b = self._bounds(mode, q0, v0, home, slots, wv, wq, a_prev, prob)
        kind = (mode, wv is not None, wq is not None)
        warm = self._shifted_warm(slots, prob, kind)
        args: dict[str, Any] = {k: b[k] for k in ("lbx", "ubx", "lbg", "ubg", "p")}
        if warm is not None:
            x0 = warm.x.copy()
            x0[prob.lay.q_idx()[0]] = q0
            x0[prob.lay.v_idx()[0]] = v0
            args["x0"] = x0
            if cfg.warm_duals:
                args.update(lam_x0=warm.lam_x, lam_g0=warm.lam_g)
            solver = prob.solver(cfg.warm_duals)
        else:
            args["x0"] = self._initial_guess(q0, v0, home, slots, prob)
            solver = prob.solver(False)
        sol = solver(**args)
        stats = dict(solver.stats())
        status = str(stats.get("return_status", "unknown"))
        if prob.solver_name != "ipopt":
            status = "Solve_Succeeded" if stats.get("success") else f"{prob.solver_name}_{status}"
        solve_ms = prior_ms + 1e3 * float(stats.get("t_wall_total", 0.0))
        cpu_ms = prior_cpu_ms + 1e3 * float(stats.get("t_proc_total", 0.0))
        if warm is not None and not stats.get("success", False) and prob.solver_name == "ipopt":
            # A warm start far from the new optimum (e.g. the wish changed kind) can stall
            # the interior point near the old active set; a cold start then succeeds.
            log.debug("warm-started solve failed (%s); retrying cold", status)
            cold = prob.solver(False)
            args = {k: b[k] for k in ("lbx", "ubx", "lbg", "ubg", "p")}
            args["x0"] = self._initial_guess(q0, v0, home, slots, prob)
            sol = cold(**args)
            stats = dict(cold.stats())
            status = str(stats.get("return_status", "unknown"))
            solve_ms += 1e3 * float(stats.get("t_wall_total", 0.0))
            cpu_ms += 1e3 * float(stats.get("t_proc_total", 0.0))
            stats["retried_cold"] = True
        stats["solve_ms"] = solve_ms
        stats["mode"] = mode
        stats["solver"] = prob.solver_name
        if not stats.get("success", False) and prob.solver_name != "ipopt":
            # fatrop gives up on some instances IPOPT solves: retry those with IPOPT (cold),
            # so that the structure-exploiting solver never costs a plan.
            log.debug("%s failed (%s); retrying with ipopt", prob.solver_name, status)
            if self._fallback is None:
                self._fallback = Problem(cfg, cfg.horizon_slots, "ipopt")
            prob = self._fallback
            b = self._bounds(mode, q0, v0, home, slots, wv, wq, a_prev, prob)
            args_ip = {k: b[k] for k in ("lbx", "ubx", "lbg", "ubg", "p")}
            args_ip["x0"] = self._initial_guess(q0, v0, home, slots, prob)
            fb = prob.solver(False)
            sol = fb(**args_ip)
            stats = dict(fb.stats())
            status = str(stats.get("return_status", "unknown"))
            solve_ms += 1e3 * float(stats.get("t_wall_total", 0.0))
            cpu_ms += 1e3 * float(stats.get("t_proc_total", 0.0))
            stats.update(solve_ms=solve_ms, mode=mode, fallback="ipopt", solver="ipopt")
        stats["cpu_ms"] = cpu_ms
        if not stats.get("success", False):
            self._warm = None
            raise PlannerError(status, stats)
        x = np.asarray(sol["x"]).ravel()
        self._warm = _Warm(x, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                           slots, prob.lay.compact, kind)
        traj = self._trajectory(x, mode, q0, v0, home, slots, M, bool(b["receding"]), status,
                                solve_ms, stats, reason, prob)
        return traj

    def _trajectory(self, x: np.ndarray, mode: str, q0: np.ndarray, v0: np.ndarray,
                    home: np.ndarray, slots: int, M: int, receding: bool, status: str,
                    solve_ms: float, stats: dict[str, Any], reason: str | None,
                    prob: Problem) -> Trajectory:
        cfg, lay = self.config, prob.lay
        tau = cfg.slot_s
        q = x[lay.q_idx()[: M + 1]].copy()
        v = x[lay.v_idx()[: M + 1]].copy()
        q[0], v[0] = q0, v0
        reaches = mode == NORMAL and not receding
        if reaches:
            q[M] = home
            if cfg.stop_at_home:
                v[M] = 0.0
        acc = np.diff(v, axis=0) / tau
        bad = self._violations(q, v, acc, home, slots, mode, receding)
        if bad:
            self._warm = None
            stats["violations"] = bad
            raise PlannerError("constraint_violation", stats,
                               "planner solution breaks constraints: " + "; ".join(bad))
        return Trajectory(
            t_s=tau * np.arange(M + 1, dtype=float), pos_m=q, vel_m_s=v, acc_m_s2=acc,
            fastest_return=mode == FASTEST, status=status if reason is None else f"fastest_return:{reason}",
            solve_ms=solve_ms, cpu_ms=float(stats.get("cpu_ms", 0.0)),
            iterations=int(stats.get("iter_count", 0)),
            solver=str(stats.get("solver", self.problem.solver_name)), reaches_home=reaches,
            stats=stats,
        )

    def _violations(self, q: np.ndarray, v: np.ndarray, acc: np.ndarray, home: np.ndarray,
                    slots: int, mode: str, receding: bool) -> list[str]:
        """Every constraint of the set re-checked in numpy (absolute tolerance check_tol)."""
        cfg = self.config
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
