"""Property-based: every constraint holds to 1e-6 on random instances (docs/planner.md)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, example, given, note, settings
from hypothesis import strategies as st

from planner import Planner, PlannerConfig
from planner.nlp_data import NORMAL, initial_guess, nlp_bounds
from planner.reach import continuation, rule_holds, surely_reachable
from tests.planner.helpers import box, check_flight_home, check_trajectory
from vlc.params import profile

H = 25
CFG = PlannerConfig.from_params(profile("physical"), horizon_slots=H)
CFG_FREE = PlannerConfig.from_params(profile("physical"), horizon_slots=H, stop_at_home=False)
PLANNERS = {True: Planner(CFG), False: Planner(CFG_FREE)}

unit = st.floats(0.0, 1.0, allow_nan=False)


KINDS = ["vel", "pos", "both", "none", "vel_rows"]


@st.composite
def problems(draw, kind=None, min_slots=1):
    """One planner call: (q0, v0, home, slots, wish_vel, wish_pos)."""
    cfg = CFG
    lo, hi = box(cfg)
    q0 = np.array([lo[i] + draw(unit) * (hi[i] - lo[i]) for i in range(3)])
    home = np.array([lo[i] + draw(unit) * (hi[i] - lo[i]) for i in range(3)])
    if draw(st.booleans()):
        home = np.asarray(cfg.home_m, float)
    d = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    speed = draw(unit) * cfg.v_max_m_s
    v0 = d / np.linalg.norm(d) * speed if np.linalg.norm(d) > 1e-3 else np.zeros(3)
    # the vehicle must be able to stay inside the box: braking in m0 slots stops inside
    m0 = math.ceil(speed / (cfg.a_max_m_s2 * cfg.slot_s)) if speed > 0 else 0
    stop = q0 + 0.5 * m0 * cfg.slot_s * v0
    assume(np.all(stop >= lo) and np.all(stop <= hi))
    slots = draw(st.integers(min_slots, 40))
    kind = kind or draw(st.sampled_from(KINDS))
    wv = wq = None
    if kind in ("vel", "both"):
        wv = np.array([draw(st.floats(-20, 20)) for _ in range(3)])  # up to 2 V_max: clamped
    if kind == "vel_rows":
        wv = np.array([[draw(st.floats(-12, 12)) for _ in range(3)] for _ in range(draw(st.integers(1, 5)))])
    if kind in ("pos", "both"):
        wq = np.array([draw(st.floats(-150, 150)) for _ in range(3)])  # often outside the box
    return q0, v0, home, slots, wv, wq


@st.composite
def instances(draw):
    """A planner call, and half of the time a previous, unrelated call with the same kind of
    wish and at least as many slots left, solved first: its solution, shifted, is then the
    warm start. Every example is self-contained (the planner is reset first): it replays
    exactly."""
    kind = draw(st.sampled_from(KINDS))
    call = draw(problems(kind))
    return (*call, draw(st.none() | problems(kind, call[3])))


def _exact(inst) -> str:
    """The instance with every float exact (numpy's repr rounds to 8 digits)."""
    def one(x):
        if isinstance(x, np.ndarray):
            return f"np.array({x.tolist()!r})"
        if isinstance(x, tuple):
            return "(" + ", ".join(one(y) for y in x) + ")"
        return repr(x)
    return one(inst)


def _check(inst, stop: bool = True):
    note(f"exact: inst={_exact(inst)}, stop={stop}")
    *call, prev = inst
    pl = PLANNERS[stop]
    pl.reset()
    if prev is not None:
        _check_one(pl, *prev, stop)
    return _check_one(pl, *call, stop)


def _check_one(pl, q0, v0, home, slots, wv, wq, stop):
    cfg = CFG if stop else CFG_FREE
    traj = pl.plan(q0, v0, home, slots, wish_vel_m_s=wv, wish_pos_m=wq)
    check_trajectory(traj, cfg, q0, v0)
    M = min(slots, H)
    assert traj.n_slots == M
    event("fastest return" if traj.fastest_return else "receding" if slots > H else "to home")
    if traj.fastest_return:
        assert not traj.reaches_home
        return traj
    if slots <= H:
        # exact return home: the terminal node is home bit for bit
        assert traj.reaches_home
        assert np.array_equal(traj.pos_m[-1], home)
        if stop:
            assert np.array_equal(traj.vel_m_s[-1], np.zeros(3))
    else:
        # receding: the rule holds and the flight it promises really reaches home in time
        r = slots - H
        assert rule_holds(traj.pos_m[-1], traj.vel_m_s[-1], home, r, cfg, tol=1e-6)
        qc, vc = continuation(traj.pos_m[-1], traj.vel_m_s[-1], home, r, cfg)
        check_flight_home(qc, vc, home, cfg, tol=2e-6)
    return traj


_settings = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
                 derandomize=True)


# Example counts: about half of the examples solve a previous call first (about 1.5 plans
# per example), so 200 / 70 / 400 examples plan about as often as the former 300 / 100 / 600
# single calls did, and the default run costs about the same.

# Instances on which the planner once failed, replayed by every run. Both are feasible
# (surely_reachable holds, and the optimum was found by other means: 1485.12 for FOUND_FREE)
# with a far position goal in a corner; the former cold start (the straight line at constant
# speed, which broke C4 and C6 in slot 0) sent IPOPT's adaptive barrier update on an
# excursion until max_iter = 200: PlannerError("Maximum_Iterations_Exceeded").
FOUND_FREE = (  # stop_at_home=False; found by test_every_constraint_holds_many
    np.array([-59.0, 0.0, 22.5]), np.array([4.104482724762813, -4.104482724762813, -3.1842194534812873]),
    np.array([-59.0, 19.123495317404988, 16.137248686322117]), 17, None,
    np.array([59.0, -41.63492967165041, 39.0]), None)
FOUND_STOP = (  # stop_at_home=True; found by a sweep of starts and homes on the box's faces
    np.array([21.40648325541862, 35.22944749255255, 39.0]),
    np.array([0.1373170653698495, 0.7661084239012361, -0.788751539002187]),
    np.array([59.0, 59.0, 6.0]), 19, None, np.array([-59.0, -59.0, 39.0]), None)


@settings(max_examples=200, **_settings)
@example(FOUND_STOP)
@given(instances())
def test_every_constraint_holds(inst):
    _check(inst, stop=True)


@settings(max_examples=70, **_settings)
@example(FOUND_FREE)
@given(instances())
def test_every_constraint_holds_without_stop(inst):
    _check(inst, stop=False)


@pytest.mark.slow
@settings(max_examples=400, **_settings)
@example(FOUND_FREE, False)
@example(FOUND_STOP, True)
@given(instances(), st.booleans())
def test_every_constraint_holds_many(inst, stop):
    # derandomized like every test of the default run: the same 400 examples each run, so a
    # failure in CI is a change of the planner, not a new draw. New draws: the explore tier.
    _check(inst, stop=stop)


# the explore tier's size: PLANNER_EXPLORE_EXAMPLES=20000 python -m pytest -m explore tests/planner
EXPLORE_EXAMPLES = int(os.environ.get("PLANNER_EXPLORE_EXAMPLES", "5000"))


@pytest.mark.explore
@pytest.mark.slow
@pytest.mark.timeout(max(1800, EXPLORE_EXAMPLES))  # beyond the suite's 300 s per test
@settings(max_examples=EXPLORE_EXAMPLES, **{**_settings, "derandomize": False})
@given(instances(), st.booleans())
def test_every_constraint_holds_explore(inst, stop):
    # opt-in tier (python -m pytest -m explore tests/planner): new random examples every run;
    # a failure is a planner bug, and its exact instance (printed) becomes an @example above
    _check(inst, stop=stop)


@settings(max_examples=200, **_settings)
@given(problems(), st.booleans())
def test_cold_start_is_feasible_when_surely_reachable(call, stop):
    # A whole-mission solve of a problem the sufficient test accepts starts IPOPT at a point
    # that satisfies every row and bound of the NLP (the proof flight of surely_reachable).
    q0, v0, home, slots, _wv, _wq = call  # (the wishes set parameters only, no bounds)
    cfg = CFG if stop else CFG_FREE
    assume(slots <= H and surely_reachable(q0, v0, home, slots, cfg))
    prob = PLANNERS[stop].problem
    x = initial_guess(cfg, q0, v0, home, slots, prob)
    b = nlp_bounds(cfg, NORMAL, q0, v0, home, slots, None, None, None, prob)
    tol = 1e-9
    assert np.all(x >= b["lbx"] - tol) and np.all(x <= b["ubx"] + tol)
    g = prob.constraints(x, b["p"])
    assert np.all(g >= b["lbg"] - tol) and np.all(g <= b["ubg"] + tol)
    q, v = x[prob.lay.q_idx()[: slots + 1]], x[prob.lay.v_idx()[: slots + 1]]
    check_flight_home(q, v, home, cfg)  # the independent checks of the constraint set
