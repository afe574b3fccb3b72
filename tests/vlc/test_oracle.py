"""The one-slot reference solver (vlc.alloc.oracle) against independent checks."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from vlc.alloc.oracle import (
    OracleAllocator,
    default_order,
    initial_led_set,
    noise_margin_db,
    search_hover,
    solve_position,
    solve_slot,
)
from vlc.alloc.types import Observation
from vlc.channel import estimate, led_directions, los_gain
from vlc.dimming import hybrid_dimming
from vlc.params import physical
from vlc.system import evaluate_slot

C = 0.53  # R_pd eta_eo of the physical profile
SIGMA = math.sqrt(physical().comm.noise_var_a2)  # sigma^2 = N0 B of the profile


def _siso(**comm):
    return physical().with_(led={"n_leds": 1}, comm={"n_users": 2, "r_min_bit_s_hz": 1.0,
                                                     "p_max_w": 1e3, **comm})


def test_siso_two_users_closed_form():
    # N = 1 (N_a = 1, I_DC = 0.25 A, swing 0.25 A), gamma = 2^1 - 1 = 1, order [0, 1].
    # In units of the swing, g_p = R eta swing h_p / sigma; the last user needs
    # g_1 u_1 = sqrt(gamma) and the first g_0 u_0 = sqrt(gamma) sqrt(g_0^2 u_1^2 + 1):
    # the minimum of u_0 + u_1 puts both SINRs exactly at gamma.
    p = _siso()
    h = np.array([[2e-6], [4e-6]])
    swing = 0.25
    g0, g1 = (C * swing / SIGMA * h[:, 0])
    u1 = 1.0 / g1
    u0 = math.sqrt(g0**2 * u1**2 + 1.0) / g0
    r = solve_slot(h, np.array([True]), np.array([0, 1]), p)
    assert r.status == "optimal" and r.feasible
    np.testing.assert_allclose(r.precoder_a[0], [swing * u0, swing * u1], rtol=1e-5)
    # P_led = V_led (zeta sum|w| + phi N_a I_DC) = 3.5 (1.2 * 0.25 (u0 + u1) + 0.25)
    assert r.p_led_w == pytest.approx(3.5 * (1.2 * swing * (u0 + u1) + 0.25), rel=1e-5)
    np.testing.assert_allclose(r.rates_bit_s_hz, [1.0, 1.0], rtol=1e-5)


def test_siso_model_order_rule_needs_distinct_channels():
    # With the model's rule (ascending effective gain) the first user needs
    # Z00 >= sqrt(Z01^2 + 1) with Z01 = (g0/g1) Z11, and Z00 <= Z11: impossible for equal
    # channels (g0 = g1), so the margin problem's optimum is s* = 0.
    p = _siso()
    h = np.array([[3e-6], [3e-6]])
    free = solve_slot(h, np.array([True]), np.array([0, 1]), p)
    rule = solve_slot(h, np.array([True]), np.array([0, 1]), p, consistent_order=True)
    assert free.feasible
    assert not rule.feasible and rule.status == "infeasible"
    assert rule.snr_margin_db < -60  # s* = 0 up to solver tolerance
    # a channel twice as strong for the last user makes the rule satisfiable
    ok = solve_slot(np.array([[2e-6], [4e-6]]), np.array([True]), np.array([0, 1]), p,
                    consistent_order=True)
    assert ok.feasible
    m = evaluate_slot(np.array([[2e-6], [4e-6]]), np.array([[2e-6], [4e-6]]), ok.precoder_a,
                      ok.led_mask, ok.i_dc_a, p)  # order re-derived by the model's own rule
    assert m.feasible


def _mimo_case(k=3, n=3, z=10.0, seed=4):
    p = physical().with_(led={"n_leds": n, "dimming_eta": 1.0},
                         comm={"n_users": k, "r_min_bit_s_hz": 1.0, "p_max_w": 1e3})
    rng = np.random.default_rng(seed)
    users = np.c_[rng.uniform(-6, 6, (k, 2)), np.zeros(k)]
    h = los_gain(np.array([0.0, 0.0, z]), users, led_directions(n, 40.0), p.optics)
    return p, h


def test_socp_optimum_against_multistart_nlp():
    # Independent check: minimise sum|W| s.t. the SINR constraints written directly
    # (non-convex in W, no sign fixing) with SLSQP from many random starts. No local
    # solution may beat the SOCP (global) optimum, and the best should reach it.
    p, h = _mimo_case(z=7.0)
    k, n = h.shape
    mask = np.ones(n, bool)
    order = default_order(h, mask)
    res = solve_slot(h, mask, order, p)
    assert res.feasible
    _, i_dc = hybrid_dimming(1.0, n, p.led)
    swing = min(i_dc, 1.0 - i_dc)
    gamma = 1.0

    def unpack(x):
        return x[: n * k].reshape(n, k) * swing, x[n * k:].reshape(n, k)

    def sinr_cons(x):
        w, _ = unpack(x)
        out = []
        for pos, user in enumerate(order):
            sig = C**2 * (h[user] @ w[:, user]) ** 2
            interf = sum(C**2 * (h[user] @ w[:, o]) ** 2 for o in order[pos + 1:])
            out.append(sig / (interf + SIGMA**2) - gamma)
        return np.array(out)

    cons = [{"type": "ineq", "fun": sinr_cons},
            {"type": "ineq", "fun": lambda x: x[n * k:] - x[: n * k]},
            {"type": "ineq", "fun": lambda x: x[n * k:] + x[: n * k]},
            {"type": "ineq", "fun": lambda x: 1.0 - x[n * k:].reshape(n, k).sum(1)}]
    rng = np.random.default_rng(0)
    best = math.inf
    for _ in range(25):
        u0 = rng.uniform(-0.3, 0.3, n * k)
        x0 = np.r_[u0, np.abs(u0) + 0.01]
        sol = minimize(lambda x: x[n * k:].sum(), x0, constraints=cons, method="SLSQP",
                       options={"maxiter": 500, "ftol": 1e-12})
        if sol.success and sinr_cons(sol.x).min() > -1e-6 * gamma:
            best = min(best, sol.fun)
    socp = np.abs(res.precoder_a).sum() / swing
    assert math.isfinite(best), "no SLSQP start converged"
    assert socp <= best * (1 + 1e-5)
    assert best <= socp * (1 + 1e-3)


def test_backends_agree():
    p, h = _mimo_case(k=3, n=10, z=10.0, seed=1)
    p = p.with_(led={"dimming_eta": 0.5})
    mask = initial_led_set(h, 5)
    ref = solve_slot(h, mask, None, p, backend="clarabel")
    assert ref.feasible
    for be in ("cvxpy", "casadi"):
        r = solve_slot(h, mask, None, p, backend=be)
        assert r.feasible, be
        assert r.p_led_w == pytest.approx(ref.p_led_w, rel=1e-4), be


def test_noise_margin_is_the_feasibility_threshold():
    p, h = _mimo_case(k=3, n=10, z=12.0, seed=2)
    p = p.with_(led={"dimming_eta": 0.5})
    mask = initial_led_set(h, 5)
    order = default_order(h, mask)
    m_db = noise_margin_db(h, mask, order, p)
    assert math.isfinite(m_db)
    sigma2 = p.comm.noise_var_a2
    below = p.with_(comm={"noise_var_a2": sigma2 * 10 ** ((m_db - 0.05) / 10)})
    above = p.with_(comm={"noise_var_a2": sigma2 * 10 ** ((m_db + 0.05) / 10)})
    assert solve_slot(h, mask, order, below).feasible
    r = solve_slot(h, mask, order, above)
    assert not r.feasible and r.status == "infeasible"
    assert r.snr_margin_db == pytest.approx(-0.05, abs=1e-3)
    # the best-effort precoder misses R_min by a little only, and keeps C2/C3
    m = evaluate_slot(h, h, r.precoder_a, r.led_mask, r.i_dc_a, above, order=r.order)
    assert 0 < m.violation[0] < 0.01
    np.testing.assert_array_equal(m.violation[1:], 0.0)
    assert r.violation_c1 == pytest.approx(float(m.violation[0]), rel=1e-9)


def test_dc_over_budget_and_zero_rate():
    p, h = _mimo_case(k=3, n=10)
    mask = initial_led_set(h, 10)
    r = solve_slot(h, mask, None, p.with_(comm={"p_max_w": 5.0}))
    # DC power alone: 3.5 V * 10 LEDs * 0.5 A = 17.5 W > 5 W
    assert r.status == "dc_over_budget" and not r.feasible
    r0 = solve_slot(h, mask, None, p.with_(comm={"r_min_bit_s_hz": 0.0}))
    assert r0.feasible and np.all(r0.precoder_a == 0)


def test_solve_position_improves_or_keeps_initial_set():
    p = physical().with_(comm={"n_users": 4})
    rng = np.random.default_rng(3)
    users = np.c_[rng.uniform(-8, 8, (4, 2)), np.zeros(4)]
    h = los_gain(np.array([0.0, 0.0, 10.0]), users, led_directions(10, 30.0), p.optics)
    first = solve_slot(h, initial_led_set(h, 5), None, p)
    best = solve_position(h, p)
    assert best.score() <= first.score()
    assert best.led_mask.sum() == 5 and best.n_solves >= 1


def test_search_hover_and_evaluate_there():
    p = physical()
    users = np.array([[10.0, 5.0, 0.0], [14.0, 2.0, 0.0], [8.0, 9.0, 0.0], [12.0, 8.0, 0.0]])
    hv = search_hover(users, p)
    f = p.flight
    lo = np.array(f.box_min_m) + f.box_margin_m
    hi = np.array(f.box_max_m) - f.box_margin_m
    assert np.all(hv.position_m >= lo - 1e-9) and np.all(hv.position_m <= hi + 1e-9)
    assert hv.feasible
    h = los_gain(hv.position_m, users, led_directions(10, p.optics.led_tilt_deg), p.optics)
    r = hv.result
    m = evaluate_slot(h, h, r.precoder_a, r.led_mask, r.i_dc_a, p, order=r.order, pos_m=hv.position_m)
    assert m.feasible
    assert float(m.p_tx_w) == pytest.approx(r.p_tx_w, rel=1e-9)


def test_oracle_allocator_decide():
    p = physical()
    rng = np.random.default_rng(5)
    users = np.array([[10.0, 5.0, 0.0], [14.0, 2.0, 0.0], [8.0, 9.0, 0.0], [12.0, 8.0, 0.0]])
    pos = np.array([11.0, 6.0, 10.0])
    h = los_gain(pos, users, led_directions(10, p.optics.led_tilt_deg), p.optics)
    h_hat = estimate(h, rng, p.optics)
    alloc = OracleAllocator(p)
    obs = Observation(csi_hat=h_hat, uav_pos_m=pos, uav_vel_m_s=np.zeros(3), slots_left=30,
                      user_pos_m=users)
    a = alloc.decide(obs)
    n_a, i_dc = hybrid_dimming(p.led.dimming_eta, 10, p.led)
    assert a.precoder_a.shape == (10, 4) and a.led_mask.shape == (10,)
    assert a.n_active == n_a and a.i_dc_a == pytest.approx(i_dc)
    assert np.linalg.norm(a.velocity_wish_m_s) <= p.flight.v_max_m_s + 1e-9
    assert sorted(a.sic_order.tolist()) == [0, 1, 2, 3] and a.source == "oracle"
    m = evaluate_slot(h_hat, h_hat, a.precoder_a, a.led_mask, a.i_dc_a, p, order=a.sic_order)
    assert m.feasible  # feasible on the CSI it decided on
    # with one slot left the wish points home
    last = alloc.decide(Observation(csi_hat=h_hat, uav_pos_m=pos, uav_vel_m_s=np.zeros(3),
                                    slots_left=1, user_pos_m=users))
    to_home = np.asarray(p.flight.home_m) - pos
    assert np.dot(last.velocity_wish_m_s, to_home) > 0.99 * np.linalg.norm(last.velocity_wish_m_s) * np.linalg.norm(to_home)


def test_bad_arguments():
    p, h = _mimo_case(k=3, n=3)
    mask = np.ones(3, bool)
    with pytest.raises(ValueError, match="shape"):
        solve_slot(h[0], mask, None, p)
    with pytest.raises(ValueError, match="permutation"):
        solve_slot(h, mask, np.array([0, 0, 1]), p)
    with pytest.raises(ValueError, match="led_mask"):
        solve_slot(h, np.ones(4, bool), None, p)
    with pytest.raises(ValueError, match="backend"):
        solve_slot(h, mask, None, p, backend="mosek")
    with pytest.raises(ValueError, match="user_pos_m"):
        search_hover(np.array([[np.nan, 0.0, 0.0]]), p)


def test_robust_solution_holds_on_every_true_channel():
    # Decisions made on h_hat = h + e with |e| <= delta |h| (E4): the robust SOCP must meet
    # R_min on the true h for every draw; the nominal one sits exactly at R_min on h_hat
    # and misses it on h for most draws.
    p = physical()
    users = np.array([[10.0, 5.0, 0.0], [14.0, 2.0, 0.0], [8.0, 9.0, 0.0], [12.0, 8.0, 0.0]])
    h = los_gain(np.array([11.0, 6.0, 10.0]), users, led_directions(10, 30.0), p.optics)
    rng = np.random.default_rng(9)
    nominal_misses = 0
    for _ in range(30):
        h_hat = estimate(h, rng, p.optics)
        rob = solve_position(h_hat, p, robust=True)
        assert rob.feasible
        m = evaluate_slot(h, h_hat, rob.precoder_a, rob.led_mask, rob.i_dc_a, p, order=rob.order)
        assert m.violation[0] == 0.0 and m.feasible
        nom = solve_position(h_hat, p)
        mn = evaluate_slot(h, h_hat, nom.precoder_a, nom.led_mask, nom.i_dc_a, p, order=nom.order)
        nominal_misses += int(mn.violation[0] > 1e-6)
        assert rob.p_tx_w >= nom.p_tx_w - 1e-9  # robustness costs power
    assert nominal_misses >= 15
    with pytest.raises(ValueError, match="robust"):
        solve_slot(h, initial_led_set(h, 5), None, p, backend="cvxpy", robust=True)


def test_hover_search_tries_greedys_point_and_scores_the_robust_problem():
    """Paper profile, N = 20, the first held-out task of the reproduction (seed 2026), a
    small search (2 x 2 grid, one altitude, no refinement): scored by the nominal SOCP over
    the grid alone, the search ends at a high corner where only the nominal problem is
    feasible (the robust one, which the oracle then solves every slot, is not: the ceiling
    fell below greedy in missions, 0.26 against 0.94 of the slots); with greedy's hover point
    among the candidates and the robust score, every chosen point is robustly feasible."""
    from vlc.experiments.evaluate import held_out_tasks, params_for

    p = params_for("paper", n_leds=20)
    dirs = led_directions(20, p.optics.led_tilt_deg)
    kw = {"grid_xy": 2, "grid_z": 1, "refine_iters": 0, "led_swaps": False}
    for task in held_out_tasks(p, 1, 2026):  # the old search failed on 5 of the first 6
        users = task.user_pos0_m

        def robust_ok(pos, users=users):
            return solve_position(los_gain(pos, users, dirs, p.optics), p, robust=True, swap_rounds=0).feasible

        new = search_hover(users, p, robust=True, **kw)  # what OracleAllocator searches (robust=True)
        assert new.n_positions == 5 and robust_ok(new.position_m)  # the grid's 4 points and greedy's
        assert not robust_ok(search_hover(users, p, greedy_point=False, **kw).position_m)  # the old search
