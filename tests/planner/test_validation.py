"""Invalid inputs raise ValueError naming the input; solver failures raise PlannerError."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Planner, PlannerConfig, PlannerError
from vlc.params import profile

CFG = PlannerConfig.from_params(profile("physical"), horizon_slots=10)


@pytest.fixture(scope="module")
def pl():
    return Planner(CFG)


OK = dict(pos_m=[0.0, 0.0, 15.0], vel_m_s=[0.0, 0.0, 0.0], home_m=None, slots_left=10)


@pytest.mark.parametrize("change, name", [
    ({"pos_m": [math.nan, 0.0, 15.0]}, "pos_m"),
    ({"pos_m": [0.0, 0.0]}, "pos_m"),
    ({"pos_m": [0.0, 0.0, 45.0]}, "pos_m"),  # above box_max z = 40: outside the box
    ({"pos_m": [-61.0, 0.0, 15.0]}, "pos_m"),
    ({"vel_m_s": [0.0, math.inf, 0.0]}, "vel_m_s"),
    ({"vel_m_s": [17.0, 0.0, 0.0]}, "vel_m_s"),  # > V_max + a_max tau = 16 m/s
    ({"home_m": [0.0, 0.0, 39.5]}, "home_m"),  # inside the box, not inside the margin
    ({"home_m": [0.0, math.nan, 15.0]}, "home_m"),
    ({"slots_left": 0}, "slots_left"),
    ({"slots_left": -3}, "slots_left"),
    ({"slots_left": 2.5}, "slots_left"),
    ({"slots_left": True}, "slots_left"),
    ({"slots_left": None}, "slots_left"),
    ({"wish_vel_m_s": [1.0, math.nan, 0.0]}, "wish_vel_m_s"),
    ({"wish_vel_m_s": [[1.0, 2.0]]}, "wish_vel_m_s"),
    ({"wish_pos_m": np.zeros((2, 2, 3))}, "wish_pos_m"),
    ({"wish_pos_m": "far"}, "wish_pos_m"),
    ({"acc_m_s2": [0.0, 0.0, math.nan]}, "acc_m_s2"),
])
def test_bad_input_names_the_input(pl, change, name):
    kw = {**OK, **change}
    with pytest.raises(ValueError, match=name):
        pl.plan(**kw)


def test_start_outside_margin_but_inside_box_is_planned(pl):
    # 0.5 m inside the geofence (within the 1 m margin): allowed, back inside B at node 1
    tr = pl.plan([0.0, 0.0, 39.5], [0.0, 0.0, 0.0], None, 10)
    assert tr.pos_m[1:, 2].max() <= 39.0 + 1e-6


@pytest.mark.parametrize("field, value", [
    ("v_max_m_s", -1.0), ("a_max_m_s2", 0.0), ("slot_s", -0.5), ("box_margin_m", -1.0),
    ("w_energy", -0.1), ("w_jerk", math.nan), ("horizon_slots", 0), ("max_iter", 1.5),
    ("solver", "snopt"), ("box_min_m", (0.0, 0.0)),
])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PlannerConfig.from_params(profile("physical"), **{field: value})


def test_empty_box_after_margin_is_rejected():
    with pytest.raises(ValueError, match="empty"):
        PlannerConfig(box_min_m=(0.0, 0.0, 0.0), box_max_m=(1.0, 10.0, 10.0), box_margin_m=0.6,
                      home_m=(0.5, 5.0, 5.0))


def test_solver_failure_raises_planner_error_with_status_and_stats():
    cfg = PlannerConfig.from_params(profile("physical"), horizon_slots=20, max_iter=1)
    with pytest.raises(PlannerError) as err:
        Planner(cfg).plan([30.0, 20.0, 20.0], [5.0, 0.0, 0.0], None, 20, wish_vel_m_s=[0, 9, 0])
    assert err.value.status == "Maximum_Iterations_Exceeded"
    assert err.value.stats["iter_count"] == 1 and "solve_ms" in err.value.stats
    assert "Maximum_Iterations_Exceeded" in str(err.value)


def test_no_flight_can_stay_in_the_box_raises_planner_error():
    # 0.5 m from the margin wall at 10 m/s towards it: the shortest stop (10 -> 4 -> 0 m/s)
    # takes 7 + 2 = 9 m, so no flight keeps C5 -- neither the plan nor a fastest return
    with pytest.raises(PlannerError) as err:
        Planner(CFG).plan([58.5, 0.0, 15.0], [10.0, 0.0, 0.0], None, 10)
    # IPOPT proves infeasibility or runs out of iterations, depending on the horizon
    assert err.value.status in {"Infeasible_Problem_Detected", "Maximum_Iterations_Exceeded",
                                "Restoration_Failed"}
    assert err.value.stats["mode"] == "fastest"
