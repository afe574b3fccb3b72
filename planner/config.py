"""Planner configuration: limits, box, weights and solver choice (frozen, validated)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from vlc.params import RotorParams, SystemParams

SolverName = Literal["ipopt", "fatrop"]
SOLVERS = ("ipopt", "fatrop")


@dataclass(frozen=True)
class PlannerConfig:
    """Everything the planner needs; build it with :meth:`from_params`.

    Limits (C5-C7) come from ``params.flight``; the energy term from ``params.rotor``.
    Weights are dimensionless: every term of the objective is normalised (velocity errors
    by V_max, position errors by V_max tau, power by the hover power, accelerations by
    a_max), so a weight of 1 means "an error of one limit-unit costs 1".
    """

    slot_s: float = 1.0  # tau
    v_max_m_s: float = 10.0  # V_max (C7)
    a_max_m_s2: float = 6.0  # a_max (C6)
    box_min_m: tuple[float, float, float] = (-60.0, -60.0, 5.0)  # q_min (C5)
    box_max_m: tuple[float, float, float] = (60.0, 60.0, 40.0)  # q_max (C5)
    box_margin_m: float = 1.0  # the planner keeps this far inside the box
    home_m: tuple[float, float, float] = (0.0, 0.0, 15.0)  # default home for plan()
    horizon_slots: int = 60  # H: slots in one solve (receding when slots_left > H)
    stop_at_home: bool = True  # v(L) = 0 at home (and in the reachability rule)
    w_vel: float = 1.0  # tracking of the wished slot-mean velocity of slot 0, per (V_max)^2
    w_tail: float = 0.05  # relative weight of the wish (held) on later slots; see docs
    w_pos: float = 1.0  # tracking of wished positions, per (V_max tau)^2
    w_energy: float = 0.01  # propulsion energy, per (hover power x tau)
    w_jerk: float = 0.01  # change of acceleration between slots, per (a_max)^2
    w_fastest: float = 1.0  # fastest return: distance to home, per (V_max tau)^2
    energy_eps_m_s: float = 0.1  # smoothing speed of the V^3 term (see planner.energy)
    rotor: RotorParams = field(default_factory=RotorParams)
    solver: SolverName = "ipopt"
    tol: float = 1e-8  # solver optimality tolerance
    constr_tol: float = 1e-9  # solver constraint-violation tolerance (absolute)
    check_tol: float = 1e-6  # post-solve constraint check (absolute, m, m/s, m/s^2)
    max_iter: int = 200
    fatrop_max_iter: int = 60  # fatrop gives up sooner; IPOPT then solves the same problem
    warm_max_iter: int = 50  # a warm-started IPOPT solve that stalls is retried cold
    warm_duals: bool = True  # warm start with the previous dual values too (not only primal)
    ipopt_compact: bool = True  # IPOPT on node variables (q, v) instead of the stage-wise OCP

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    continue
                if not math.isfinite(x):
                    raise ValueError(f"PlannerConfig.{f.name} must be finite, got {v!r}")
        for name in ("slot_s", "v_max_m_s", "a_max_m_s2", "energy_eps_m_s", "tol", "constr_tol",
                     "check_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PlannerConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("box_margin_m", "w_vel", "w_tail", "w_pos", "w_energy", "w_jerk", "w_fastest"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PlannerConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("horizon_slots", "max_iter", "fatrop_max_iter", "warm_max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PlannerConfig.{name} must be an integer >= 1, got {v!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"PlannerConfig.solver must be one of {SOLVERS}, got {self.solver!r}")
        for name in ("box_min_m", "box_max_m", "home_m"):
            v = getattr(self, name)
            if len(v) != 3:
                raise ValueError(f"PlannerConfig.{name} must have 3 components, got {v!r}")
        for i in range(3):
            if not self.box_min_m[i] + self.box_margin_m < self.box_max_m[i] - self.box_margin_m:
                raise ValueError(
                    f"PlannerConfig box is empty after the margin on axis {i}: box_min_m="
                    f"{self.box_min_m!r}, box_max_m={self.box_max_m!r}, box_margin_m={self.box_margin_m!r}"
                )
            if not self.lo_m[i] <= self.home_m[i] <= self.hi_m[i]:
                raise ValueError(f"PlannerConfig.home_m={self.home_m!r} lies outside the box with margin")

    @property
    def lo_m(self) -> tuple[float, float, float]:
        """Lower corner of the box with margin, B_min = box_min + margin [3], m."""
        return tuple(b + self.box_margin_m for b in self.box_min_m)  # type: ignore[return-value]

    @property
    def hi_m(self) -> tuple[float, float, float]:
        """Upper corner of the box with margin, B_max = box_max - margin [3], m."""
        return tuple(b - self.box_margin_m for b in self.box_max_m)  # type: ignore[return-value]

    @property
    def brake_slots(self) -> int:
        """m = ceil(V_max / (a_max tau)): slots to brake from V_max to rest (2 for 10 m/s, 6 m/s^2)."""
        return max(1, math.ceil(self.v_max_m_s / (self.a_max_m_s2 * self.slot_s) - 1e-12))

    @classmethod
    def from_params(cls, params: SystemParams, horizon_slots: int | None = None,
                    **overrides: Any) -> PlannerConfig:
        """Config from ``params.flight`` (limits, box, home) and ``params.rotor`` (energy).

        ``horizon_slots`` defaults to the mission length ``params.flight.n_slots`` (whole-
        mission solves); a shorter horizon gives receding-horizon solves. ``overrides`` set
        any other field (weights, ``solver``, ``stop_at_home``...).
        """
        f = params.flight
        base = cls(
            slot_s=f.slot_s, v_max_m_s=f.v_max_m_s, a_max_m_s2=f.a_max_m_s2,
            box_min_m=tuple(f.box_min_m), box_max_m=tuple(f.box_max_m),  # type: ignore[arg-type]
            box_margin_m=f.box_margin_m, home_m=tuple(f.home_m),  # type: ignore[arg-type]
            horizon_slots=f.n_slots if horizon_slots is None else horizon_slots,
            rotor=params.rotor,
        )
        return replace(base, **overrides) if overrides else base
