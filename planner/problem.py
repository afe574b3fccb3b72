"""The CasADi nonlinear program of the planner, built once per horizon H.

Stage-wise layout (so that fatrop's structure detection sees an optimal-control problem):
decision vector [x_0, u_0, x_1, u_1, ..., x_{H-1}, u_{H-1}, x_H] with state
x_k = (q_k, v_k, a_k) (position, node velocity, acceleration of slot k; 9) and control
u_k = a_{k+1} - a_k (3). Constraint rows per stage k < H: 9 gap-closing rows
x_{k+1} - F(x_k, u_k), then 5 path rows (|v_k|^2, |a_k|^2, control point q_k + tau v_k/2);
stage H: |v_H|^2, stop point p = q_H + c_p v_H (3), |p - home|^2.

Modes (whole remaining mission, receding horizon, fastest return, and the idle tail when
fewer than H slots are left) are switched only through bounds and parameters, so one
compiled solver serves every call. Sections: variables / objective / dynamics / bounds / solve.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from planner.config import PlannerConfig
from planner.energy import hover_power_w, smooth_power_w

log = logging.getLogger(__name__)

NXS = 9  # state per stage: q (3), v (3), a (3)
NU = 3  # control per stage: change of acceleration
NST = NXS + NU
NGS = 14  # rows per stage k < H: 9 gap + speed + accel + control point (3)
NGH = 5  # rows of stage H: speed + stop point (3) + distance
INF = np.inf

# Solver statuses that mean "no feasible point" rather than a numerical breakdown.
INFEASIBLE_STATUSES = frozenset({"Infeasible_Problem_Detected", "Restoration_Failed"})


@dataclass(frozen=True)
class Layout:
    """Index arithmetic of the decision vector, the constraints and the parameters.

    ``compact=False`` (stage-wise OCP for fatrop): per stage x = (q, v, a), u = da, rows
    [9 gap, |v|^2, |a|^2, control point (3)]. ``compact=True`` (for IPOPT): per node only
    (q, v); rows per slot [C4 (3), |v(k+1) - v(k)|^2 / tau^2, |v(k)|^2, control point (3)];
    half the variables and a third fewer rows for the same problem.
    """

    H: int
    compact: bool = False

    @property
    def nst(self) -> int:
        """Variables per stage k < H."""
        return 6 if self.compact else NST

    @property
    def nlast(self) -> int:
        """Variables of stage H."""
        return 6 if self.compact else NXS

    @property
    def ngs(self) -> int:
        """Constraint rows per stage k < H."""
        return 8 if self.compact else NGS

    @property
    def gap(self) -> slice:
        """Equality rows of a stage (C4, and for the stage layout v and a updates)."""
        return slice(0, 3) if self.compact else slice(0, NXS)

    @property
    def r_speed(self) -> int:
        return 4 if self.compact else 9

    @property
    def r_accel(self) -> int:
        return 3 if self.compact else 10

    @property
    def r_ctrl(self) -> slice:
        return slice(5, 8) if self.compact else slice(11, 14)

    @property
    def nx(self) -> int:
        return self.nst * self.H + self.nlast

    @property
    def ng(self) -> int:
        return self.ngs * self.H + NGH

    def x_off(self, k: int) -> int:
        return self.nst * k

    # parameter vector: home(3) c_p(1) a_prev(3) w_a0(1) | wv,vw per slot (4H) |
    # wq,qw per node (4(H+1)) | we per node (H+1) | wj per slot (H)
    @property
    def np_(self) -> int:
        return 8 + 4 * self.H + 4 * (self.H + 1) + (self.H + 1) + self.H

    @property
    def p_vel(self) -> int:
        return 8

    @property
    def p_pos(self) -> int:
        return 8 + 4 * self.H

    @property
    def p_energy(self) -> int:
        return self.p_pos + 4 * (self.H + 1)

    @property
    def p_jerk(self) -> int:
        return self.p_energy + self.H + 1

    def q_idx(self) -> np.ndarray:
        """[H+1, 3] indices of q_l in x."""
        return np.array([[self.x_off(k) + i for i in range(3)] for k in range(self.H + 1)])

    def v_idx(self) -> np.ndarray:
        return self.q_idx() + 3

    def a_idx(self) -> np.ndarray | None:
        """[H+1, 3] indices of a_l (stage layout only)."""
        return None if self.compact else self.q_idx() + 6

    def da_idx(self) -> np.ndarray | None:
        """[H, 3] indices of u_k (stage layout only)."""
        return None if self.compact else self.q_idx()[: self.H] + 9


def build_nlp(cfg: PlannerConfig, H: int, compact: bool = False) -> tuple[dict[str, Any], Layout]:
    """Symbolic NLP {x, p, f, g} for horizon H (SX, stage-wise ordered)."""
    if compact:
        return build_compact_nlp(cfg, H)
    lay = Layout(H)
    tau = cfg.slot_s
    x = ca.SX.sym("x", lay.nx)
    p = ca.SX.sym("p", lay.np_)

    # --- variables -------------------------------------------------------------------
    def q(k: int) -> ca.SX:
        return x[lay.x_off(k): lay.x_off(k) + 3]

    def v(k: int) -> ca.SX:
        return x[lay.x_off(k) + 3: lay.x_off(k) + 6]

    def a(k: int) -> ca.SX:
        return x[lay.x_off(k) + 6: lay.x_off(k) + 9]

    def da(k: int) -> ca.SX:
        return x[lay.x_off(k) + 9: lay.x_off(k) + 12]

    home = p[0:3]
    c_p = p[3]
    a_prev = p[4:7]
    w_a0 = p[7]

    # --- objective -------------------------------------------------------------------
    inv_v2 = 1.0 / cfg.v_max_m_s**2
    inv_q2 = 1.0 / (cfg.v_max_m_s * tau) ** 2
    inv_a2 = 1.0 / cfg.a_max_m_s2**2
    inv_ph = 1.0 / hover_power_w(cfg.rotor)
    f = w_a0 * ca.sumsqr(a(0) - a_prev) * inv_a2
    for k in range(H):
        o = lay.p_vel + 4 * k
        vbar = v(k) + 0.5 * tau * a(k)  # slot-mean velocity, the paper's v(l) in C4
        f += p[o] * ca.sumsqr(vbar - p[o + 1: o + 4]) * inv_v2
        f += p[lay.p_jerk + k] * ca.sumsqr(da(k)) * inv_a2
    for k in range(H + 1):
        o = lay.p_pos + 4 * k
        f += p[o] * ca.sumsqr(q(k) - p[o + 1: o + 4]) * inv_q2
        vh2 = v(k)[0] ** 2 + v(k)[1] ** 2
        f += p[lay.p_energy + k] * smooth_power_w(vh2, cfg.rotor, cfg.energy_eps_m_s, ca.sqrt) * inv_ph

    # --- dynamics (gap-closing) and path constraints, stage by stage -----------------
    g = []
    for k in range(H):
        g.append(q(k + 1) - (q(k) + tau * v(k) + 0.5 * tau * tau * a(k)))  # C4
        g.append(v(k + 1) - (v(k) + tau * a(k)))
        g.append(a(k + 1) - (a(k) + da(k)))
        g.append(ca.sumsqr(v(k)))  # C7
        g.append(ca.sumsqr(a(k)))  # C6
        g.append(q(k) + 0.5 * tau * v(k))  # C5 between nodes (Bezier control point)
    stop_pt = q(H) + c_p * v(H)
    g.append(ca.sumsqr(v(H)))
    g.append(stop_pt)
    g.append(ca.sumsqr(stop_pt - home))
    return {"x": x, "p": p, "f": f, "g": ca.vertcat(*g)}, lay


def build_compact_nlp(cfg: PlannerConfig, H: int) -> tuple[dict[str, Any], Layout]:
    """The same problem on node variables (q, v) only: a(l) = (v(l+1) - v(l)) / tau."""
    lay = Layout(H, compact=True)
    tau = cfg.slot_s
    x = ca.SX.sym("x", lay.nx)
    p = ca.SX.sym("p", lay.np_)

    # --- variables -------------------------------------------------------------------
    def q(k: int) -> ca.SX:
        return x[lay.x_off(k): lay.x_off(k) + 3]

    def v(k: int) -> ca.SX:
        return x[lay.x_off(k) + 3: lay.x_off(k) + 6]

    def a(k: int) -> ca.SX:
        return (v(k + 1) - v(k)) / tau

    home = p[0:3]
    c_p = p[3]

    # --- objective (term by term as in build_nlp) -------------------------------------
    inv_v2 = 1.0 / cfg.v_max_m_s**2
    inv_q2 = 1.0 / (cfg.v_max_m_s * tau) ** 2
    inv_a2 = 1.0 / cfg.a_max_m_s2**2
    inv_ph = 1.0 / hover_power_w(cfg.rotor)
    f = p[7] * ca.sumsqr(a(0) - p[4:7]) * inv_a2
    for k in range(H):
        o = lay.p_vel + 4 * k
        f += p[o] * ca.sumsqr(0.5 * (v(k) + v(k + 1)) - p[o + 1: o + 4]) * inv_v2
        if k + 2 <= H:
            f += p[lay.p_jerk + k] * ca.sumsqr(a(k + 1) - a(k)) * inv_a2
    for k in range(H + 1):
        o = lay.p_pos + 4 * k
        f += p[o] * ca.sumsqr(q(k) - p[o + 1: o + 4]) * inv_q2
        vh2 = v(k)[0] ** 2 + v(k)[1] ** 2
        f += p[lay.p_energy + k] * smooth_power_w(vh2, cfg.rotor, cfg.energy_eps_m_s, ca.sqrt) * inv_ph

    # --- dynamics and path constraints, slot by slot -------------------------------------
    g = []
    for k in range(H):
        g.append(q(k + 1) - q(k) - 0.5 * tau * (v(k) + v(k + 1)))  # C4
        g.append(ca.sumsqr(a(k)))  # C6
        g.append(ca.sumsqr(v(k)))  # C7
        g.append(q(k) + 0.5 * tau * v(k))  # C5 between nodes
    stop_pt = q(H) + c_p * v(H)
    g.append(ca.sumsqr(v(H)))
    g.append(stop_pt)
    g.append(ca.sumsqr(stop_pt - home))
    return {"x": x, "p": p, "f": f, "g": ca.vertcat(*g)}, lay


def ipopt_options(cfg: PlannerConfig, warm: bool) -> dict[str, Any]:
    """IPOPT options: quiet, tight constraint tolerance, warm start with primal and dual values."""
    o: dict[str, Any] = {
        "print_time": False,
        "record_time": True,
        "error_on_fail": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": cfg.tol,
        "ipopt.constr_viol_tol": cfg.constr_tol,
        "ipopt.max_iter": cfg.max_iter,
        "ipopt.linear_solver": "mumps",
        "ipopt.mu_strategy": "adaptive",
    }
    if warm:
        o.update({
            "ipopt.max_iter": min(cfg.max_iter, cfg.warm_max_iter),
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_bound_frac": 1e-9,
            "ipopt.warm_start_slack_bound_push": 1e-9,
            "ipopt.warm_start_slack_bound_frac": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-6,
        })
    return o


FATROP_WARM: dict[str, Any] = {"mu_init": 1e-3, "bound_push": 1e-4, "bound_frac": 1e-4}


def fatrop_options(cfg: PlannerConfig, H: int, warm: bool) -> dict[str, Any]:
    """fatrop through nlpsol with the stage structure given explicitly (manual detection)."""
    fo: dict[str, Any] = {"print_level": 0, "tol": cfg.tol, "max_iter": cfg.fatrop_max_iter}
    if warm:  # fatrop takes a primal initial guess only (no multipliers through nlpsol)
        fo.update(FATROP_WARM)
    return {
        "print_time": False,
        "record_time": True,
        "error_on_fail": False,
        "structure_detection": "manual",
        "N": H,
        "nx": [NXS] * (H + 1),
        "nu": [NU] * H + [0],
        "ng": [NGS - NXS] * H + [NGH],
        "fatrop": fo,
    }


class Problem:
    """One horizon's compiled solvers (cold and warm) and its bound/parameter builders."""

    def __init__(self, cfg: PlannerConfig, H: int, solver: str | None = None):
        self.cfg = cfg
        self.H = H
        self.solver_name = solver or cfg.solver
        nlp, self.lay = build_nlp(cfg, H, compact=self.solver_name == "ipopt" and cfg.ipopt_compact)
        self._nlp = nlp
        self._solvers: dict[bool, Any] = {}
        self._g_fun = ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"]])

    def solver(self, warm: bool) -> Any:
        """The compiled solver (built on first use; a cold and a warm-start variant)."""
        if warm not in self._solvers:
            if self.solver_name == "ipopt":
                opts = ipopt_options(self.cfg, warm)
            elif self.solver_name == "fatrop":
                opts = fatrop_options(self.cfg, self.H, warm)
            else:
                raise ValueError(f"unknown solver {self.solver_name!r}")
            self._solvers[warm] = ca.nlpsol(f"planner_{self.solver_name}_{self.H}",
                                            self.solver_name, self._nlp, opts)
        return self._solvers[warm]

    def constraints(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """g(x, p) [ng] evaluated numerically (for diagnostics)."""
        return np.asarray(self._g_fun(x, p)).ravel()
