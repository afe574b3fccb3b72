"""Solvers and warm starts: fatrop agrees with IPOPT; a flown mission ends at home."""

from __future__ import annotations

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from tests.planner.helpers import check_trajectory
from vlc.params import profile

PHYS = profile("physical")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fatrop_finds_the_ipopt_solution(seed):
    rng = np.random.default_rng(seed)
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=30)
    q0 = rng.uniform([-30, -30, 10], [30, 30, 30])
    v0 = rng.uniform(-3, 3, 3)
    wish = rng.uniform(-8, 8, (5, 3))
    a = Planner(cfg).plan(q0, v0, None, 30, wish_vel_m_s=wish)
    b = Planner(PlannerConfig.from_params(PHYS, horizon_slots=30, solver="fatrop")).plan(
        q0, v0, None, 30, wish_vel_m_s=wish)
    check_trajectory(b, cfg, q0, v0)
    assert b.solver == "fatrop"
    # same optimum: the objective is flat along some tail directions, so compare loosely
    np.testing.assert_allclose(b.pos_m, a.pos_m, atol=1e-2)
    np.testing.assert_allclose(b.vel_m_s[1], a.vel_m_s[1], atol=1e-3)


def test_node_and_stage_layouts_agree():
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=25)
    q0, v0 = np.array([-20.0, 30.0, 12.0]), np.array([-4.0, 1.0, 2.0])
    wish = [[5.0, -5.0, 0.0], [0.0, -8.0, 1.0]]
    a = Planner(cfg).plan(q0, v0, None, 25, wish_vel_m_s=wish, wish_pos_m=[10, 10, 20])
    b = Planner(PlannerConfig.from_params(PHYS, horizon_slots=25, ipopt_compact=False)).plan(
        q0, v0, None, 25, wish_vel_m_s=wish, wish_pos_m=[10, 10, 20])
    np.testing.assert_allclose(a.pos_m, b.pos_m, atol=1e-4)
    np.testing.assert_allclose(a.vel_m_s[1], b.vel_m_s[1], atol=1e-5)


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_flown_mission_ends_at_home(solver):
    L = 20
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=L, solver=solver)
    pl = Planner(cfg)
    rng = np.random.default_rng(7)
    q, v = np.asarray(cfg.home_m, float), np.zeros(3)
    for k in range(L):
        wish = rng.uniform(-10, 10, 3)
        tr = pl.plan(q, v, None, L - k, wish_vel_m_s=wish)
        check_trajectory(tr, cfg, q, v)
        assert tr.reaches_home and not tr.fastest_return
        q, v = tr.pos_m[1].copy(), tr.vel_m_s[1].copy()
    np.testing.assert_array_equal(q, cfg.home_m)  # the last slot lands exactly at home
    np.testing.assert_array_equal(v, 0.0)


def test_receding_mission_ends_at_home():
    # horizon 10 for a 30-slot mission: receding for 20 slots, then whole-remaining solves
    L, H = 30, 10
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=H)
    pl = Planner(cfg)
    q, v = np.asarray(cfg.home_m, float), np.zeros(3)
    for k in range(L):
        tr = pl.plan(q, v, None, L - k, wish_vel_m_s=[10.0, 2.0, 0.0])  # keep flying away
        check_trajectory(tr, cfg, q, v)
        assert not tr.fastest_return, (k, tr.status)
        q, v = tr.pos_m[1].copy(), tr.vel_m_s[1].copy()
    np.testing.assert_array_equal(q, cfg.home_m)


def test_warm_start_needs_fewer_iterations():
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=40)
    pl, cold_pl = Planner(cfg), Planner(cfg)
    q, v = np.array([20.0, 10.0, 20.0]), np.array([2.0, -1.0, 0.0])
    warm, cold = [], []
    for k in range(6):
        wish = [3.0, 1.0 + 0.2 * k, 0.0]
        t = pl.plan(q, v, None, 40 - k, wish_vel_m_s=wish)  # warm from the previous slot
        c = cold_pl.plan(q, v, None, 40 - k, wish_vel_m_s=wish, warm_start=False)
        if k:
            warm.append(t.iterations)
            cold.append(c.iterations)
            np.testing.assert_allclose(t.pos_m, c.pos_m, atol=1e-3)  # same solution (flat tail)
            np.testing.assert_allclose(t.vel_m_s[1], c.vel_m_s[1], atol=1e-5)
        q, v = t.pos_m[1].copy(), t.vel_m_s[1].copy()
    assert np.median(warm) < np.median(cold), (warm, cold)


def _random_missions_end_at_home(horizon, missions):
    # missions of 60 slots with random jumpy wishes, whole-mission and receding solves
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=horizon)
    pl = Planner(cfg)
    rng = np.random.default_rng(11)
    L = PHYS.flight.n_slots
    for _ in range(missions):
        pl.reset()
        q, v = np.asarray(cfg.home_m, float), np.zeros(3)
        for k in range(L):
            kind = rng.integers(3)
            wv = rng.uniform(-12, 12, 3) if kind != 1 else None
            wq = rng.uniform(-80, 80, 3) if kind != 0 else None
            tr = pl.plan(q, v, None, L - k, wish_vel_m_s=wv, wish_pos_m=wq)
            check_trajectory(tr, cfg, q, v)
            assert not tr.fastest_return, (k, tr.status)
            q, v = tr.pos_m[1].copy(), tr.vel_m_s[1].copy()
        np.testing.assert_array_equal(q, cfg.home_m)


@pytest.mark.slow
@pytest.mark.parametrize("horizon", [None, 15])
def test_many_random_missions_end_at_home(horizon):
    # the default run: the first 6 missions of the stream (the whole-mission solves are ~0.15 s
    # each, 360 per mission set); the explore tier below flies 20 of the same stream
    _random_missions_end_at_home(horizon, 6)


@pytest.mark.explore
@pytest.mark.parametrize("horizon", [None, 15])
def test_many_random_missions_end_at_home_explore(horizon):
    # opt-in tier (python -m pytest -m explore tests/planner): 20 missions, the default run's 6 and 14 more
    _random_missions_end_at_home(horizon, 20)
