"""Hover-position search: the best UAV position for a user layout within the flight box.

A coarse grid over the users' bounding square at a few altitudes, then a compass (pattern)
search with step halving; each point is scored by :func:`~vlc.alloc.oracle.led_search.solve_position`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vlc.alloc.oracle.led_search import _with_position, solve_position
from vlc.alloc.oracle.socp import OracleResult
from vlc.channel import led_directions, los_gain
from vlc.params import SystemParams


@dataclass(frozen=True)
class HoverResult:
    """Best hover position for a user layout, with the slot solution there."""

    position_m: np.ndarray
    result: OracleResult
    n_positions: int
    n_solves: int

    @property
    def feasible(self) -> bool:
        return self.result.feasible


def _altitudes(params: SystemParams, n: int) -> np.ndarray:
    f = params.flight
    lo = f.box_min_m[2] + f.box_margin_m
    hi = f.box_max_m[2] - f.box_margin_m
    return np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])


def search_hover(user_pos_m: Any, params: SystemParams, *, backend: str = "clarabel",
                 consistent_order: bool = False, grid_xy: int = 4, grid_z: int = 4,
                 refine_iters: int = 12, led_swaps: bool = True,
                 altitudes_m: Any = None, robust: bool = False,
                 greedy_point: bool = True) -> HoverResult:
    """Best hover position for users at ``user_pos_m`` [K, 3] (ENU) within the flight box.

    Coarse grid: ``grid_xy`` x ``grid_xy`` points over the users' bounding square widened
    by 5 m, at ``grid_z`` altitudes (or ``altitudes_m``), and greedy's hover point
    (:func:`vlc.alloc.baselines.hover_point`, above the centroid with every user inside 90 %
    of the field of view; ``greedy_point``), LED set without swaps; then a compass search
    from the best point (steps of a quarter of the grid cell, halved on failure,
    ``refine_iters`` rounds); the final point gets the full LED swap search. ``robust``:
    each point is scored by the SOCP robust to the CSI error bound (what the
    :class:`~vlc.alloc.oracle.OracleAllocator` then solves there every slot), not by the
    nominal one, which can pick a point where only the nominal problem is feasible.
    """
    from vlc.alloc.baselines import hover_point

    users = np.asarray(user_pos_m, float)
    if users.ndim != 2 or users.shape[1] != 3 or not np.all(np.isfinite(users)):
        raise ValueError(f"user_pos_m must be a finite [K, 3] array, got shape {users.shape}")
    f = params.flight
    lo = np.array(f.box_min_m) + f.box_margin_m
    hi = np.array(f.box_max_m) - f.box_margin_m
    dirs = led_directions(params.led.n_leds, params.optics.led_tilt_deg)
    n_pos = 0
    n_solves = 0
    cache: dict[tuple[float, float, float, bool], OracleResult] = {}

    def evaluate(p: np.ndarray, swaps: bool) -> OracleResult:
        nonlocal n_pos, n_solves
        p = np.clip(p, lo, hi)
        key = (round(float(p[0]), 3), round(float(p[1]), 3), round(float(p[2]), 3), swaps)
        if key in cache:
            return cache[key]
        h = los_gain(p, users, dirs, params.optics, validate=False)
        r = solve_position(h, params, backend=backend, consistent_order=consistent_order,
                           swap_rounds=2 if swaps else 0, robust=robust)
        n_pos += 1
        n_solves += r.n_solves
        r = _with_position(r, p, r.n_solves)
        cache[key] = r
        return r

    xy_lo = np.maximum(users[:, :2].min(axis=0) - 5.0, lo[:2])
    xy_hi = np.minimum(users[:, :2].max(axis=0) + 5.0, hi[:2])
    xy_hi = np.maximum(xy_hi, xy_lo)
    zs = np.asarray(altitudes_m, float) if altitudes_m is not None else _altitudes(params, grid_z)
    zs = np.clip(zs, lo[2], hi[2])
    xs = np.linspace(xy_lo[0], xy_hi[0], grid_xy)
    ys = np.linspace(xy_lo[1], xy_hi[1], grid_xy)
    best: OracleResult | None = None
    points = [np.array([x, y, z]) for z in zs for x in xs for y in ys]
    if greedy_point:  # never worse than the floor's own point (the paper profile's N = 20)
        points.append(hover_point(users, params))
    for pt in points:
        r = evaluate(pt, False)
        if best is None or r.score() < best.score():
            best = r
    assert best is not None and best.position_m is not None
    step = np.array([
        max((xy_hi[0] - xy_lo[0]) / max(grid_xy - 1, 1), 1.0) / 2,
        max((xy_hi[1] - xy_lo[1]) / max(grid_xy - 1, 1), 1.0) / 2,
        max((zs.max() - zs.min()) / max(len(zs) - 1, 1), 1.0) / 2,
    ])
    moves = np.vstack([np.eye(3), -np.eye(3)])
    for _ in range(refine_iters):
        improved = False
        for mv in moves:
            assert best.position_m is not None
            r = evaluate(best.position_m + mv * step, False)
            if r.score() < best.score():
                best, improved = r, True
        if not improved:
            step = step / 2
            if step.max() < 0.25:
                break
    if led_swaps and best.position_m is not None:
        final = evaluate(best.position_m, True)
        if final.score() <= best.score():
            best = final
    assert best.position_m is not None
    return HoverResult(position_m=best.position_m, result=best, n_positions=n_pos, n_solves=n_solves)
