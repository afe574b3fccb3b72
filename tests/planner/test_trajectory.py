"""Trajectory.sample: exact at the nodes, limits between them, clear errors outside."""

from __future__ import annotations

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from tests.planner.helpers import check_trajectory
from vlc.params import profile

CFG = PlannerConfig.from_params(profile("physical"), horizon_slots=20)


@pytest.fixture(scope="module")
def traj():
    return Planner(CFG).plan([10.0, -20.0, 25.0], [4.0, 3.0, -1.0], None, 20,
                             wish_vel_m_s=[[-6.0, 8.0, 0.0], [0.0, 10.0, 0.0]])


def test_stream_within_limits(traj):
    check_trajectory(traj, CFG, [10.0, -20.0, 25.0], [4.0, 3.0, -1.0], rate_hz=50.0)


def test_scalar_and_array_agree(traj):
    t = np.array([0.0, 0.05, 0.5, 1.0, 7.35, traj.t_s[-1]])
    pos, vel, acc = traj.sample(t)
    for i, ti in enumerate(t):
        p, v, a = traj.sample(float(ti))
        np.testing.assert_array_equal(p, pos[i])
        np.testing.assert_array_equal(v, vel[i])
        np.testing.assert_array_equal(a, acc[i])


def test_mid_slot_values_by_hand(traj):
    # constant acceleration per slot: the velocity half-way is the mean of the nodes,
    # the position half-way q(l) + tau/2 v(l) + tau^2/8 a(l)
    k = 3
    p, v, a = traj.sample(k + 0.5)
    np.testing.assert_allclose(v, 0.5 * (traj.vel_m_s[k] + traj.vel_m_s[k + 1]), atol=1e-8)
    np.testing.assert_allclose(a, traj.vel_m_s[k + 1] - traj.vel_m_s[k], atol=1e-12)
    np.testing.assert_allclose(p, traj.pos_m[k] + 0.5 * traj.vel_m_s[k] + a / 8, atol=1e-8)
    np.testing.assert_allclose(traj.mean_vel_m_s[k], traj.pos_m[k + 1] - traj.pos_m[k])


@pytest.mark.parametrize("t", [-0.1, 20.5, float("nan")])
def test_outside_the_plan_is_an_error(traj, t):
    with pytest.raises(ValueError, match="t_s"):
        traj.sample(t)
