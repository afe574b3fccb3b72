"""The reachability rule: hand values of D(n), exactness for one slot, the promised flight."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import PlannerConfig
from planner.reach import (
    continuation,
    max_distance_m,
    return_flight,
    rule_holds,
    step_ok,
    surely_reachable,
    surely_unreachable,
)
from tests.planner.helpers import check_flight_home
from vlc.params import profile

CFG = PlannerConfig.from_params(profile("physical"))
FREE = PlannerConfig.from_params(profile("physical"), stop_at_home=False)


def test_max_distance_by_hand():
    # node speeds min(6j, 10, 6(n-j)); D = sum of inner node speeds (tau = 1)
    assert [max_distance_m(n, CFG, True) for n in range(7)] == [0, 0, 6, 12, 22, 32, 42]
    assert max_distance_m(60, CFG, True) == 10 * 60 - 18
    # free end: speeds min(6j, 10), plus half the last: 3, 3 + 8, ...
    assert [max_distance_m(n, FREE, False) for n in range(5)] == [0, 3, 11, 21, 31]
    assert CFG.brake_slots == 2


def test_rule_is_exact_for_one_slot():
    home = np.asarray(CFG.home_m)
    # r = 1, stopping: reachable iff q + v/2 = home and |v| <= 6
    v = np.array([4.0, 0.0, 0.0])
    assert rule_holds(home - 0.5 * v, v, home, 1, CFG)
    assert not rule_holds(home - 0.5 * v + [0.01, 0, 0], v, home, 1, CFG)
    v = np.array([6.5, 0.0, 0.0])
    assert not rule_holds(home - 0.5 * v, v, home, 1, CFG)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(1, 40), st.lists(st.floats(-1, 1), min_size=9, max_size=9), st.booleans())
def test_rule_promises_a_flyable_return(r, u, stop):
    cfg = CFG if stop else FREE
    lo, hi = np.asarray(cfg.lo_m), np.asarray(cfg.hi_m)
    q = lo + (np.asarray(u[:3]) + 1) / 2 * (hi - lo)
    v = np.asarray(u[3:6]) * cfg.v_max_m_s / np.sqrt(3)
    home = lo + (np.asarray(u[6:]) + 1) / 2 * (hi - lo)
    if not rule_holds(q, v, home, r, cfg):
        return
    qc, vc = continuation(q, v, home, r, cfg)
    check_flight_home(qc, vc, home, cfg)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.integers(1, 40), st.lists(st.floats(-1, 1), min_size=9, max_size=9), st.booleans(),
       st.floats(0.0, 1.0))
def test_surely_reachable_is_proven_by_the_return_flight(slots, u, stop, speed):
    # the sufficient test's construction (the planner's cold start) is flyable and ends at home
    cfg = CFG if stop else FREE
    lo, hi = np.asarray(cfg.lo_m), np.asarray(cfg.hi_m)
    q0 = lo + (np.asarray(u[:3]) + 1) / 2 * (hi - lo)
    d = np.asarray(u[3:6])
    v0 = d / np.linalg.norm(d) * speed * cfg.v_max_m_s if np.linalg.norm(d) > 1e-3 else np.zeros(3)
    home = lo + (np.asarray(u[6:]) + 1) / 2 * (hi - lo)
    if not surely_reachable(q0, v0, home, slots, cfg):
        return
    qc, vc = return_flight(q0, v0, home, slots, cfg)
    np.testing.assert_array_equal(qc[0], q0)
    np.testing.assert_array_equal(vc[0], v0)
    check_flight_home(qc, vc, home, cfg)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(1, 40), st.lists(st.floats(-1, 1), min_size=9, max_size=9))
def test_sure_and_unreachable_never_both(r, u):
    lo, hi = np.asarray(CFG.lo_m), np.asarray(CFG.hi_m)
    q = lo + (np.asarray(u[:3]) + 1) / 2 * (hi - lo)
    v = np.asarray(u[3:6]) * CFG.v_max_m_s / np.sqrt(3)
    home = lo + (np.asarray(u[6:]) + 1) / 2 * (hi - lo)
    assert not (surely_reachable(q, v, home, r, CFG) and surely_unreachable(q, v, home, r, CFG))


def test_reachable_from_rest_exactly_at_d():
    home = np.asarray(CFG.home_m)
    q = home - [42.0, 0.0, 0.0]
    assert surely_reachable(q, np.zeros(3), home, 6, CFG)
    assert not surely_unreachable(q, np.zeros(3), home, 6, CFG)
    assert surely_unreachable(q - [0.01, 0, 0], np.zeros(3), home, 6, CFG)


@pytest.mark.parametrize("r", [1, 2, 3, 10])
def test_continuation_from_rest_at_home_stays(r):
    home = np.asarray(CFG.home_m)
    qc, _ = continuation(home, np.zeros(3), home, r, CFG)
    np.testing.assert_array_equal(qc, np.repeat(home[None], r + 1, 0))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(2, 40), st.lists(st.floats(-1, 1), min_size=9, max_size=9))
def test_one_step_check_promises_a_flyable_mission(slots, u):
    # an action that passes step_ok is followed by a flight home within every constraint
    lo, hi = np.asarray(CFG.lo_m), np.asarray(CFG.hi_m)
    q0 = lo + (np.asarray(u[:3]) + 1) / 2 * (hi - lo)
    v0 = np.asarray(u[3:6]) * 4.0
    w = v0 + np.asarray(u[6:]) * 2.0
    home = np.asarray(CFG.home_m)
    if not step_ok(q0, v0, w, home, slots, CFG):
        return
    q1, v1 = q0 + w, 2 * w - v0
    qc, vc = continuation(q1, v1, home, slots - 1, CFG)
    check_flight_home(np.vstack([q0, qc]), np.vstack([v0, vc]), home, CFG)


def test_one_step_check_by_hand():
    home = np.asarray(CFG.home_m)
    q0, v0 = home.copy(), np.zeros(3)
    assert step_ok(q0, v0, np.array([3.0, 0, 0]), home, 10, CFG)  # |w - v0| = a tau / 2
    assert not step_ok(q0, v0, np.array([3.01, 0, 0]), home, 10, CFG)  # needs > a_max
    assert step_ok(q0, v0, np.zeros(3), home, 1, CFG)  # last slot: stay at home
    assert not step_ok(q0, v0, np.array([1.0, 0, 0]), home, 1, CFG)
