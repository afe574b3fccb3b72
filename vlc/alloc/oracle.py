"""Reference solver for one slot: the quality ceiling the learned allocators are measured by.

For a fixed UAV position (hence channel h), LED set A (the N_a LEDs of the hybrid dimming)
and SIC order, minimising the transmit power of P1 over the precoder W is a second-order
cone program (SOCP). Write the precoder as W = swing * U for the active rows, and
G = (R_pd eta_eo swing / sigma) H_sorted A, so that Z = G U has Z[p, q] = the (noise
normalised) amplitude of the stream decoded at position q seen by the user at position p.
With Z[p, p] >= 0 (without loss of generality for real precoding: flipping the sign of
w_k flips neither any rate nor the power) C1 becomes

    Z[p, p] >= sqrt(gamma) || (Z[p, p+1], ..., Z[p, K-1], 1) ||,   gamma = 2^R_min - 1

(for ``imdd`` gamma = (2^(2 R_min) - 1) 2 pi / e). The objective P_led = V_led (zeta
swing sum |U| + phi N_a I_DC) is linear in |U| (E5), C3 is sum_q |U[n, q]| <= 1 per LED
and C2 (transmit power <= P_max, E6) is a bound on sum |U|. With ``CommParams.sic_check``
the decodability conditions (user j after p decodes stream p) are added the same way with
Z[j, p] >= 0, a conservative (inner) restriction. With ``consistent_order`` the solution
is also forced to respect the model's own SIC rule (ascending (h_k^T A w_k)^2, DESIGN 3.3)
through the linear constraints Z[p+1, p+1] >= (1 + 1e-3) Z[p, p]; by default the order is
a decision returned in ``Allocation.sic_order`` (weakest channel decoded first).

When the SOCP is infeasible the solver maximises the noise margin s instead: the same
cones with the noise entry 1 replaced by a variable s. s* >= 1 iff the power problem is
feasible, and 20 log10(1/s*) dB is the SNR the configuration lacks; its solution is the
best-effort precoder reported with the smallest C1 violation found.

Search over LED sets and positions (documented in docs/model.md):
- LED set: start from the N_a LEDs with the largest per-user-normalised gain
  sum_k h_nk / max_n' h_n'k, then a first-improvement swap search (swap a selected LED
  with an unselected one) over the few weakest selected and strongest unselected LEDs.
- SIC order: ascending ||A h_k|| (the usual weak-first NOMA order) and ascending
  max_n a_n h_nk; the better is kept.
- Hover position: a coarse grid over the users' bounding square (widened by a margin) at
  a few altitudes of the flight box, then a compass (pattern) search with step halving.

Backends: ``clarabel`` (the SOCP in conic form handed straight to Clarabel, default),
``cvxpy`` (cvxpy with DPP Parameters and Clarabel) and ``casadi`` (casadi.Opti conic
interface with SuperSCS). All three solve the same problem; see docs/bench-model.md for
their speed. Solver times are the solvers' own reports (vlc/ reads no clock).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from vlc.alloc.types import Allocation, Observation
from vlc.channel import led_directions, los_gain
from vlc.dimming import hybrid_dimming, peak_swing_a
from vlc.noma import rates as noma_rates
from vlc.noma import sinr_target
from vlc.params import SystemParams
from vlc.power import circuit_power_w, led_power_w

log = logging.getLogger(__name__)

__all__ = [
    "BACKENDS",
    "HoverResult",
    "OracleAllocator",
    "OracleResult",
    "default_order",
    "initial_led_set",
    "noise_margin_db",
    "search_hover",
    "solve_position",
    "solve_slot",
]

BACKENDS = ("clarabel", "cvxpy", "casadi")
_ORDER_GAP = 1e-3  # relative gap between consecutive effective gains with consistent_order
_RATE_TOL = 1e-6  # relative rate shortfall accepted as solver rounding (= FEASIBILITY_TOL)


@dataclass(frozen=True)
class OracleResult:
    """Outcome of one SOCP (or of a search: the best one found).

    precoder_a: [N, K] A (zero rows for inactive LEDs); led_mask: [N] bool; order: [K]
    SIC order (position -> user); rates_bit_s_hz: [K] on the channel the solver saw.
    status: "optimal" (power minimised, C1-C3 hold), "infeasible" (best effort: the max
    noise-margin solution), "dc_over_budget" (C2 fails with zero signal: DC + circuit power
    exceed P_max), "error: ..." (solver failure; precoder zero).
    violation_c1: mean relative rate shortfall (C1 of vlc.system), 0 when feasible.
    snr_margin_db: 20 log10(s*) of the margin problem (< 0: SNR missing), +inf when the
    power problem was feasible and the margin was not computed.
    """

    status: str
    feasible: bool
    precoder_a: np.ndarray
    led_mask: np.ndarray
    i_dc_a: float
    order: np.ndarray
    p_led_w: float
    p_cir_w: float
    rates_bit_s_hz: np.ndarray
    violation_c1: float
    snr_margin_db: float
    backend: str
    solver_time_s: float
    n_solves: int = 1
    position_m: np.ndarray | None = None

    @property
    def p_tx_w(self) -> float:
        """Transmit power P_led + P_cir [W] (C2)."""
        return self.p_led_w + self.p_cir_w

    def score(self) -> tuple[int, float]:
        """Sort key, smaller is better: feasible by power, then infeasible by margin."""
        if self.feasible:
            return (0, self.p_tx_w)
        if self.status == "dc_over_budget" or self.status.startswith("error"):
            return (2, self.violation_c1)
        return (1, -self.snr_margin_db)


# --------------------------------------------------------------------------- helpers


def default_order(h: np.ndarray, led_mask: np.ndarray, rule: str = "norm") -> np.ndarray:
    """SIC order [K] for channel h [K, N] and mask [N]: weakest user first.

    rule "norm": ascending ||A h_k||_2; "max": ascending max_n a_n h_nk.
    """
    ha = np.asarray(h, float)[:, np.asarray(led_mask, bool)]
    key = np.linalg.norm(ha, axis=1) if rule == "norm" else ha.max(axis=1, initial=0.0)
    return np.argsort(key, kind="stable")


def initial_led_set(h: np.ndarray, n_active: int) -> np.ndarray:
    """[N] bool mask of the n_active LEDs with the largest sum_k h_nk / max_n' h_n'k."""
    h = np.asarray(h, float)
    best = h.max(axis=1, keepdims=True)
    norm = np.divide(h, best, out=np.zeros_like(h), where=best > 0)
    score = norm.sum(axis=0) + 1e-9 * h.sum(axis=0)
    mask = np.zeros(h.shape[1], bool)
    mask[np.argsort(-score, kind="stable")[:n_active]] = True
    return mask


def _validate_inputs(h: Any, led_mask: Any, order: Any, params: SystemParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h = np.asarray(h, dtype=float)
    if h.ndim != 2:
        raise ValueError(f"h must have shape [K, N], got shape {h.shape}")
    k, n = h.shape
    if n != params.led.n_leds:
        raise ValueError(f"h has N={n} LEDs but params.led.n_leds={params.led.n_leds}")
    if not np.all(np.isfinite(h)):
        raise ValueError("h has non-finite values")
    mask = np.asarray(led_mask)
    if mask.shape != (n,):
        raise ValueError(f"led_mask must have shape ({n},), got {mask.shape}")
    mask = mask.astype(bool)
    if order is None:
        order = default_order(h, mask)
    order = np.asarray(order, dtype=np.int64)
    if order.shape != (k,) or not np.array_equal(np.sort(order), np.arange(k)):
        raise ValueError(f"order must be a permutation of 0..{k - 1}, got {order!r}")
    return h, mask, order


@dataclass
class _Cone:
    """Sparsity structure of the conic problem for (n_active, K, flags), built once.

    Variables x = [u (N_a K), t (N_a K), y (robust bounds), s (margin mode)]. Entries of A
    are coef * G[gj, gn] (gabs: |G|) where gj >= 0, else the constant coef.
    """

    n: int
    k: int
    n_x: int
    n_nonneg: int
    soc_dims: list[int]
    rows: np.ndarray = field(repr=False)
    cols: np.ndarray = field(repr=False)
    coef: np.ndarray = field(repr=False)
    gj: np.ndarray = field(repr=False)
    gn: np.ndarray = field(repr=False)
    gabs: np.ndarray = field(repr=False)
    b: np.ndarray = field(repr=False)
    budget_row: int = 0
    s_index: int = -1


@lru_cache(maxsize=64)
def _structure(n: int, k: int, inv_sqrt_gamma: float, margin: bool, sic_check: bool,
               consistent: bool, rho: float = 0.0) -> _Cone:
    nv = n * k
    pairs = [(p, p) for p in range(k)]
    if sic_check:
        pairs += [(j, p) for p in range(k) for j in range(p + 1, k)]
    robust = rho > 0
    # y[(j, p), q] >= |Z[j, q]| + rho |G_j| . t[:, q] for q > p (robust interference bound)
    y_index: dict[tuple[int, int, int], int] = {}
    if robust:
        for j, p in pairs:
            for q in range(p + 1, k):
                y_index[(j, p, q)] = 2 * nv + len(y_index)
    n_x = 2 * nv + len(y_index) + (1 if margin else 0)
    s_idx = n_x - 1 if margin else -1
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    coef: list[np.ndarray] = []
    gj: list[np.ndarray] = []
    gn: list[np.ndarray] = []
    gabs: list[np.ndarray] = []
    b: list[float] = []
    r = 0
    nn = np.arange(n)

    def add(row: Any, col: Any, val: Any, j: Any = -1, ni: Any = 0, absval: bool = False) -> None:
        col = np.atleast_1d(col)
        m = col.size
        rows.append(np.broadcast_to(row, (m,)).astype(int))
        cols.append(col.astype(int))
        coef.append(np.broadcast_to(np.asarray(val, float), (m,)).copy())
        gj.append(np.broadcast_to(j, (m,)).astype(int))
        gn.append(np.broadcast_to(ni, (m,)).astype(int))
        gabs.append(np.full(m, absval))

    def zrow(row: int, j: int, q: int, scale: float) -> None:
        # A entries -scale * G[j, :] at u[:, q], so the slack holds +scale * Z[j, q]
        add(row, nn * k + q, -scale, j, nn)

    def trow(row: int, j: int, q: int, scale: float) -> None:
        # A entries -scale * |G[j, :]| at t[:, q]: slack holds +scale * |G_j| . t[:, q]
        add(row, nv + nn * k + q, -scale, j, nn, absval=True)

    idx = np.arange(nv)
    # nonnegative cone: u - t <= 0, -u - t <= 0
    for sign in (1.0, -1.0):
        add(r + idx, idx, sign)
        add(r + idx, nv + idx, -1.0)
        b.extend([0.0] * nv)
        r += nv
    # C3: sum_q t[n, q] <= 1
    for i in range(n):
        add(r, nv + i * k + np.arange(k), 1.0)
        b.append(1.0)
        r += 1
    # C2: sum t <= budget (b filled per solve)
    budget_row = r
    add(r, nv + idx, 1.0)
    b.append(0.0)
    r += 1
    # consistent order: (1 + gap) Z[p, p] - Z[p+1, p+1] <= 0 (on the channel given)
    if consistent:
        for p in range(k - 1):
            zrow(r, p, p, -(1.0 + _ORDER_GAP))
            zrow(r, p + 1, p + 1, 1.0)
            b.append(0.0)
            r += 1
    # robust: +-Z[j, q] + rho |G_j| . t[:, q] - y <= 0
    for (j, _p, q), yi in y_index.items():
        for sign in (1.0, -1.0):
            zrow(r, j, q, -sign)
            trow(r, j, q, -rho)
            add(r, yi, -1.0)
            b.append(0.0)
            r += 1
    n_nonneg = r
    # second-order cones
    soc_dims: list[int] = []
    for j, p in pairs:
        zrow(r, j, p, inv_sqrt_gamma)
        if robust:  # worst-case signal Z[j, p] - rho |G_j| . t[:, p]
            trow(r, j, p, -rho * inv_sqrt_gamma)
        b.append(0.0)
        r += 1
        for q in range(p + 1, k):
            if robust:
                add(r, y_index[(j, p, q)], -1.0)
            else:
                zrow(r, j, q, 1.0)
            b.append(0.0)
            r += 1
        if margin:
            add(r, s_idx, -1.0)
            b.append(0.0)
        else:
            b.append(1.0)
        r += 1
        soc_dims.append(k - p + 1)
    return _Cone(n=n, k=k, n_x=n_x, n_nonneg=n_nonneg, soc_dims=soc_dims,
                 rows=np.concatenate(rows), cols=np.concatenate(cols), coef=np.concatenate(coef),
                 gj=np.concatenate(gj), gn=np.concatenate(gn), gabs=np.concatenate(gabs),
                 b=np.array(b), budget_row=budget_row, s_index=s_idx)


def _solve_clarabel(g: np.ndarray, budget: float, inv_sqrt_gamma: float, margin: bool,
                    sic_check: bool, consistent: bool,
                    rho: float = 0.0) -> tuple[str, np.ndarray | None, float, float]:
    """Returns (status, U [n, K] or None, s*, solver time)."""
    import clarabel
    import scipy.sparse as sp

    k, n = g.shape
    st = _structure(n, k, inv_sqrt_gamma, margin, sic_check, consistent, rho)
    gj = np.maximum(st.gj, 0)
    gv = np.where(st.gabs, np.abs(g[gj, st.gn]), g[gj, st.gn])
    data = np.where(st.gj >= 0, st.coef * gv, st.coef)
    a = sp.csc_matrix((data, (st.rows, st.cols)), shape=(len(st.b), st.n_x))
    bvec = st.b.copy()
    bvec[st.budget_row] = budget
    q = np.zeros(st.n_x)
    if margin:
        q[st.s_index] = -1.0
        q[n * k:2 * n * k] = 1e-6  # among max-margin precoders prefer low power
    else:
        q[n * k:2 * n * k] = 1.0
    p_mat = sp.csc_matrix((st.n_x, st.n_x))
    cones = [clarabel.NonnegativeConeT(st.n_nonneg)] + [clarabel.SecondOrderConeT(d) for d in st.soc_dims]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_iter = 200
    solver = clarabel.DefaultSolver(p_mat, q, a, bvec, cones, settings)
    sol = solver.solve()
    status = str(sol.status).split(".")[-1]
    x = np.asarray(sol.x)
    t = float(sol.solve_time)
    if status in ("Solved", "AlmostSolved"):
        u = x[:n * k].reshape(n, k)
        s = float(x[st.s_index]) if margin else math.nan
        return "solved", u, s, t
    if status in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
        return "infeasible", None, math.nan, t
    return f"error: clarabel {status}", None, math.nan, t


class _CvxpyProblem:
    """The power-minimisation SOCP as a parametrised (DPP) cvxpy problem."""

    def __init__(self, n: int, k: int, inv_sqrt_gamma: float, sic_check: bool, consistent: bool):
        import cvxpy as cp

        self.g = cp.Parameter((k, n))
        self.budget = cp.Parameter(nonneg=True)
        self.u = cp.Variable((n, k))
        z = self.g @ self.u
        cons = [cp.sum(cp.abs(self.u), axis=1) <= 1, cp.sum(cp.abs(self.u)) <= self.budget]
        pairs = [(p, p) for p in range(k)]
        if sic_check:
            pairs += [(j, p) for p in range(k) for j in range(p + 1, k)]
        for j, p in pairs:
            rest = cp.hstack([z[j, p + 1:], cp.Constant(np.ones(1))]) if p + 1 < k else cp.Constant(np.ones(1))
            cons.append(cp.SOC(inv_sqrt_gamma * z[j, p], rest))
        if consistent:
            for p in range(k - 1):
                cons.append((1.0 + _ORDER_GAP) * z[p, p] <= z[p + 1, p + 1])
        self.problem = cp.Problem(cp.Minimize(cp.sum(cp.abs(self.u))), cons)
        assert self.problem.is_dpp()

    def solve(self, g: np.ndarray, budget: float) -> tuple[str, np.ndarray | None, float]:
        import cvxpy as cp

        self.g.value = g
        self.budget.value = max(budget, 0.0)
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.SolverError as e:
            return f"error: cvxpy {e}", None, math.nan
        t = float(self.problem.solver_stats.solve_time or math.nan)
        if self.problem.status in ("optimal", "optimal_inaccurate"):
            return "solved", np.asarray(self.u.value), t
        if self.problem.status in ("infeasible", "infeasible_inaccurate"):
            return "infeasible", None, t
        return f"error: cvxpy {self.problem.status}", None, t


@lru_cache(maxsize=16)
def _cvxpy_problem(n: int, k: int, inv_sqrt_gamma: float, sic_check: bool, consistent: bool) -> _CvxpyProblem:
    return _CvxpyProblem(n, k, inv_sqrt_gamma, sic_check, consistent)


class _CasadiProblem:
    """The power-minimisation SOCP with casadi.Opti('conic') and SuperSCS."""

    def __init__(self, n: int, k: int, inv_sqrt_gamma: float, sic_check: bool, consistent: bool):
        import casadi as ca

        opti = ca.Opti("conic")
        self.u = opti.variable(n, k)
        tt = opti.variable(n, k)
        self.g = opti.parameter(k, n)
        self.budget = opti.parameter()
        z = self.g @ self.u
        opti.subject_to(ca.vec(self.u - tt) <= 0)
        opti.subject_to(ca.vec(-self.u - tt) <= 0)
        opti.subject_to(ca.sum2(tt) <= 1)
        opti.subject_to(ca.sum1(ca.sum2(tt)) <= self.budget)
        pairs = [(p, p) for p in range(k)]
        if sic_check:
            pairs += [(j, p) for p in range(k) for j in range(p + 1, k)]
        for j, p in pairs:
            rest = ca.vertcat(z[j, p + 1:].T, 1) if p + 1 < k else ca.DM(1)
            opti.subject_to(ca.norm_2(rest) <= inv_sqrt_gamma * z[j, p])
        if consistent:
            for p in range(k - 1):
                opti.subject_to((1.0 + _ORDER_GAP) * z[p, p] <= z[p + 1, p + 1])
        opti.minimize(ca.sum1(ca.sum2(tt)))
        opti.solver("superscs", {"error_on_fail": False}, {"eps": 1e-8, "verbose": 0, "max_iters": 5000})
        self.opti = opti

    def solve(self, g: np.ndarray, budget: float) -> tuple[str, np.ndarray | None, float]:
        self.opti.set_value(self.g, g)
        self.opti.set_value(self.budget, max(budget, 0.0))
        try:
            sol = self.opti.solve()
        except RuntimeError as e:
            return f"error: casadi {str(e).splitlines()[-1]}", None, math.nan
        stats = self.opti.stats()
        t = float(stats.get("t_wall_total", stats.get("t_proc_total", math.nan)))
        if stats.get("success", False):
            return "solved", np.atleast_2d(np.asarray(sol.value(self.u))).reshape(self.u.shape), t
        rs = str(stats.get("return_status", ""))
        if "nfeas" in rs:
            return "infeasible", None, t
        return f"error: casadi {rs}", None, t


@lru_cache(maxsize=16)
def _casadi_problem(n: int, k: int, inv_sqrt_gamma: float, sic_check: bool, consistent: bool) -> _CasadiProblem:
    return _CasadiProblem(n, k, inv_sqrt_gamma, sic_check, consistent)


# --------------------------------------------------------------------------- one SOCP


def solve_slot(h: Any, led_mask: Any, order: Any, params: SystemParams, *,
               backend: str = "clarabel", consistent_order: bool = False,
               margin_on_failure: bool = True, robust: bool = False) -> OracleResult:
    """Minimise the transmit power for channel ``h`` [K, N] (estimate or truth), LED set
    ``led_mask`` [N] and SIC order ``order`` [K] (None: :func:`default_order`).

    The DC bias is the hybrid dimming's I_DC for ``params.led.dimming_eta``; the mask
    should hold N_a LEDs (C8), otherwise the result says C8 fails (it is still solved).
    ``robust=True`` (Clarabel backend only) treats ``h`` as the estimate h_hat and meets C1
    for every true channel within the CSI bound |h - h_hat| <= delta |h| (E4): with
    rho = delta / (1 - delta), the signal is bounded below by
    h_hat^T w_k - rho |h_hat|^T |w_k| and each interference amplitude above by
    |h_hat^T w_i| + rho |h_hat|^T |w_i|.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if robust and backend != "clarabel":
        raise ValueError(f"robust=True needs backend 'clarabel', got {backend!r}")
    h, mask, order = _validate_inputs(h, led_mask, order, params)
    led, comm, optics = params.led, params.comm, params.optics
    k, n_leds = h.shape
    n_a_dim, i_dc = hybrid_dimming(led.dimming_eta, n_leds, led)
    n_a = int(mask.sum())
    if n_a != n_a_dim:
        log.debug("led_mask has %d LEDs, hybrid dimming asks for %d", n_a, n_a_dim)
    swing = float(peak_swing_a(i_dc, led))
    gamma = sinr_target(comm.r_min_bit_s_hz, comm.rate_model)
    p_cir = float(circuit_power_w(n_a, comm))
    p_dc = led.v_led_v * led.phi_conv * n_a * i_dc
    zero_w = np.zeros((n_leds, k))

    def result(status: str, w: np.ndarray, margin_db: float, t: float, n_solves: int) -> OracleResult:
        r = noma_rates(h, w, mask, comm, optics, order=order, validate=False)
        viol = float(np.mean(np.maximum(0.0, 1.0 - r / comm.r_min_bit_s_hz))) if comm.r_min_bit_s_hz > 0 else 0.0
        p_led = float(led_power_w(w, mask, i_dc, led))
        feasible = (status == "optimal" and viol <= _RATE_TOL and p_led + p_cir <= comm.p_max_w * (1 + 1e-9))
        if status == "optimal" and not feasible:
            status = "infeasible"
        return OracleResult(status=status, feasible=feasible, precoder_a=w, led_mask=mask.copy(),
                            i_dc_a=i_dc, order=order, p_led_w=p_led, p_cir_w=p_cir,
                            rates_bit_s_hz=r, violation_c1=viol, snr_margin_db=margin_db,
                            backend=backend, solver_time_s=t, n_solves=n_solves)

    if p_dc + p_cir > comm.p_max_w:
        return result("dc_over_budget", zero_w, -math.inf, 0.0, 0)
    if gamma <= 0:
        return result("optimal", zero_w, math.inf, 0.0, 0)
    if n_a == 0 or swing <= 0:
        return result("infeasible", zero_w, -math.inf, 0.0, 0)
    budget = (comm.p_max_w - p_cir - p_dc) / (led.v_led_v * led.zeta_amp * swing) if led.zeta_amp > 0 else 1e9
    budget = min(budget, float(n_a))  # C3 already implies sum |U| <= N_a
    c = optics.responsivity_a_per_w * optics.eo_efficiency_w_per_a
    g = (c * swing / math.sqrt(comm.noise_var_a2)) * h[order][:, mask]  # [K, N_a]
    inv_sqrt_gamma = 1.0 / math.sqrt(gamma)
    sic = comm.sic_check
    delta = optics.csi_error_rel
    rho = delta / (1.0 - delta) if robust else 0.0

    def to_w(u: np.ndarray) -> np.ndarray:
        w = np.zeros((n_leds, k))
        w[np.ix_(np.flatnonzero(mask), order)] = swing * u
        return w

    if backend == "clarabel":
        status, u, _, t = _solve_clarabel(g, budget, inv_sqrt_gamma, False, sic, consistent_order, rho)
    elif backend == "cvxpy":
        status, u, t = _cvxpy_problem(n_a, k, inv_sqrt_gamma, sic, consistent_order).solve(g, budget)
    else:
        status, u, t = _casadi_problem(n_a, k, inv_sqrt_gamma, sic, consistent_order).solve(g, budget)
    if status == "solved" and u is not None:
        return result("optimal", to_w(u), math.inf, t, 1)
    if status.startswith("error") or not margin_on_failure:
        log.debug("oracle SOCP: %s", status)
        return result(status if status.startswith("error") else "infeasible", zero_w, -math.inf, t, 1)
    # infeasible: maximise the noise margin s (always feasible: U = 0, s = 0)
    status2, u2, s, t2 = _solve_clarabel(g, budget, inv_sqrt_gamma, True, sic, consistent_order, rho)
    if status2 != "solved" or u2 is None:
        return result(f"error: margin problem {status2}", zero_w, -math.inf, t + t2, 2)
    margin_db = 20.0 * math.log10(s) if s > 0 else -math.inf
    return result("infeasible", to_w(u2), margin_db, t + t2, 2)


def noise_margin_db(h: Any, led_mask: Any, order: Any, params: SystemParams, *,
                    consistent_order: bool = False, robust: bool = False) -> float:
    """Largest factor (in dB, 20 log10 s*) by which the noise amplitude could grow with C1-C3
    still satisfiable for this channel h [K, N], LED set and SIC order; < 0 when infeasible.

    Because the cones are homogeneous in (W, sigma), P1 at this configuration is feasible
    for noise variance sigma'^2 iff sigma'^2 <= s*^2 sigma^2. -inf when C2 fails at zero
    signal, +inf when R_min = 0.
    """
    h, mask, order = _validate_inputs(h, led_mask, order, params)
    led, comm, optics = params.led, params.comm, params.optics
    n_a = int(mask.sum())
    _, i_dc = hybrid_dimming(led.dimming_eta, h.shape[1], led)
    swing = float(peak_swing_a(i_dc, led))
    gamma = sinr_target(comm.r_min_bit_s_hz, comm.rate_model)
    p_cir = float(circuit_power_w(n_a, comm))
    p_dc = led.v_led_v * led.phi_conv * n_a * i_dc
    if p_dc + p_cir > comm.p_max_w or n_a == 0 or swing <= 0:
        return -math.inf
    if gamma <= 0:
        return math.inf
    budget = (comm.p_max_w - p_cir - p_dc) / (led.v_led_v * led.zeta_amp * swing) if led.zeta_amp > 0 else 1e9
    c = optics.responsivity_a_per_w * optics.eo_efficiency_w_per_a
    g = (c * swing / math.sqrt(comm.noise_var_a2)) * h[order][:, mask]
    delta = optics.csi_error_rel
    status, _, s, _ = _solve_clarabel(g, min(budget, float(n_a)), 1.0 / math.sqrt(gamma), True,
                                      comm.sic_check, consistent_order,
                                      delta / (1.0 - delta) if robust else 0.0)
    if status != "solved":
        return math.nan
    return 20.0 * math.log10(s) if s > 0 else -math.inf


# --------------------------------------------------------------------------- searches


def _with_position(res: OracleResult, pos: np.ndarray | None, n_solves: int) -> OracleResult:
    from dataclasses import replace

    return replace(res, position_m=None if pos is None else np.asarray(pos, float), n_solves=n_solves)


def solve_position(h: np.ndarray, params: SystemParams, *, backend: str = "clarabel",
                   consistent_order: bool = False, swap_rounds: int = 2, swap_width: int = 3,
                   orders: tuple[str, ...] = ("norm", "max"), margin_on_failure: bool = True,
                   robust: bool = False) -> OracleResult:
    """Best LED set and SIC order for one channel h [K, N] (one UAV position).

    LED set: :func:`initial_led_set`, then up to ``swap_rounds`` rounds of first-improvement
    swaps between the ``swap_width`` weakest selected and strongest unselected LEDs.
    Orders: :func:`default_order` with each rule in ``orders``, on the current LED set.
    """
    h = np.asarray(h, float)
    n_leds = h.shape[1]
    n_a, _ = hybrid_dimming(params.led.dimming_eta, n_leds, params.led)
    solves = 0

    def best_for(mask: np.ndarray) -> OracleResult:
        nonlocal solves
        best: OracleResult | None = None
        tried: list[np.ndarray] = []
        for rule in orders:
            o = default_order(h, mask, rule)
            if any(np.array_equal(o, t) for t in tried):
                continue
            tried.append(o)
            r = solve_slot(h, mask, o, params, backend=backend, consistent_order=consistent_order,
                           margin_on_failure=margin_on_failure, robust=robust)
            solves += r.n_solves
            if best is None or r.score() < best.score():
                best = r
        assert best is not None
        return best

    mask = initial_led_set(h, n_a)
    best = best_for(mask)
    if best.status == "dc_over_budget" or n_a == n_leds:
        return _with_position(best, None, solves)
    best_ratio = np.divide(h, h.max(axis=1, keepdims=True), out=np.zeros_like(h),
                           where=h.max(axis=1, keepdims=True) > 0).sum(axis=0)
    for _ in range(swap_rounds):
        improved = False
        sel = np.flatnonzero(best.led_mask)
        uns = np.flatnonzero(~best.led_mask)
        weak = sel[np.argsort(best_ratio[sel], kind="stable")[:swap_width]]
        strong = uns[np.argsort(-best_ratio[uns], kind="stable")[:swap_width]]
        for i in weak:
            for j in strong:
                m = best.led_mask.copy()
                m[i], m[j] = False, True
                r = best_for(m)
                if r.score() < best.score():
                    best, improved = r, True
                    break
            if improved:
                break
        if not improved:
            break
    return _with_position(best, None, solves)


@dataclass(frozen=True)
class HoverResult:
    """Best hover position for a user layout, with the slot solution there."""

    position_m: np.ndarray
    result: OracleResult
    n_positions: int
    n_solves: int

    @property
    def feasible(self) -> bool:
        return self.result.feasible


def _altitudes(params: SystemParams, n: int) -> np.ndarray:
    f = params.flight
    lo = f.box_min_m[2] + f.box_margin_m
    hi = f.box_max_m[2] - f.box_margin_m
    return np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])


def search_hover(user_pos_m: Any, params: SystemParams, *, backend: str = "clarabel",
                 consistent_order: bool = False, grid_xy: int = 4, grid_z: int = 4,
                 refine_iters: int = 12, led_swaps: bool = True,
                 altitudes_m: Any = None) -> HoverResult:
    """Best hover position for users at ``user_pos_m`` [K, 3] (ENU) within the flight box.

    Coarse grid: ``grid_xy`` x ``grid_xy`` points over the users' bounding square widened
    by 5 m, at ``grid_z`` altitudes (or ``altitudes_m``), LED set without swaps; then a
    compass search from the best point (steps of a quarter of the grid cell, halved on
    failure, ``refine_iters`` rounds); the final point gets the full LED swap search.
    """
    users = np.asarray(user_pos_m, float)
    if users.ndim != 2 or users.shape[1] != 3 or not np.all(np.isfinite(users)):
        raise ValueError(f"user_pos_m must be a finite [K, 3] array, got shape {users.shape}")
    f = params.flight
    lo = np.array(f.box_min_m) + f.box_margin_m
    hi = np.array(f.box_max_m) - f.box_margin_m
    dirs = led_directions(params.led.n_leds, params.optics.led_tilt_deg)
    n_pos = 0
    n_solves = 0
    cache: dict[tuple[float, float, float, bool], OracleResult] = {}

    def evaluate(p: np.ndarray, swaps: bool) -> OracleResult:
        nonlocal n_pos, n_solves
        p = np.clip(p, lo, hi)
        key = (round(float(p[0]), 3), round(float(p[1]), 3), round(float(p[2]), 3), swaps)
        if key in cache:
            return cache[key]
        h = los_gain(p, users, dirs, params.optics, validate=False)
        r = solve_position(h, params, backend=backend, consistent_order=consistent_order,
                           swap_rounds=2 if swaps else 0)
        n_pos += 1
        n_solves += r.n_solves
        r = _with_position(r, p, r.n_solves)
        cache[key] = r
        return r

    xy_lo = np.maximum(users[:, :2].min(axis=0) - 5.0, lo[:2])
    xy_hi = np.minimum(users[:, :2].max(axis=0) + 5.0, hi[:2])
    xy_hi = np.maximum(xy_hi, xy_lo)
    zs = np.asarray(altitudes_m, float) if altitudes_m is not None else _altitudes(params, grid_z)
    zs = np.clip(zs, lo[2], hi[2])
    xs = np.linspace(xy_lo[0], xy_hi[0], grid_xy)
    ys = np.linspace(xy_lo[1], xy_hi[1], grid_xy)
    best: OracleResult | None = None
    for z in zs:
        for x in xs:
            for y in ys:
                r = evaluate(np.array([x, y, z]), False)
                if best is None or r.score() < best.score():
                    best = r
    assert best is not None and best.position_m is not None
    step = np.array([
        max((xy_hi[0] - xy_lo[0]) / max(grid_xy - 1, 1), 1.0) / 2,
        max((xy_hi[1] - xy_lo[1]) / max(grid_xy - 1, 1), 1.0) / 2,
        max((zs.max() - zs.min()) / max(len(zs) - 1, 1), 1.0) / 2,
    ])
    moves = np.vstack([np.eye(3), -np.eye(3)])
    for _ in range(refine_iters):
        improved = False
        for mv in moves:
            assert best.position_m is not None
            r = evaluate(best.position_m + mv * step, False)
            if r.score() < best.score():
                best, improved = r, True
        if not improved:
            step = step / 2
            if step.max() < 0.25:
                break
    if led_swaps and best.position_m is not None:
        final = evaluate(best.position_m, True)
        if final.score() <= best.score():
            best = final
    assert best.position_m is not None
    return HoverResult(position_m=best.position_m, result=best, n_positions=n_pos, n_solves=n_solves)


# --------------------------------------------------------------------------- allocator


class OracleAllocator:
    """Optimisation reference with the allocator interface (``decide(Observation)``).

    Each slot: the SOCP with LED search at the current position on the estimated CSI,
    robust to the CSI error bound by default (so C1 holds on the true channel);
    when user positions are reported, the best hover position is searched (re-used while
    the users move less than ``replan_m``) and the velocity wish points there, unless the
    mission must head home to be back in time.
    """

    name = "oracle"

    def __init__(self, params: SystemParams, *, backend: str = "clarabel",
                 consistent_order: bool = False, replan_m: float = 2.0, robust: bool = True,
                 hover_kwargs: dict[str, Any] | None = None,
                 position_kwargs: dict[str, Any] | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if robust and backend != "clarabel":
            raise ValueError(f"robust=True needs backend 'clarabel', got {backend!r}")
        self.params = params
        self.backend = backend
        self.robust = robust
        self.consistent_order = consistent_order
        self.replan_m = float(replan_m)
        self.hover_kwargs = dict(hover_kwargs or {})
        # e.g. {"swap_rounds": 0} for large K, where each SOCP takes tens of ms
        self.position_kwargs = dict(position_kwargs or {})
        self._target: np.ndarray | None = None
        self._planned_users: np.ndarray | None = None
        self.last_result: OracleResult | None = None

    def reset(self, seed: int | None = None) -> None:
        """Forget the hover target (a new task)."""
        self._target = None
        self._planned_users = None

    def _hover_target(self, users: np.ndarray) -> np.ndarray:
        if (self._target is None or self._planned_users is None
                or self._planned_users.shape != users.shape
                or np.max(np.linalg.norm(users - self._planned_users, axis=1)) > self.replan_m):
            hov = search_hover(users, self.params, backend=self.backend,
                               consistent_order=self.consistent_order, **self.hover_kwargs)
            self._target = hov.position_m
            self._planned_users = users.copy()
        return self._target

    def decide(self, observation: Observation) -> Allocation:
        p = self.params
        f = p.flight
        h_hat = np.asarray(observation.csi_hat, float)
        res = solve_position(h_hat, p, backend=self.backend, consistent_order=self.consistent_order,
                             robust=self.robust, **self.position_kwargs)
        if self.robust and not res.feasible:  # no robust solution: the nominal one does better
            nominal = solve_position(h_hat, p, backend=self.backend,
                                     consistent_order=self.consistent_order, **self.position_kwargs)
            if nominal.score() < res.score():
                res = nominal
        self.last_result = res
        pos = np.asarray(observation.uav_pos_m, float)
        home = np.asarray(f.home_m, float)
        v_max = f.v_max_m_s
        reach = v_max * f.slot_s
        target = pos
        if observation.user_pos_m is not None:
            target = self._hover_target(np.asarray(observation.user_pos_m, float))
        # go home when the target would not leave time to return (one slot of slack)
        slots_needed = (np.linalg.norm(target - pos) + np.linalg.norm(target - home)) / reach
        if observation.slots_left <= 1 or slots_needed > observation.slots_left - 1:
            target = home
        delta = target - pos
        dist = float(np.linalg.norm(delta))
        vel = delta / f.slot_s
        if dist > reach:
            vel = delta / dist * v_max
        return Allocation(precoder_a=res.precoder_a, led_mask=res.led_mask, i_dc_a=res.i_dc_a,
                          velocity_wish_m_s=vel, sic_order=res.order, source=self.name)
