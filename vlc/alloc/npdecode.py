"""The numpy policy path (no torch): the observation encoding and the action decoding of one
slot, twins of :func:`vlc.env.encode_observation` and :func:`vlc.env.decode_action` (equal to
float32 rounding, tests/vlc/alloc/test_numpy_policy.py, tests/vlc/test_beam.py,
tests/vlc/test_orbit.py). :class:`vlc.alloc.policy.PolicyAllocator` flies them."""

from __future__ import annotations

import numpy as np

from vlc.alloc.types import Observation
from vlc.env.beam import common_beam_np, led_votes_np, margin_factor
from vlc.env.orbit import ORBIT_DIMS, margin_factor_db, orbit_parameters
from vlc.env.spaces import WIND_SCALE_M_S, EnvConstants

__all__ = ["_np_decode", "_np_encode"]


def _np_encode(obs: Observation, c: EnvConstants) -> np.ndarray:
    """numpy twin of :func:`vlc.env.encode_observation` for one observation, [O]."""
    fl = c.params.flight
    h = np.asarray(obs.csi_hat, dtype=np.float64)
    pos = np.asarray(obs.uav_pos_m, dtype=np.float64)
    vel = np.asarray(obs.uav_vel_m_s, dtype=np.float64)
    home = np.asarray(c.home_m)
    half = np.asarray(c.half_extent_m)
    f_csi = np.clip(np.log10(np.maximum(c.snr_scale * h * h, 1e-10)), -10.0, 10.0).ravel() / 5.0
    if obs.user_pos_m is None:
        f_users = np.zeros(3 * c.n_users)
    else:
        f_users = ((np.asarray(obs.user_pos_m, dtype=np.float64) - pos) / half).ravel()
    sl = float(obs.slots_left)
    slack = min(float(np.linalg.norm(home - pos)) / (max(sl, 1.0) * fl.v_max_m_s * fl.slot_s), 2.0)
    parts = [f_csi, f_users, (pos - home) / half, vel / fl.v_max_m_s, [sl / fl.n_slots, slack]]
    if c.has_field:  # the autopilot's wind estimate (vlc.env.spaces.encode_observation)
        wind = np.zeros(2) if obs.wind_estimate_m_s is None else np.asarray(obs.wind_estimate_m_s, np.float64)
        parts.append(wind / WIND_SCALE_M_S)
    return np.concatenate(parts)


def _np_decode(raw: np.ndarray, h_hat: np.ndarray, c: EnvConstants, action_mode: str,
               obs: Observation | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """numpy twin of :func:`vlc.env.decode_action` for one action [D] (see there); the
    orbit-residual action needs the observation ``obs``."""
    raw = np.clip(raw, -1.0, 1.0)
    n, k = c.n_leds, c.n_users
    vmax = c.params.flight.v_max_m_s
    scores, votes = raw[:n], None
    if action_mode in ("common-beam", "orbit-residual"):  # residuals on greedy's votes (vlc/env/beam.py)
        votes = led_votes_np(h_hat)
        scores = scores + votes / max(float(votes.max()), 1e-300)
    top = np.argsort(-scores, kind="stable")[: c.n_active]
    mask = np.zeros(n, dtype=bool)
    mask[top] = True
    if action_mode == "orbit-residual":
        if obs is None:
            raise ValueError("the orbit-residual action needs the observation")
        gamma = c.sinr_min * margin_factor_db(np.asarray(raw[n + ORBIT_DIMS:], float), c.margin_floor_db)
        w, order = common_beam_np(h_hat, mask, gamma, c.beam, votes)
        return w * mask[:, None], mask, _orbit_wish_np(raw[n:n + ORBIT_DIMS], obs, c), order
    v = raw[n:n + 3] * vmax
    v = v * (vmax / max(float(np.linalg.norm(v)), vmax))
    rest = raw[n + 3:]
    if action_mode == "full":
        a = rest.reshape(n, k)
        w = c.swing_a * a / np.maximum(np.abs(a).sum(-1, keepdims=True), 1.0)
        return w * mask[:, None], mask, v, None
    if action_mode == "common-beam":
        w, order = common_beam_np(h_hat, mask, c.sinr_min * margin_factor(np.asarray(rest, float)), c.beam, votes)
        return w * mask[:, None], mask, v, order
    hm = h_hat * mask[None, :]
    beams = np.maximum(hm.T, 0.0)
    beams = beams / np.maximum(np.abs(beams).max(0, keepdims=True), 1e-30)
    g = hm @ beams
    order = np.argsort(np.abs(np.diagonal(g)), kind="stable")
    gs = g[np.ix_(order, order)]
    gamma_s = c.sinr_min * np.power(10.0, 0.5 * (rest + 1.0))[order]
    diag2 = np.diagonal(gs) ** 2
    p2 = np.zeros(k)
    for pos in range(k - 1, -1, -1):
        if diag2[pos] > 0:
            interf = float((gs[pos, pos + 1:] ** 2 * p2[pos + 1:]).sum())
            p2[pos] = gamma_s[pos] * (interf + c.noise_amp2) / diag2[pos]
    amp = np.zeros(k)
    amp[order] = np.sqrt(p2)
    amp = np.nan_to_num(amp, nan=0.0, posinf=0.0)
    w = beams * amp[None, :]
    row = float(np.abs(w).sum(-1).max())
    w = w * (c.swing_a / max(row, c.swing_a))
    return w * mask[:, None], mask, v, order


def _orbit_wish_np(a: np.ndarray, obs: Observation, c: EnvConstants) -> np.ndarray:
    """The orbit-residual action's velocity wish [3] (vlc/env/orbit.py): the orbit
    demonstrator's rule (OrbitAllocator.decide) with the decoded circle."""
    from vlc.alloc.baselines import _limit_velocity, _must_go_home, _toward, orbit_velocity

    p = c.params
    if _must_go_home(obs, p):
        return _toward(np.asarray(p.flight.home_m, dtype=float), obs, p)
    if obs.user_pos_m is None or len(obs.user_pos_m) == 0:
        return _limit_velocity(np.zeros(3), np.asarray(obs.uav_vel_m_s, dtype=float), p)
    radius, speed, climb, offset = orbit_parameters(np.asarray(a, float), c.orbit, p)
    return orbit_velocity(obs, p, float(radius), float(speed), float(climb), np.asarray(offset, float),
                          gain=c.orbit.gain, lookahead=c.orbit.lookahead)
