"""Wishes outside the limits are clamped: the plan follows them monotonically, never beyond."""

from __future__ import annotations

import numpy as np

from planner import Planner, PlannerConfig
from tests.planner.helpers import check_trajectory
from vlc.params import profile

CFG = PlannerConfig.from_params(profile("physical"), horizon_slots=30)


def test_position_wish_outside_box_equals_the_clamped_wish():
    pl = Planner(CFG)
    q0, v0 = np.array([20.0, -10.0, 20.0]), np.array([2.0, 0.0, 0.0])
    far = pl.plan(q0, v0, CFG.home_m, 30, wish_pos_m=[500.0, -500.0, 90.0], warm_start=False)
    edge = pl.plan(q0, v0, CFG.home_m, 30, wish_pos_m=[59.0, -59.0, 39.0], warm_start=False)
    check_trajectory(far, CFG, q0, v0)
    np.testing.assert_allclose(far.pos_m, edge.pos_m, atol=1e-7)


def test_plan_is_monotone_in_a_wish_moving_out_of_the_box():
    pl = Planner(CFG)
    q0, v0 = np.array([0.0, 0.0, 15.0]), np.zeros(3)
    xs = [0.0, 20.0, 40.0, 59.0, 80.0, 1e4]
    peaks, plans = [], []
    for x in xs:
        tr = pl.plan(q0, v0, CFG.home_m, 30, wish_pos_m=[x, 0.0, 15.0], warm_start=False)
        check_trajectory(tr, CFG, q0, v0)
        assert tr.pos_m[:, 0].max() <= 59.0 + 1e-6  # never outside the box with margin
        peaks.append(tr.pos_m[:, 0].max())
        plans.append(tr.pos_m)
    assert np.all(np.diff(peaks) >= -1e-6), peaks  # further wish, further flight ...
    np.testing.assert_allclose(plans[-1], plans[3], atol=1e-6)  # ... up to the wall, then equal


def test_velocity_wish_above_v_max_is_scaled_to_v_max():
    pl = Planner(CFG)
    q0, v0 = np.array([0.0, 0.0, 15.0]), np.zeros(3)
    fast = pl.plan(q0, v0, CFG.home_m, 30, wish_vel_m_s=[30.0, 40.0, 0.0], warm_start=False)
    capped = pl.plan(q0, v0, CFG.home_m, 30, wish_vel_m_s=[6.0, 8.0, 0.0], warm_start=False)
    check_trajectory(fast, CFG, q0, v0)
    np.testing.assert_allclose(fast.pos_m, capped.pos_m, atol=1e-7)


def test_velocity_wish_towards_a_wall_never_breaks_the_box():
    pl = Planner(CFG)
    q0, v0 = np.array([50.0, 0.0, 35.0]), np.array([8.0, 0.0, 3.0])
    wish = np.tile([10.0, 0.0, 10.0], (30, 1))
    tr = pl.plan(q0, v0, CFG.home_m, 30, wish_vel_m_s=wish)
    check_trajectory(tr, CFG, q0, v0)
    t = np.linspace(0, tr.t_s[-1], 601)
    p, _, _ = tr.sample(t)
    assert p[:, 0].max() <= 59.0 + 1e-6 and p[:, 2].max() <= 39.0 + 1e-6
