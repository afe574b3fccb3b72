"""The oracle as an allocator: the slot SOCP at the current position, the hover search for
where to fly."""

from __future__ import annotations

from typing import Any

import numpy as np

from vlc.alloc.oracle.hover import search_hover
from vlc.alloc.oracle.led_search import solve_position
from vlc.alloc.oracle.socp import BACKENDS, OracleResult
from vlc.alloc.types import Allocation, Observation
from vlc.params import SystemParams


class OracleAllocator:
    """Optimisation reference with the allocator interface (``decide(Observation)``).

    Each slot: the SOCP with LED search at the current position on the estimated CSI,
    robust to the CSI error bound by default (so C1 holds on the true channel);
    when user positions are reported, the best hover position is searched (re-used while
    the users move less than ``replan_m``; scored by the robust SOCP when ``robust``, with
    greedy's hover point among the candidates) and the velocity wish points there, unless
    the mission must head home to be back in time.
    """

    name = "oracle"

    def __init__(self, params: SystemParams, *, backend: str = "clarabel",
                 consistent_order: bool = False, replan_m: float = 2.0, robust: bool = True,
                 hover_kwargs: dict[str, Any] | None = None,
                 position_kwargs: dict[str, Any] | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if robust and backend != "clarabel":
            raise ValueError(f"robust=True needs backend 'clarabel', got {backend!r}")
        self.params = params
        self.backend = backend
        self.robust = robust
        self.consistent_order = consistent_order
        self.replan_m = float(replan_m)
        self.hover_kwargs = dict(hover_kwargs or {})
        # e.g. {"swap_rounds": 0} for large K, where each SOCP takes tens of ms
        self.position_kwargs = dict(position_kwargs or {})
        self._target: np.ndarray | None = None
        self._planned_users: np.ndarray | None = None
        self.last_result: OracleResult | None = None

    def reset(self, seed: int | None = None) -> None:
        """Forget the hover target (a new task)."""
        self._target = None
        self._planned_users = None

    def _hover_target(self, users: np.ndarray) -> np.ndarray:
        if (self._target is None or self._planned_users is None
                or self._planned_users.shape != users.shape
                or np.max(np.linalg.norm(users - self._planned_users, axis=1)) > self.replan_m):
            hov = search_hover(users, self.params, backend=self.backend, consistent_order=self.consistent_order,
                               **{"robust": self.robust, **self.hover_kwargs})
            self._target = hov.position_m
            self._planned_users = users.copy()
        return self._target

    def decide(self, observation: Observation) -> Allocation:
        p = self.params
        f = p.flight
        h_hat = np.asarray(observation.csi_hat, float)
        res = solve_position(h_hat, p, backend=self.backend, consistent_order=self.consistent_order,
                             robust=self.robust, **self.position_kwargs)
        if self.robust and not res.feasible:  # no robust solution: the nominal one does better
            nominal = solve_position(h_hat, p, backend=self.backend,
                                     consistent_order=self.consistent_order, **self.position_kwargs)
            if nominal.score() < res.score():
                res = nominal
        self.last_result = res
        pos = np.asarray(observation.uav_pos_m, float)
        home = np.asarray(f.home_m, float)
        v_max = f.v_max_m_s
        reach = v_max * f.slot_s
        target = pos
        if observation.user_pos_m is not None:
            target = self._hover_target(np.asarray(observation.user_pos_m, float))
        # go home when the target would not leave time to return (one slot of slack)
        slots_needed = (np.linalg.norm(target - pos) + np.linalg.norm(target - home)) / reach
        if observation.slots_left <= 1 or slots_needed > observation.slots_left - 1:
            target = home
        delta = target - pos
        dist = float(np.linalg.norm(delta))
        vel = delta / f.slot_s
        if dist > reach:
            vel = delta / dist * v_max
        return Allocation(precoder_a=res.precoder_a, led_mask=res.led_mask, i_dc_a=res.i_dc_a,
                          velocity_wish_m_s=vel, sic_order=res.order, source=self.name)
