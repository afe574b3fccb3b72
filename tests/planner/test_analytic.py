"""Hand-derived cases: bang-coast(-bang) speed profiles, minimum-time return, infeasible return.

Profiles with tau = 1 s, V_max = 10 m/s, a_max = 6 m/s^2 (``physical``). Node speeds of the
fastest straight flight from rest are min(6 l, 10) = 0, 6, 10, 10, ...; a slot's
displacement is the mean of its node speeds (C4), so the distances flown are 3, 8, 10, ...
"""

from __future__ import annotations

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from planner.reach import surely_unreachable
from tests.planner.helpers import check_trajectory
from vlc.params import profile

PHYS = profile("physical")
# Pure tracking: no jerk or energy preference; a velocity wish on every slot with full
# weight (TRACK_VEL), or position tracking alone (TRACK_POS: no pull towards rest).
TRACK_VEL = dict(w_jerk=0.0, w_energy=0.0, w_tail=1.0)
TRACK_POS = dict(w_jerk=0.0, w_energy=0.0, w_tail=0.0)


def speeds(traj) -> np.ndarray:
    return np.linalg.norm(traj.vel_m_s, axis=1)


def test_straight_velocity_wish_far_away_is_bang_coast():
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=8, **TRACK_VEL)
    q0, v0 = np.array([-55.0, 0.0, 15.0]), np.zeros(3)
    wish = np.tile([50.0, 0.0, 0.0], (8, 1))  # 5 V_max along +x: clamped to V_max
    traj = Planner(cfg).plan(q0, v0, cfg.home_m, 60, wish_vel_m_s=wish)
    check_trajectory(traj, cfg, q0, v0)
    expected = np.minimum(6.0 * np.arange(9), 10.0)  # bang (a_max), then coast at V_max
    # The clamped wish lies exactly on the C7 bound, where the tracking gradient vanishes:
    # an interior-point solution stays ~1e-3 m/s inside a weakly active bound.
    np.testing.assert_allclose(traj.vel_m_s[:, 0], expected, atol=2e-3)
    np.testing.assert_allclose(traj.vel_m_s[:, 1:], 0.0, atol=1e-6)
    disp = np.concatenate([[0.0], np.cumsum([3, 8, 10, 10, 10, 10, 10, 10])])
    np.testing.assert_allclose(traj.pos_m[:, 0], -55.0 + disp, atol=1e-2)


def test_straight_velocity_wish_with_default_weights_reaches_v_max():
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=8)
    q0, v0 = np.array([-55.0, 0.0, 15.0]), np.zeros(3)  # 8 slots end at x = 16: no wall
    traj = Planner(cfg).plan(q0, v0, cfg.home_m, 60, wish_vel_m_s=np.tile([30.0, 0, 0], (8, 1)))
    check_trajectory(traj, cfg, q0, v0)
    s = speeds(traj)
    assert s[1] == pytest.approx(6.0, abs=1e-6)  # full a_max in the first slot
    assert np.all(np.diff(s[:6]) >= -1e-3)  # speeds up monotonically ...
    assert s[3:].min() >= 0.95 * cfg.v_max_m_s  # ... to (nearly) V_max; jerk rounds the corner


def test_position_wish_outside_box_is_bang_coast_bang_to_the_wall():
    # Wall of the box with margin at x = 59. From rest at x = -13 the wall is 72 m away:
    # 72 = 3 + 8 + 10 * 5 + 8 + 3, so the fastest approach ends at rest exactly at the wall
    # after 9 slots with node speeds 0, 6, 10, 10, 10, 10, 10, 10, 6, 0.
    cfg = PlannerConfig.from_params(PHYS, horizon_slots=60, **TRACK_POS)
    q0, v0 = np.array([-13.0, 0.0, 15.0]), np.zeros(3)
    traj = Planner(cfg).plan(q0, v0, cfg.home_m, 60, wish_pos_m=[1000.0, 0.0, 15.0])
    check_trajectory(traj, cfg, q0, v0)
    expected = np.array([0, 6, 10, 10, 10, 10, 10, 10, 6, 0], float)
    np.testing.assert_allclose(traj.vel_m_s[:10, 0], expected, atol=1e-5)
    np.testing.assert_allclose(traj.pos_m[9], [59.0, 0.0, 15.0], atol=1e-5)
    assert traj.pos_m[:, 0].max() <= 59.0 + 1e-6  # never beyond the (clamped) wish
    np.testing.assert_array_equal(traj.pos_m[-1], cfg.home_m)  # and home at the end


def test_minimum_time_return_is_the_unique_bang_coast_bang():
    # 52 m = 3 + 8 + 10 + 10 + 10 + 8 + 3: the only flight home in 7 slots (D(7) = 52).
    cfg = PlannerConfig.from_params(PHYS)
    home = np.asarray(cfg.home_m)
    q0, v0 = home - np.array([52.0, 0.0, 0.0]), np.zeros(3)
    traj = Planner(cfg).plan(q0, v0, home, 7, wish_vel_m_s=[0.0, 5.0, 0.0])
    check_trajectory(traj, cfg, q0, v0)
    assert not traj.fastest_return and traj.reaches_home
    np.testing.assert_allclose(traj.vel_m_s[:, 0], [0, 6, 10, 10, 10, 10, 6, 0], atol=1e-5)
    np.testing.assert_array_equal(traj.pos_m[-1], home)


def test_infeasible_return_gives_the_fastest_flyable_return():
    # Same 52 m with 6 slots: at most D(6) = 42 m when stopping -> unreachable.
    cfg = PlannerConfig.from_params(PHYS)
    home = np.asarray(cfg.home_m)
    q0, v0 = home - np.array([52.0, 0.0, 0.0]), np.zeros(3)
    assert surely_unreachable(q0, v0, home, 6, cfg)
    traj = Planner(cfg).plan(q0, v0, home, 6, wish_vel_m_s=[0.0, -8.0, 0.0])
    check_trajectory(traj, cfg, q0, v0)
    assert traj.fastest_return and not traj.reaches_home
    assert traj.status == "fastest_return:home_unreachable"
    # straight at home as fast as possible: speeds 0, 6, 10, 10, 10, 10, 10, so after
    # 3 + 8 + 10 * 4 = 51 m it is 1 m short of home
    np.testing.assert_allclose(traj.vel_m_s[:, 0], [0, 6, 10, 10, 10, 10, 10], atol=1e-3)
    np.testing.assert_allclose(traj.vel_m_s[:, 1:], 0.0, atol=1e-6)
    assert np.linalg.norm(traj.pos_m[-1] - home) == pytest.approx(1.0, abs=1e-3)


def test_fastest_return_when_moving_away_too_fast():
    # 10 m/s away from home, 20 m out, 3 slots, must stop: |v0| > 3 * 6 is fine, but the
    # farthest it can get towards home is less than the distance -> fastest return.
    cfg = PlannerConfig.from_params(PHYS)
    home = np.asarray(cfg.home_m)
    q0, v0 = home + np.array([20.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0])
    traj = Planner(cfg).plan(q0, v0, home, 3)
    check_trajectory(traj, cfg, q0, v0)
    assert traj.fastest_return
    assert traj.vel_m_s[-1, 0] < 0  # turned round towards home
