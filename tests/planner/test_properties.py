"""Property-based: every constraint holds to 1e-6 on random instances (docs/planner.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from planner import Planner, PlannerConfig
from planner.reach import continuation, rule_holds
from tests.planner.helpers import box, check_flight_home, check_trajectory
from vlc.params import profile

H = 25
CFG = PlannerConfig.from_params(profile("physical"), horizon_slots=H)
CFG_FREE = PlannerConfig.from_params(profile("physical"), horizon_slots=H, stop_at_home=False)
PLANNERS = {True: Planner(CFG), False: Planner(CFG_FREE)}

unit = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def instances(draw):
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
    slots = draw(st.integers(1, 40))
    kind = draw(st.sampled_from(["vel", "pos", "both", "none", "vel_rows"]))
    wv = wq = None
    if kind in ("vel", "both"):
        wv = np.array([draw(st.floats(-20, 20)) for _ in range(3)])  # up to 2 V_max: clamped
    if kind == "vel_rows":
        wv = np.array([[draw(st.floats(-12, 12)) for _ in range(3)] for _ in range(draw(st.integers(1, 5)))])
    if kind in ("pos", "both"):
        wq = np.array([draw(st.floats(-150, 150)) for _ in range(3)])  # often outside the box
    return q0, v0, home, slots, wv, wq, draw(st.booleans())


def _check(inst, stop: bool = True):
    q0, v0, home, slots, wv, wq, warm = inst
    cfg = CFG if stop else CFG_FREE
    pl = PLANNERS[stop]
    if not warm:
        pl.reset()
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


@settings(max_examples=300, **_settings)
@given(instances())
def test_every_constraint_holds(inst):
    _check(inst, stop=True)


@settings(max_examples=100, **_settings)
@given(instances())
def test_every_constraint_holds_without_stop(inst):
    _check(inst, stop=False)


@pytest.mark.slow
@settings(max_examples=600, **{**_settings, "derandomize": False})
@given(instances(), st.booleans())
def test_every_constraint_holds_many(inst, stop):
    _check(inst, stop=stop)
