"""Reward of the MDP (erratum E2): the normalised total power when every constraint holds,
a graded penalty strictly below every feasible reward otherwise.

Feasible slot: ``-(P_tot - P_lo) / (P_ref - P_lo)`` with ``P_lo`` the least total power any
slot can have (the propulsion minimum over [0, V_max], the DC bias of the N_a LEDs and the
circuit power) and ``P_ref`` the propulsion maximum plus P_max, so every feasible reward lies
in ``[-1, 0]`` and the whole range is spent on the part of P_tot the decisions control
(a plain ``-P_tot / P_ref`` compresses it into ~0.35 of the range: hovering and flying
at 5 m/s then differ by 0.12, the LED decisions by ~0.02). Infeasible slot:
``-(1 + INFEASIBLE_GAP) - log1p(sum of normalised violations)``, strictly below every
feasible reward and graded by how much is violated.
"""

from __future__ import annotations

import numpy as np
import torch

from vlc.env.spaces import EnvConstants
from vlc.params import SystemParams
from vlc.power import propulsion_power_w
from vlc.system import SlotMetrics

INFEASIBLE_GAP = 0.1  # infeasible rewards are <= -(1 + INFEASIBLE_GAP) < -1 <= feasible rewards


def reward_from_metrics(m: SlotMetrics, c: EnvConstants) -> torch.Tensor:
    """Reward [B] per erratum E2 (see the module docstring)."""
    viol = m.violation.sum(-1)
    feasible_r = -(m.p_tot_w - c.p_lo_w) / (c.p_ref_w - c.p_lo_w)
    if c.has_field:  # a feasible slot above the field's power envelope still scores above every infeasible one
        feasible_r = feasible_r.clamp_min(-1.0)
    infeasible_r = -(1.0 + INFEASIBLE_GAP) - torch.log1p(viol)
    return torch.where(m.feasible, feasible_r, infeasible_r)


def fastest_speed(params: SystemParams) -> float:
    """Horizontal speed [m/s] in [0, V_max] of least propulsion power (Zeng's curve)."""
    v = np.linspace(0.0, params.flight.v_max_m_s, 2001)
    return float(v[int(np.argmin(propulsion_power_w(v, params.rotor)))])
