"""One slot of the UAV-MIMO-VLC system: rates, powers, energy efficiency, constraint violations.

:func:`evaluate_slot` scores a decision (precoder W, LED mask a, DC bias I_DC, motion) on
the true channel, ordering SIC on the estimate (DESIGN 3.3). It is the inner loop of RL
training, so the torch path is fully vectorised (no Python loop over batch, K or N) and
``validate=False`` skips the argument checks.

Violations (``SlotMetrics.violation[..., j]`` for C_{j+1}) are >= 0, 0 when the constraint
holds, and normalised so that they are comparable across constraints:

- C1 mean_k max(0, 1 - R_k / R_min)                     (0 when R_min = 0)
- C2 max(0, P_led + P_cir - P_max) / P_max              (transmit power only, E6)
- C3 sum_n a_n max(0, sum_k |w_nk| - swing) / (I_h - I_l)
- C4 |q_next - q - v tau| / (V_max tau)                 (needs pos_m, next_pos_m, vel_m_s)
- C5 sum_axes max(0, q_min - q, q - q_max) / (q_max - q_min)           (needs pos_m)
- C6 max(0, |v - v_prev| - a_max tau) / (a_max tau)     (needs vel_m_s, prev_vel_m_s)
- C7 max(0, |v| - V_max) / V_max                        (needs vel_m_s)
- C8 |eta_served - eta| / eta, eta_served = N_a (I_DC - I_l) / (N (I_0 - I_l))
- C9 mean_n min(|a_n|, |1 - a_n|) (0 for a 0/1 mask)

``feasible`` is every violation <= :data:`FEASIBILITY_TOL` (solver and float rounding).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vlc import noma
from vlc._backend import all_finite, is_torch, shape_of, summary, torch, xp_of
from vlc.dimming import dimming_level, peak_swing_a
from vlc.params import SystemParams
from vlc.power import circuit_power_w, led_power_w, propulsion_power_w

__all__ = ["CONSTRAINTS", "FEASIBILITY_TOL", "SlotMetrics", "evaluate_slot"]

CONSTRAINTS = ("C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")
FEASIBILITY_TOL = 1e-6


@dataclass(frozen=True)
class SlotMetrics:
    """Metrics of one slot (numpy arrays or torch tensors, batch-first).

    rates_bit_s_hz [..., K]; sum_rate_bit_s_hz, p_led_w, p_cir_w, p_prop_w, p_tot_w [...] W;
    ee_bit_j_hz [...] = sum rate / P_tot (bit/J/Hz); violation [..., 9] (C1..C9, see module
    docstring); feasible [...] bool; n_active [...] number of glowing LEDs.
    """

    rates_bit_s_hz: Any
    sum_rate_bit_s_hz: Any
    p_led_w: Any
    p_cir_w: Any
    p_prop_w: Any
    p_tot_w: Any
    ee_bit_j_hz: Any
    violation: Any
    feasible: Any
    n_active: Any

    @property
    def p_tx_w(self) -> Any:
        """Transmit-side power P_led + P_cir [W], the quantity C2 bounds (E6)."""
        return self.p_led_w + self.p_cir_w


def _norm(x: Any) -> Any:
    if is_torch(x):
        return torch.linalg.vector_norm(x, dim=-1)
    return np.linalg.norm(x, axis=-1)


def _relu(x: Any) -> Any:
    if is_torch(x):
        return torch.clamp(x, min=0.0)
    return np.maximum(x, 0.0)


def _validate_slot(h_true: Any, h_hat: Any, i_dc_a: Any, params: SystemParams, kw: dict[str, Any]) -> None:
    if shape_of(h_hat) != shape_of(h_true):
        raise ValueError(f"h_hat must have the shape of h_true {shape_of(h_true)}, got {shape_of(h_hat)}")
    if not all_finite(h_hat):
        raise ValueError(f"h_hat has non-finite values ({summary(h_hat)})")
    n = shape_of(h_true)[-1]
    if n != params.led.n_leds:
        raise ValueError(f"h_true has N={n} LEDs but params.led.n_leds={params.led.n_leds}")
    if not all_finite(i_dc_a):
        raise ValueError(f"i_dc_a has non-finite values ({summary(i_dc_a)})")
    for name, v in kw.items():
        if v is None:
            continue
        s = shape_of(v)
        if name == "speed_m_s":
            if not all_finite(v) or bool((np.asarray(v.cpu() if is_torch(v) else v) < 0).any()):
                raise ValueError(f"speed_m_s must be finite and >= 0, got {summary(v)}")
            continue
        if len(s) < 1 or s[-1] != 3:
            raise ValueError(f"{name} must have shape [..., 3], got shape {s}")
        if not all_finite(v):
            raise ValueError(f"{name} has non-finite values ({summary(v)})")


def evaluate_slot(h_true: Any, h_hat: Any, precoder_a: Any, led_mask: Any, i_dc_a: Any,
                  params: SystemParams, *, speed_m_s: Any = None, pos_m: Any = None,
                  vel_m_s: Any = None, prev_vel_m_s: Any = None, next_pos_m: Any = None,
                  order: Any = None, p_prop_w: Any = None, noise_rel: Any = None,
                  validate: bool = True) -> SlotMetrics:
    """Score one slot's decision.

    h_true, h_hat: [..., K, N] true and estimated gains; precoder_a: [..., N, K] A;
    led_mask: [..., N] 0/1 or bool; i_dc_a: float or [...] A.
    speed_m_s: [...] horizontal speed for the propulsion power; when None it is the
    horizontal norm of ``vel_m_s`` (0 without it). pos_m, next_pos_m, vel_m_s,
    prev_vel_m_s: [..., 3] ENU, used for C4-C7 when given (0 otherwise).
    order: [..., K] SIC order to use instead of sorting on h_hat (e.g. the oracle's).
    p_prop_w: [...] the slot's propulsion power when the caller has it (the field profile's
    airspeed in wind, vlc/field.py), instead of Zeng's P(speed) with ``params.rotor``.
    noise_rel: [...] the receivers' noise variance relative to ``comm.noise_var_a2`` (the
    field profile's ambient light, vlc/field.py); None is 1.
    """
    kw = {"speed_m_s": speed_m_s, "pos_m": pos_m, "vel_m_s": vel_m_s,
          "prev_vel_m_s": prev_vel_m_s, "next_pos_m": next_pos_m}
    if validate:
        _validate_slot(h_true, h_hat, i_dc_a, params, kw)
    torch_mode = any(is_torch(a) for a in (h_true, h_hat, precoder_a, led_mask))
    if torch_mode:
        ref = next(a for a in (h_true, h_hat, precoder_a, led_mask) if is_torch(a) and a.is_floating_point())
        dt, dev = ref.dtype, ref.device

        def cv(x: Any) -> Any:
            return x if x is None else torch.as_tensor(x, dtype=dt, device=dev)
    else:
        def cv(x: Any) -> Any:
            return x if x is None else np.asarray(x, dtype=float)
    h_true, h_hat, precoder_a, i_dc_a = cv(h_true), cv(h_hat), cv(precoder_a), cv(i_dc_a)
    mask = cv(led_mask)
    led, comm, flight = params.led, params.comm, params.flight
    xp = xp_of(h_true)

    r = noma.rates(h_true, precoder_a, mask, comm, params.optics, order=order, h_hat=h_hat,
                   validate=validate, noise_rel=cv(noise_rel))
    sum_rate = r.sum(-1)
    n_active = mask.sum(-1)
    p_led = led_power_w(precoder_a, mask, i_dc_a, led)
    p_cir = circuit_power_w(n_active, comm)
    if speed_m_s is None:
        v = cv(vel_m_s)
        speed = _norm(v[..., :2]) if v is not None else xp.zeros_like(sum_rate)
    else:
        speed = cv(speed_m_s)
    p_prop = propulsion_power_w(speed, params.rotor) if p_prop_w is None else cv(p_prop_w)
    p_tot = p_led + p_cir + p_prop
    ee = sum_rate / p_tot

    zero = xp.zeros_like(sum_rate)
    # C1
    if comm.r_min_bit_s_hz > 0:
        c1 = _relu(1.0 - r / comm.r_min_bit_s_hz).mean(-1)
    else:
        c1 = zero
    # C2
    c2 = _relu(p_led + p_cir - comm.p_max_w) / comm.p_max_w
    # C3
    swing = peak_swing_a(i_dc_a, led)
    row = precoder_a.abs().sum(-1) if torch_mode else np.abs(precoder_a).sum(-1)  # [..., N]
    swing_b = swing[..., None] if shape_of(swing) else swing
    c3 = (mask * _relu(row - swing_b)).sum(-1) / (led.i_high_a - led.i_low_a)
    # C4-C7
    pos, nxt, vel, pvel = cv(pos_m), cv(next_pos_m), cv(vel_m_s), cv(prev_vel_m_s)
    tau = flight.slot_s
    if pos is not None and nxt is not None and vel is not None:
        c4 = _norm(nxt - pos - vel * tau) / (flight.v_max_m_s * tau)
    else:
        c4 = zero
    if pos is not None:
        lo = cv(flight.box_min_m)
        hi = cv(flight.box_max_m)
        c5 = (_relu(xp.maximum(lo - pos, pos - hi)) / (hi - lo)).sum(-1)
    else:
        c5 = zero
    if vel is not None and pvel is not None:
        c6 = _relu(_norm(vel - pvel) - flight.a_max_m_s2 * tau) / (flight.a_max_m_s2 * tau)
    else:
        c6 = zero
    c7 = _relu(_norm(vel) - flight.v_max_m_s) / flight.v_max_m_s if vel is not None else zero
    # C8, C9
    eta = led.dimming_eta
    served = dimming_level(n_active, i_dc_a, led.n_leds, led)
    c8 = (served - eta).abs() / eta if torch_mode else np.abs(served - eta) / eta
    if torch_mode:
        c9 = torch.minimum(mask.abs(), (1.0 - mask).abs()).mean(-1)
    else:
        c9 = np.minimum(np.abs(mask), np.abs(1.0 - mask)).mean(-1)

    parts = [c1, c2, c3, c4, c5, c6, c7, c8, c9]
    shape = tuple(sum_rate.shape)
    if torch_mode:
        viol: Any = torch.stack([torch.broadcast_to(torch.as_tensor(c, dtype=dt, device=dev), shape)
                            for c in parts], dim=-1)
    else:
        viol = np.empty((*shape, len(parts)))
        for j, c in enumerate(parts):
            viol[..., j] = c
    feasible = (viol <= FEASIBILITY_TOL).all(-1)
    return SlotMetrics(
        rates_bit_s_hz=r, sum_rate_bit_s_hz=sum_rate, p_led_w=p_led, p_cir_w=p_cir,
        p_prop_w=p_prop, p_tot_w=p_tot, ee_bit_j_hz=ee, violation=viol, feasible=feasible,
        n_active=n_active,
    )
