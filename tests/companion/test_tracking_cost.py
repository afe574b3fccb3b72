"""What the tracking error costs the link: each slot is also decided and scored with the vehicle
where the plan puts it (SlotLoop.score_at_plan), on the same users and the same relative CSI
error (SimulatedUsers.at_position); summary.json -> tracking_cost compares the two."""

from __future__ import annotations

import numpy as np
import pytest

from companion.app import build_params
from companion.config import load
from companion.slot_record import tracking_cost
from companion.users import SimulatedUsers
from vlc.channel import los_gain

from .flights import fly


def test_at_position_moves_the_vehicle_and_keeps_the_relative_csi_error():
    params = build_params(load(None, {}))
    users = SimulatedUsers(params, seed=5)
    above = np.asarray(users.task.user_positions_at(4), float).mean(axis=0)
    p = np.array([above[0], above[1], 12.0])  # over the users: line of sight to them
    ch = users.channel(4, p)
    state = users.rng.bit_generator.state
    same = users.at_position(ch, p)
    assert np.allclose(same.h_true, ch.h_true) and np.allclose(same.h_hat, ch.h_hat)
    q = p + np.array([1.5, 0.5, -1.0])  # off the plan by 1.9 m
    moved = users.at_position(ch, q)
    assert users.rng.bit_generator.state == state  # the flight's noise stream is not touched
    assert np.allclose(moved.h_true, los_gain(q, ch.user_pos_m, users.led_dirs, params.optics))
    delta = params.optics.csi_error_rel
    on = (np.abs(ch.h_true) > 0) & (np.abs(moved.h_true) > 0)
    assert on.any()
    u = (ch.h_hat - ch.h_true)[on] / (delta * np.abs(ch.h_true)[on])
    u2 = (moved.h_hat - moved.h_true)[on] / (delta * np.abs(moved.h_true)[on])
    assert np.allclose(u, u2) and np.all(np.abs(u) <= 1.0 + 1e-9)  # E4: |e| <= delta |h|


def test_tracking_cost_from_the_records():
    rows = [  # off the plan by 0, 5 (a 3-4-5 triangle) and 1 m; planned vs flown sum rates
        {"x_m": 0.0, "y_m": 0.0, "z_m": 10.0, "plan_x_m": 0.0, "plan_y_m": 0.0, "plan_z_m": 10.0,
         "sum_rate_bit_s_hz": 2.0, "plan_sum_rate_bit_s_hz": 2.0, "feasible": True, "plan_feasible": True},
        {"x_m": 3.0, "y_m": 4.0, "z_m": 10.0, "plan_x_m": 0.0, "plan_y_m": 0.0, "plan_z_m": 10.0,
         "sum_rate_bit_s_hz": 1.0, "plan_sum_rate_bit_s_hz": 1.6, "feasible": False, "plan_feasible": True},
        {"x_m": 0.0, "y_m": 0.0, "z_m": 9.0, "plan_x_m": 0.0, "plan_y_m": 0.0, "plan_z_m": 10.0,
         "sum_rate_bit_s_hz": 1.5, "plan_sum_rate_bit_s_hz": 1.4, "feasible": True, "plan_feasible": True},
        {"x_m": 0.0, "y_m": 0.0, "z_m": 9.0, "sum_rate_bit_s_hz": 1.5},  # no counterfactual: left out
    ]
    tc = tracking_cost(rows)
    assert tc["slots"] == 3
    assert tc["off_plan_m_median"] == pytest.approx(1.0)
    assert tc["sum_rate_planned_mean"] == pytest.approx(5.0 / 3) and tc["sum_rate_flown_mean"] == pytest.approx(1.5)
    assert tc["sum_rate_loss_median"] == pytest.approx(0.0)  # losses 0, 0.6, -0.1
    assert tc["feasible_planned"] == 1.0 and tc["feasible_flown"] == pytest.approx(2.0 / 3)
    assert tracking_cost([]) == {"slots": 0}


async def test_a_flight_records_the_plan_and_its_score(tmp_path):
    result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=6)
    assert result.ok
    recs = comp.slot_records
    with_plan = [r for r in recs if "plan_sum_rate_bit_s_hz" in r]
    assert len(with_plan) >= len(recs) - 1 and all("plan_x_m" in r for r in with_plan)
    tc = result.summary["tracking_cost"]
    assert tc["slots"] == len(with_plan)
    assert tc["sum_rate_flown_mean"] == pytest.approx(np.mean([r["sum_rate_bit_s_hz"] for r in with_plan]))
    # the vehicle follows the plan within a few metres on the mock
    assert 0.0 <= tc["off_plan_m_median"] < 3.0
