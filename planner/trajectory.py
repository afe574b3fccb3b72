"""The planner's output: node states per slot and a continuous-time sampler."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """A flyable trajectory over M slots (nodes 0..M), ENU.

    t_s [M+1] s (0 = now); pos_m [M+1, 3] m and vel_m_s [M+1, 3] m/s at the nodes
    (vel = instantaneous velocity at the node); acc_m_s2 [M, 3] m/s^2, the constant
    acceleration of each slot. Between nodes velocity is linear and position quadratic, so
    ``sample`` is the exact flight of the plan: |vel| <= V_max, |acc| <= a_max everywhere and
    positions match the nodes exactly. ``mean_vel_m_s`` [M, 3] are the slot-mean velocities
    (q(l+1) - q(l)) / tau, the v(l) of the paper's C4.

    fastest_return: home is not reachable in the slots left, this is the fastest flyable
    return instead. status: solver status or planner status. solve_ms: solver wall time
    (CasADi's own timer), summed over the solves this plan needed; cpu_ms the same as
    process CPU time (what the solve costs on an otherwise idle core).
    """

    t_s: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    fastest_return: bool = False
    status: str = "Solve_Succeeded"
    solve_ms: float = 0.0
    cpu_ms: float = 0.0
    iterations: int = 0
    solver: str = "ipopt"
    reaches_home: bool = False
    stats: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_slots(self) -> int:
        """M, the number of slots planned."""
        return int(self.pos_m.shape[0] - 1)

    @property
    def slot_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0]) if self.t_s.shape[0] > 1 else 0.0

    @property
    def mean_vel_m_s(self) -> np.ndarray:
        """Slot-mean velocities [M, 3] m/s: (q(l+1) - q(l)) / tau."""
        return np.diff(self.pos_m, axis=0) / self.slot_s

    def sample(self, t_s: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position [3] m, velocity [3] m/s, acceleration [3] m/s^2 at time ``t_s`` [s].

        Valid for 0 <= t <= t_s[-1] (a ValueError outside, beyond 1 ns of rounding). An array
        of times [n] gives arrays [n, 3]. On slot l with s = t - l tau:
        pos = q(l) + v(l) s + a(l) s^2/2 + (s/tau) r(l), vel = v(l) + a(l) s + r(l)/tau,
        where r(l) = q(l+1) - q(l) - tau (v(l) + v(l+1))/2 is the solver's C4 residual
        (below 1e-8 m), so that positions at both nodes are exact.
        """
        t = np.asarray(t_s, dtype=float)
        scalar = t.ndim == 0
        t = np.atleast_1d(t)
        t_end = float(self.t_s[-1])
        if not np.all(np.isfinite(t)) or np.any(t < -1e-9) or np.any(t > t_end + 1e-9):
            raise ValueError(f"t_s must lie in [0, {t_end}] s, got {t_s!r}")
        m = self.n_slots
        tau = self.slot_s
        if m == 0:
            p = np.repeat(self.pos_m[:1], t.shape[0], 0)
            z = np.zeros_like(p)
            return (p[0], self.vel_m_s[0].copy(), z[0]) if scalar else (p, z + self.vel_m_s[0], z)
        t = np.clip(t, 0.0, t_end)
        idx = np.minimum((t / tau).astype(int), m - 1)
        s = (t - idx * tau)[:, None]
        q0, q1 = self.pos_m[idx], self.pos_m[idx + 1]
        v0, v1 = self.vel_m_s[idx], self.vel_m_s[idx + 1]
        a = self.acc_m_s2[idx]
        r = q1 - q0 - 0.5 * tau * (v0 + v1)
        pos = q0 + v0 * s + 0.5 * a * s * s + (s / tau) * r
        vel = v0 + a * s + r / tau
        acc = a.copy()
        # exactly the node values at the nodes (no rounding from the polynomial)
        at_start = s[:, 0] == 0.0
        pos[at_start] = q0[at_start]
        at_end = t == self.t_s[idx + 1]
        pos[at_end] = q1[at_end]
        if scalar:
            return pos[0], vel[0], acc[0]
        return pos, vel, acc
