"""Observation and action spaces of the MDP: derived constants, the policy input
(:func:`encode_observation`) and the decoding of raw actions into LED mask, precoder W and
velocity wish (:func:`decode_action`; ``full``: the paper's W, ``structured``: per-user
SINR margins on matched-filter beams)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from vlc._backend import (  # torch imported on first use: the spaces' sizes need no torch
    is_torch,
    stable_argsort,
    torch,
)
from vlc.alloc.types import Allocation, Observation
from vlc.channel import led_directions
from vlc.dimming import hybrid_dimming, peak_swing_a
from vlc.env.beam import (
    BeamLimits,
    clean_gains_torch,
    common_beam_torch,
    led_votes_torch,
    margin_factor,
)
from vlc.env.orbit import (
    ORBIT_DIMS,
    OrbitBase,
    margin_factor_db,
    margin_floor_db,
    orbit_base,
    orbit_parameters,
    orbit_velocity_torch,
)
from vlc.params import SystemParams
from vlc.power import propulsion_power_w

ActionMode = Literal["full", "structured", "common-beam", "orbit-residual"]
ACTION_MODES = ("full", "structured", "common-beam", "orbit-residual")
_CSI_FLOOR = 1e-10  # floor of the SNR feature (h = 0 maps to log10(1e-10) = -10)


@dataclass(frozen=True)
class EnvConstants:
    """Numbers derived once from the parameters (dimming, scales, limits)."""

    params: SystemParams
    n_leds: int
    n_users: int
    n_active: int  # N_a
    i_dc_a: float  # I_DC
    swing_a: float  # C3 bound on sum_k |w_nk|
    p_ref_w: float  # reward scale: max propulsion over [0, V_max] + P_max
    p_lo_w: float  # reward offset: least P_tot any slot can have (min propulsion + DC bias + circuit)
    snr_scale: float  # (R_pd eta_eo swing)^2 / sigma^2: SNR of a unit gain at full swing
    sinr_min: float  # SINR at which a user's rate is R_min (rate model inverted)
    noise_amp2: float  # sigma^2 / (R_pd eta_eo)^2 [A^2]: noise referred to the LED drive current
    home_m: tuple[float, float, float]
    lo_m: tuple[float, float, float]  # box minus margin
    hi_m: tuple[float, float, float]
    half_extent_m: tuple[float, float, float]
    led_dirs: np.ndarray = field(repr=False)
    beam: BeamLimits = field(repr=False)  # the common-beam split's limits (vlc/env/beam.py)
    has_field: bool = False  # field conditions (params.field_ranges): the wind estimate is observed
    orbit: OrbitBase = field(default_factory=OrbitBase)  # the orbit-residual action's base circle
    margin_floor_db: float = -3.0  # the orbit-residual margin at a = -1 (vlc/env/orbit.py)

    @classmethod
    def from_params(cls, params: SystemParams) -> EnvConstants:
        n, k = params.led.n_leds, params.comm.n_users
        n_a, i_dc = hybrid_dimming(params.led.dimming_eta, n, params.led)
        swing = float(peak_swing_a(i_dc, params.led))
        fl = params.flight
        v_grid = np.linspace(0.0, fl.v_max_m_s, 2001)
        p_prop = propulsion_power_w(v_grid, params.rotor)
        p_prop_lo = p_prop
        if params.field_ranges is not None:  # the field's power curves (docs/field.md, reward)
            p_prop, p_prop_lo = field_power_envelope(params)
        p_ref = float(np.max(p_prop)) + params.comm.p_max_w
        led, comm = params.led, params.comm
        p_lo = (float(np.min(p_prop_lo)) + led.v_led_v * led.phi_conv * int(n_a) * float(i_dc)
                + comm.p_cir_fixed_w + comm.p_cir_per_led_w * int(n_a))
        o = params.optics
        snr_scale = (o.responsivity_a_per_w * o.eo_efficiency_w_per_a * swing) ** 2 / params.comm.noise_var_a2
        r_min = params.comm.r_min_bit_s_hz
        if params.comm.rate_model == "shannon":
            sinr_min = 2.0**r_min - 1.0
        else:  # imdd: R = 0.5 log2(1 + e SINR / (2 pi))
            sinr_min = (4.0**r_min - 1.0) * 2.0 * np.pi / np.e
        noise_amp2 = params.comm.noise_var_a2 / (o.responsivity_a_per_w * o.eo_efficiency_w_per_a) ** 2
        lo = tuple(float(a) + fl.box_margin_m for a in fl.box_min_m)
        hi = tuple(float(a) - fl.box_margin_m for a in fl.box_max_m)
        half = tuple(0.5 * (float(b) - float(a)) for a, b in zip(fl.box_min_m, fl.box_max_m, strict=True))
        return cls(params=params, n_leds=n, n_users=k, n_active=int(n_a), i_dc_a=float(i_dc),
                   swing_a=swing, p_ref_w=p_ref, p_lo_w=min(p_lo, p_ref), snr_scale=float(snr_scale),
                   sinr_min=float(sinr_min), noise_amp2=float(noise_amp2),
                   home_m=tuple(float(x) for x in fl.home_m), lo_m=lo, hi_m=hi,  # type: ignore[arg-type]
                   half_extent_m=half, led_dirs=led_directions(n, o.led_tilt_deg),  # type: ignore[arg-type]
                   beam=BeamLimits.from_params(params, int(n_a), float(i_dc), swing),
                   has_field=params.field_ranges is not None, orbit=orbit_base(params),
                   margin_floor_db=margin_floor_db(params))


def field_power_envelope(params: SystemParams) -> tuple[np.ndarray, np.ndarray]:
    """(highest, lowest) propulsion power curves of the field profile on an airspeed grid,
    for the reward's scale (vlc/env/reward.py): the heaviest, most draggy airframe hovering
    in the strongest steady wind (airspeed up to wind_max) and the lightest, cleanest one
    anywhere up to V_max + wind_max. Feasible slots above the first score -1 (clamped)."""
    from vlc.field import G_M_S2, propulsion_power_field_w

    fr = params.field_ranges
    assert fr is not None
    w_lo, w_hi = params.rotor.aircraft_weight_n, params.rotor.aircraft_weight_n + fr.payload_max_kg * G_M_S2
    hi = propulsion_power_field_w(np.linspace(0.0, max(fr.wind_max_m_s, params.flight.v_max_m_s), 2001),
                                  w_hi, fr.drag_area_m2[1], params.rotor)
    lo = propulsion_power_field_w(np.linspace(0.0, params.flight.v_max_m_s + fr.wind_max_m_s, 2001),
                                  w_lo, fr.drag_area_m2[0], params.rotor)
    return hi, lo


def receiver_feedback(rates: Any, c: EnvConstants) -> Any:
    """What the receivers report of a slot [..., K]: each user's SINR over the R_min target
    in tens of dB, log10(SINR / gamma) clipped to [-1, 2] (an unserved user -1), from its rate
    (the rate model inverted). numpy or torch. The allocator does not observe it; Meta-SAC's
    reward model predicts it on a recorded sortie (vlc/alloc/cavia.py ``feedback``), which is
    how the sortie's receiver noise (field-ambient) reaches the context."""
    shannon = c.params.comm.rate_model == "shannon"
    if is_torch(rates):
        q = (torch.exp2(rates) - 1.0) if shannon else (torch.exp2(2.0 * rates) - 1.0) * 2.0 * np.pi / np.e
        return torch.log10(q.clamp_min(1e-30) / c.sinr_min).clamp(-1.0, 2.0)
    r = np.asarray(rates, float)
    q = (np.exp2(r) - 1.0) if shannon else (np.exp2(2.0 * r) - 1.0) * 2.0 * np.pi / np.e
    return np.clip(np.log10(np.maximum(q, 1e-30) / c.sinr_min), -1.0, 2.0)


def observation_dim(params: SystemParams) -> int:
    """Size of the policy input: K N (CSI) + 3 K (users) + 3 + 3 + 1 + 1, plus 2 (the
    autopilot's wind estimate) with field conditions."""
    return params.comm.n_users * (params.led.n_leds + 3) + 8 + (2 if params.field_ranges is not None else 0)


def action_dim(params: SystemParams, action_mode: ActionMode = "full") -> int:
    """Size of the action: N (LED scores) + 3 (velocity) + N K (full W) or K (structured,
    common-beam); orbit-residual: N + 5 (orbit) + K."""
    _check_mode(action_mode)
    n, k = params.led.n_leds, params.comm.n_users
    if action_mode == "orbit-residual":
        return n + ORBIT_DIMS + k
    return n + 3 + (n * k if action_mode == "full" else k)


def _check_mode(action_mode: str) -> None:
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")


# ----------------------------------------------------------------------------- observation
WIND_SCALE_M_S = 10.0  # the wind estimate's feature scale


def encode_observation(h_hat: torch.Tensor, pos_m: torch.Tensor, vel_m_s: torch.Tensor,
                       slots_left: torch.Tensor, c: EnvConstants,
                       users_m: torch.Tensor | None = None,
                       wind_m_s: torch.Tensor | None = None) -> torch.Tensor:
    """Policy input [B, K (N + 3) + 8] from h_hat [B, K, N], pos/vel [B, 3], slots_left [B],
    user positions users_m [B, K, 3] (None: unknown, encoded as zeros).

    Features: log10 of the full-swing SNR of every gain, ``log10(snr_scale h^2)`` clipped to
    [-10, 10] and divided by 5 (row-major [K, N]); the users' positions relative to the UAV
    divided by the half box extent ([K, 3]); (q - home) / half box extent; v / V_max;
    slots_left / L; return slack |home - q| / (max(slots_left, 1) V_max tau), capped at 2;
    with field conditions (``c.has_field``) the autopilot's wind estimate [B, 2] / 10 m/s
    (None: unknown, encoded as no wind).
    """
    fl = c.params.flight
    b = h_hat.shape[0]
    snr = c.snr_scale * h_hat * h_hat
    f_csi = torch.log10(snr.clamp_min(_CSI_FLOOR)).clamp(-10.0, 10.0).reshape(b, -1) / 5.0
    home = torch.tensor(c.home_m, dtype=pos_m.dtype)
    half = torch.tensor(c.half_extent_m, dtype=pos_m.dtype)
    rel = (pos_m - home) / half
    if users_m is None:
        f_users = torch.zeros(b, 3 * c.n_users, dtype=pos_m.dtype)
    else:
        f_users = ((users_m.to(pos_m.dtype) - pos_m[:, None, :]) / half).reshape(b, -1)
    sl = slots_left.to(pos_m.dtype)
    dist = torch.linalg.vector_norm(home - pos_m, dim=-1)
    slack = (dist / (sl.clamp_min(1.0) * fl.v_max_m_s * fl.slot_s)).clamp_max(2.0)
    parts = [f_csi, f_users, rel, vel_m_s / fl.v_max_m_s, (sl / fl.n_slots)[:, None], slack[:, None]]
    if c.has_field:
        parts.append(torch.zeros(b, 2, dtype=pos_m.dtype) if wind_m_s is None
                     else wind_m_s.to(pos_m.dtype) / WIND_SCALE_M_S)
    return torch.cat(parts, -1)


def observation_vector(obs: Observation, params: SystemParams,
                       constants: EnvConstants | None = None) -> np.ndarray:
    """The policy input [K (N + 3) + 8] float32 for one :class:`Observation` (see
    :func:`encode_observation`); the same numbers the batched environment produces."""
    c = constants or EnvConstants.from_params(params)
    if obs.csi_hat.shape != (c.n_users, c.n_leds):
        raise ValueError(f"Observation.csi_hat has shape {obs.csi_hat.shape}, "
                         f"expected (K={c.n_users}, N={c.n_leds}) for these params")
    t = encode_observation(torch.as_tensor(np.asarray(obs.csi_hat, float))[None],
                           torch.as_tensor(np.asarray(obs.uav_pos_m, float))[None],
                           torch.as_tensor(np.asarray(obs.uav_vel_m_s, float))[None],
                           torch.tensor([float(obs.slots_left)]), c,
                           None if obs.user_pos_m is None else torch.as_tensor(np.asarray(obs.user_pos_m, float))[None],
                           None if obs.wind_estimate_m_s is None
                           else torch.as_tensor(np.asarray(obs.wind_estimate_m_s, float))[None])
    return t[0].numpy().astype(np.float32)


# ----------------------------------------------------------------------------- action
def decode_action(raw: torch.Tensor, h_hat: torch.Tensor, c: EnvConstants,
                  action_mode: ActionMode = "full", state: tuple[torch.Tensor, ...] | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Map raw actions [B, D] in [-1, 1] to (W [B, N, K] A, LED mask [B, N] 0/1,
    v_wish [B, 3] m/s, SIC order [B, K] or None).

    LEDs: the N_a largest scores glow (C9, C8 with the hybrid-dimming I_DC); rows of the
    others are zero. Velocity: ``raw * V_max`` with its norm clipped to V_max.

    ``full`` (the paper's action): W_nk = swing a_nk / max(1, sum_k |a_nk|), so every row
    satisfies C3 and the whole C3 set is reachable; the SIC order is left to the model
    (ascending effective gain on h_hat).

    ``structured`` (per-user power on beams fixed by the CSI): matched-filter beams
    b_k = A h_hat_k (max entry 1); users ordered by
    ascending beam gain (weak first); the K action entries are SINR margins
    ``10^((a_k + 1) / 2)`` (0 to 10 dB) over the SINR that gives R_min, turned into amplitudes
    by the closed-form SIC recursion from the strongest user down (on h_hat). W is scaled
    down as a whole when a row would exceed C3.

    ``common-beam`` (greedy's precoder on the policy's LEDs; the LED scores are residuals on
    greedy's normalised votes, score_n = a_n + v_n / max v): one beam over the active LEDs
    weighted by the users' votes, the K action entries SINR margins
    (:func:`vlc.env.beam.margin_factor`: 0 dB up to a_k = -0.9, then up to 10 dB at 1) over
    R_min's on the CSI error bound, strongest users admitted first within
    C2 and C3 (vlc/env/beam.py). At a = 0 for the scores and 0 dB it is greedy's allocation.

    ``orbit-residual`` (vlc/env/orbit.py): [N LED residuals, 5 orbit residuals, K margins in
    dB]; greedy's common beam on the LEDs, the velocity the orbit demonstrator's with the
    decoded circle. Needs ``state`` = (position [B, 3], node velocity [B, 3], slots left [B],
    users [B, K, 3]): the observation's (the decision state). At a = 0 it is the orbit's
    allocation.
    """
    raw = raw.clamp(-1.0, 1.0)
    b = raw.shape[0]
    n, k = c.n_leds, c.n_users
    scores = raw[:, :n]
    votes = h_clean = None
    if action_mode in ("common-beam", "orbit-residual"):  # residuals on greedy's votes (vlc/env/beam.py)
        h_clean = clean_gains_torch(h_hat.to(raw.dtype))
        votes = led_votes_torch(h_clean, clean=True)
        scores = scores + votes / votes.amax(-1, keepdim=True).clamp_min(torch.finfo(raw.dtype).tiny)
    # stable: ties (an LED no user sees, residual 0) go to the lower index, as numpy's argsort
    top = stable_argsort(-scores)[:, :c.n_active]
    mask = torch.zeros(b, n, dtype=raw.dtype).scatter_(-1, top, 1.0)
    if action_mode == "orbit-residual":
        if state is None:
            raise ValueError("the orbit-residual action needs the decision state (pos, vel, slots_left, users)")
        pos, vel, left, users = state
        radius, speed, climb, offset = orbit_parameters(raw[:, n:n + ORBIT_DIMS].to(pos.dtype), c.orbit, c.params)
        v_or = orbit_velocity_torch(pos, vel, left, users, radius, speed, climb, offset, c.params, c.orbit)
        gamma = c.sinr_min * margin_factor_db(raw[:, n + ORBIT_DIMS:], c.margin_floor_db)
        w, order = common_beam_torch(h_clean, mask, gamma, c.beam, c.n_active, votes, clean=True)
        return w * mask[:, :, None], mask, v_or.to(raw.dtype), order
    v = raw[:, n:n + 3] * c.params.flight.v_max_m_s
    vn = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    v = v * (c.params.flight.v_max_m_s / vn.clamp_min(c.params.flight.v_max_m_s))
    rest = raw[:, n + 3:]
    if action_mode == "full":
        a = rest.reshape(b, n, k)
        w = c.swing_a * a / a.abs().sum(-1, keepdim=True).clamp_min(1.0)
        return w * mask[:, :, None], mask, v, None
    if action_mode == "common-beam":
        w, order = common_beam_torch(h_clean, mask, c.sinr_min * margin_factor(rest), c.beam, c.n_active,
                                     votes, clean=True)
        return w * mask[:, :, None], mask, v, order
    if action_mode != "structured":
        _check_mode(action_mode)
    hm = h_hat.to(raw.dtype) * mask[:, None, :]  # [B, K, N], inactive LEDs zeroed
    # matched-filter beams (zero forcing was tried: the array's channels are too collinear,
    # ZF needed far more than the swing)
    beams = hm.transpose(1, 2).clamp_min(0.0)  # [B, N, K]
    beams = beams / beams.abs().amax(1, keepdim=True).clamp_min(1e-30)
    g = hm @ beams  # [B, K, K] g[k, i] = h_hat_k^T A b_i
    order = stable_argsort(torch.diagonal(g, dim1=-2, dim2=-1).abs())  # weak first
    gs = torch.take_along_dim(torch.take_along_dim(g, order[:, :, None], 1), order[:, None, :], 2)
    gamma = c.sinr_min * torch.pow(10.0, 0.5 * (rest + 1.0))  # [B, K] per user
    gamma_s = torch.take_along_dim(gamma, order, 1)
    diag2 = torch.diagonal(gs, dim1=-2, dim2=-1) ** 2
    p2 = torch.zeros(b, k, dtype=raw.dtype)
    for pos in range(k - 1, -1, -1):  # strongest first: it sees no interference
        interf = (gs[:, pos, pos + 1:] ** 2 * p2[:, pos + 1:]).sum(-1)
        need = gamma_s[:, pos] * (interf + c.noise_amp2) / diag2[:, pos].clamp_min(1e-300)
        p2[:, pos] = torch.where(diag2[:, pos] > 0, need, torch.zeros_like(need))
    amp = torch.zeros(b, k, dtype=raw.dtype).scatter_(1, order, p2.sqrt())
    amp = torch.nan_to_num(amp, nan=0.0, posinf=0.0)
    w = beams * amp[:, None, :]
    row = w.abs().sum(-1).amax(-1)  # [B]
    w = w * (c.swing_a / row.clamp_min(c.swing_a))[:, None, None]
    return w * mask[:, :, None], mask, v, order


def decision_state_of(obs: Observation, c: EnvConstants, dtype: torch.dtype | None = None
                      ) -> tuple[torch.Tensor, ...]:
    """The orbit-residual decoder's state (pos, vel, slots left, users) of one observation, [1, ...]."""
    dt = dtype or torch.float64
    users = obs.user_pos_m if obs.user_pos_m is not None else np.zeros((c.n_users, 3))
    return (torch.as_tensor(np.asarray(obs.uav_pos_m, float), dtype=dt)[None],
            torch.as_tensor(np.asarray(obs.uav_vel_m_s, float), dtype=dt)[None],
            torch.tensor([float(obs.slots_left)], dtype=dt),
            torch.as_tensor(np.asarray(users, float), dtype=dt)[None])


def allocation_from_action(raw: np.ndarray | torch.Tensor, obs: Observation, c: EnvConstants,
                           action_mode: ActionMode = "full", source: str = "") -> Allocation:
    """The :class:`Allocation` of one raw action [D] for observation ``obs``."""
    h = torch.as_tensor(np.asarray(obs.csi_hat, dtype=np.float32))[None]
    r = torch.as_tensor(raw, dtype=torch.float32).reshape(1, -1)
    w, mask, v, order = decode_action(r, h, c, action_mode, state=decision_state_of(obs, c))
    return Allocation(precoder_a=w[0].double().numpy(), led_mask=mask[0].numpy() > 0.5,
                      i_dc_a=c.i_dc_a, velocity_wish_m_s=v[0].double().numpy(),
                      sic_order=None if order is None else order[0].numpy(), source=source)
