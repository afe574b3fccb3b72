"""Errors raised by the planner."""

from __future__ import annotations

from typing import Any


class PlannerError(RuntimeError):
    """The solver failed or returned a trajectory that breaks a constraint.

    ``status`` is the solver's return status (e.g. ``"Maximum_Iterations_Exceeded"``) or a
    planner status (``"constraint_violation"``); ``stats`` the solver statistics dict
    (iterations, timings, return status) plus planner diagnostics.
    """

    def __init__(self, status: str, stats: dict[str, Any] | None = None, message: str | None = None):
        self.status = str(status)
        self.stats: dict[str, Any] = dict(stats or {})
        text = message or f"planner failed: {self.status}"
        iters = self.stats.get("iter_count")
        if iters is not None:
            text += f" (after {iters} iterations)"
        super().__init__(text)
