"""Independent checks of the planner's constraint set (docs/planner.md), written apart from
the planner's own post-solve check so that one can catch the other."""

from __future__ import annotations

import numpy as np

TOL = 1e-6


def box(cfg) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(cfg.box_min_m) + cfg.box_margin_m, np.asarray(cfg.box_max_m) - cfg.box_margin_m


def check_nodes(q: np.ndarray, v: np.ndarray, cfg, tol: float = TOL) -> None:
    """C4, C6, C7 and C5 (nodes and control points) on node arrays [M+1, 3]."""
    tau, lo, hi = cfg.slot_s, *box(cfg)
    c4 = q[1:] - q[:-1] - 0.5 * tau * (v[:-1] + v[1:])
    assert np.abs(c4).max(initial=0) <= tol, f"C4 residual {np.abs(c4).max()}"
    dv = np.linalg.norm(np.diff(v, axis=0), axis=1)
    assert dv.max(initial=0) <= cfg.a_max_m_s2 * tau + tol, f"C6: |dv| = {dv.max()}"
    sp = np.linalg.norm(v[1:], axis=1)
    assert sp.max(initial=0) <= cfg.v_max_m_s + tol, f"C7: |v| = {sp.max()}"
    assert np.all(q[1:] >= lo - tol) and np.all(q[1:] <= hi + tol), "C5 at a node"
    c = q[1:-1] + 0.5 * tau * v[1:-1]
    assert np.all(c >= lo - tol) and np.all(c <= hi + tol), "C5 control point"


def check_trajectory(traj, cfg, q0, v0, tol: float = TOL, rate_hz: float = 20.0) -> None:
    """Every constraint on a returned Trajectory, nodes and the 20 Hz stream between them."""
    tau, lo, hi = cfg.slot_s, *box(cfg)
    M = traj.pos_m.shape[0] - 1
    assert traj.t_s.shape == (M + 1,) and traj.vel_m_s.shape == (M + 1, 3)
    assert traj.acc_m_s2.shape == (M, 3)
    np.testing.assert_allclose(traj.t_s, tau * np.arange(M + 1), atol=1e-12)
    assert np.array_equal(traj.pos_m[0], np.asarray(q0, float)), "q(0) = now, exactly"
    assert np.array_equal(traj.vel_m_s[0], np.asarray(v0, float)), "v(0) = current velocity"
    check_nodes(traj.pos_m, traj.vel_m_s, cfg, tol)
    # the stream: sampled at rate_hz and at every node
    t = np.unique(np.concatenate([np.arange(0.0, traj.t_s[-1], 1.0 / rate_hz), traj.t_s]))
    pos, vel, acc = traj.sample(t)
    at_node = np.isin(t, traj.t_s)
    np.testing.assert_array_equal(pos[at_node], traj.pos_m, "sample() at the nodes is exact")
    assert np.linalg.norm(acc, axis=1).max() <= cfg.a_max_m_s2 + tol, "C6 between slots"
    later = t >= tau if np.linalg.norm(v0) > cfg.v_max_m_s else np.ones_like(t, bool)
    assert np.linalg.norm(vel[later], axis=1).max() <= cfg.v_max_m_s + tol, "C7 between slots"
    c0 = np.asarray(q0) + 0.5 * tau * np.asarray(v0)
    slot0_in = bool(np.all(c0 >= lo) and np.all(c0 <= hi) and np.all(np.asarray(q0) >= lo)
                    and np.all(np.asarray(q0) <= hi))
    keep = (t >= tau) | slot0_in
    assert np.all(pos[keep] >= lo - tol) and np.all(pos[keep] <= hi + tol), "C5 between slots"
    # velocity consistent with position (finite differences of the stream)
    ts = np.linspace(0.0, traj.t_s[-1], 4001)
    p2, v2, _ = traj.sample(ts)
    fd = np.gradient(p2, ts, axis=0)
    assert np.abs(fd[5:-5] - v2[5:-5]).max() < 1e-2 * max(1.0, cfg.v_max_m_s)


def check_flight_home(q: np.ndarray, v: np.ndarray, home, cfg, tol: float = TOL) -> None:
    """A continuation flight [r+1, 3] obeys C4-C7/C5 and ends at home (at rest if stopping)."""
    check_nodes(q, v, cfg, tol)
    assert np.abs(q[-1] - np.asarray(home)).max() <= 1e-6, f"ends at {q[-1]}, home {home}"
    if cfg.stop_at_home:
        assert np.abs(v[-1]).max() <= 1e-9
