"""The common-beam precoder with admission: greedy's steps 3-4 (vlc/alloc/baselines.py) for a
given LED mask and per-user SINR margins, in numpy for one slot (the companion's flight path,
no torch) and in torch for a batch (the training environment).

Rule. Every user splits one vote over the LEDs in proportion to its estimated gains,
v_n = sum_k h_kn / sum_n' h_kn'; the active LEDs are ranked by vote. Candidate beams
j = 1..N_a glow the j best-voted active LEDs with weights v_n (max entry 1). On a candidate,
the users are served strongest first (beam gain g_k = h_k^T b) with the smallest amplitudes
that meet their target SINR gamma_k on the CSI error bound:
p_k^2 = gamma_k (sum_{i stronger} p_i^2 + sigma^2 (1 + delta)^2 / (c g_k)^2), while
sum_k p_k stays within min(S, (P_max - P_fixed) / (V_LED zeta sum_n b_n)) (C3, C2). The
candidate serving the most users, then at the least LED power, is chosen; W = b p^T and the
SIC order is ascending g_k (weak user decoded first). Users that do not fit get no power:
admission control instead of scaling everyone below R_min.

With gamma_k = gamma (margin 0 dB) and greedy's own mask this is exactly greedy's precoder
(tests/vlc/test_beam.py). The ``common-beam`` action mode (vlc/env/spaces.py) takes the
margins (:func:`margin_factor`) and the LED scores from the policy, the scores as residuals
on the votes (score_n = a_n + v_n / max v): a = 0 glows greedy's LEDs, and a policy can
still turn any LED on or off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

_EPS = 1e-300
MARGIN_FLOOR_RAW = -0.9  # raw margin entries at or below this are 0 dB (greedy's targets)


def margin_factor(a: Any) -> Any:
    """SINR margin factor 10^clip((a + 0.9) / 1.9, 0, 1) of raw entries a in [-1, 1]:
    0 dB for a <= -0.9 (a demonstrator's 0 dB is reachable by a tanh policy), 10 dB at a = 1.
    numpy or torch in, the same kind out."""
    x = (a - MARGIN_FLOOR_RAW) / (1.0 - MARGIN_FLOOR_RAW)
    if isinstance(a, np.ndarray):
        return np.power(10.0, np.clip(x, 0.0, 1.0))
    return 10.0 ** x.clamp(0.0, 1.0)


@dataclass(frozen=True)
class BeamLimits:
    """What the split needs besides the gains: the robust noise sigma^2 (1 + delta)^2 / c^2
    referred to the drive current [A^2], the C3 swing S [A], the C2 headroom
    P_max - P_fixed [W] and the LED power per A of sum_k p_k per unit beam weight [W/A]."""

    noise_robust_a2: float
    swing_a: float
    headroom_w: float
    w_per_amp: float

    @classmethod
    def from_params(cls, params: Any, n_active: int, i_dc_a: float, swing_a: float) -> BeamLimits:
        from vlc.power import circuit_power_w

        led, comm, o = params.led, params.comm, params.optics
        p_fixed = led.v_led_v * led.phi_conv * n_active * i_dc_a + circuit_power_w(n_active, comm)
        noise = comm.noise_var_a2 / (o.responsivity_a_per_w * o.eo_efficiency_w_per_a) ** 2
        return cls(noise_robust_a2=float(noise * (1.0 + o.csi_error_rel) ** 2), swing_a=float(swing_a),
                   headroom_w=float(max(comm.p_max_w - p_fixed, 0.0)), w_per_amp=float(led.v_led_v * led.zeta_amp))


def led_votes_np(h_hat: np.ndarray) -> np.ndarray:
    """The users' LED votes v_n = sum_k h_kn / sum_n' h_kn' [N] of estimates h_hat [K, N]
    (non-finite and negative entries count as 0)."""
    h = np.maximum(np.nan_to_num(np.asarray(h_hat, float), nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    return (h / np.maximum(h.sum(axis=1, keepdims=True), _EPS)).sum(axis=0)


def led_votes_torch(h_hat: Any, *, clean: bool = False) -> Any:
    """Batched :func:`led_votes_np`: h_hat [B, K, N] -> [B, N] (``clean``: h_hat is already
    :func:`clean_gains_torch`'s output)."""
    return _votes_of_clean(h_hat if clean else clean_gains_torch(h_hat))


def clean_gains_torch(h_hat: Any) -> Any:
    """h_hat [B, K, N] with non-finite and negative entries set to 0 (what the votes and the
    split read)."""
    import torch

    return torch.nan_to_num(h_hat, nan=0.0, posinf=0.0, neginf=0.0).clamp_min_(0.0)


def _votes_of_clean(h: Any) -> Any:
    import torch

    return (h / h.sum(-1, keepdim=True).clamp_min(torch.finfo(h.dtype).tiny)).sum(1)


def common_beam_np(h_hat: np.ndarray, mask: np.ndarray, gamma: np.ndarray, lim: BeamLimits,
                   votes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Precoder W [N, K] A and SIC order [K] for one slot: estimates h_hat [K, N], active
    LEDs ``mask`` [N] bool, per-user target SINRs ``gamma`` [K]; ``votes`` [N] when the
    caller has them already (:func:`led_votes_np` of h_hat)."""
    h = np.maximum(np.nan_to_num(np.asarray(h_hat, float), nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    n_users, n_leds = h.shape
    if votes is None:
        votes = led_votes_np(h)
    mask = np.asarray(mask, bool)
    rank = np.argsort(np.where(mask, -votes, np.inf), kind="stable")[: int(mask.sum())]
    n_cand = len(rank)
    if n_cand == 0 or n_users == 0:
        return np.zeros((n_leds, n_users)), np.arange(n_users, dtype=np.int64)
    beams = np.zeros((n_cand, n_leds))
    for j in range(n_cand):
        beams[j, rank[: j + 1]] = np.maximum(votes[rank[: j + 1]], _EPS)
    beams /= beams.max(axis=1, keepdims=True)
    gains = h @ beams.T  # [K, J]
    order_desc = np.argsort(-gains, axis=0, kind="stable")
    g_sorted = np.take_along_axis(gains, order_desc, axis=0)
    gam = np.asarray(gamma, float)[order_desc]  # [K, J] targets in each candidate's order
    with np.errstate(divide="ignore"):
        n_eff = np.where(g_sorted > 0.0, lim.noise_robust_a2 / g_sorted**2, np.inf)
    amp_sorted = np.zeros_like(g_sorted)
    acc = np.zeros(n_cand)
    for i in range(n_users):
        pk2 = gam[i] * (acc + n_eff[i])
        amp_sorted[i] = np.sqrt(pk2)
        acc = acc + pk2
    l1 = np.cumsum(amp_sorted, axis=0)
    per_amp = lim.w_per_amp * beams.sum(axis=1)  # [J] W per A
    limit = np.minimum(lim.swing_a, lim.headroom_w / np.maximum(per_amp, _EPS))
    served = (np.isfinite(l1) & (l1 <= limit[None, :])).sum(axis=0)
    cost = np.where(served > 0, per_amp * np.take_along_axis(
        l1, np.maximum(served - 1, 0)[None, :], axis=0)[0], 0.0)
    best = int(np.lexsort((cost, -served))[0])
    m = int(served[best])
    amp = np.zeros(n_users)
    amp[order_desc[:m, best]] = amp_sorted[:m, best]
    return np.outer(beams[best], amp), order_desc[::-1, best].astype(np.int64)


def common_beam_torch(h_hat: Any, mask: Any, gamma: Any, lim: BeamLimits, n_active: int,
                      votes: Any = None, *, clean: bool = False) -> tuple[Any, Any]:
    """Batched :func:`common_beam_np`: h_hat [B, K, N], mask [B, N] 0/1 with ``n_active``
    ones, gamma [B, K], optionally the votes [B, N] -> (W [B, N, K], SIC order [B, K]).
    ``clean``: h_hat is already :func:`clean_gains_torch`'s output (skips that pass).

    The same rule with less work: candidate j's beam gain is the running sum over the j best
    voted active LEDs of h_kn v_n, over the top vote (the largest entry of every candidate
    beam), so no [B, J, N] beams and no matrix product are formed; the users are ranked per
    candidate once (:func:`vlc._backend.stable_argsort`), and the admission recursion stops
    once no candidate admits the next user (later users are never admitted)."""
    import torch

    from vlc._backend import stable_argsort, stable_sort

    h = h_hat if clean else clean_gains_torch(h_hat)
    b, k, n = h.shape
    dt = h.dtype
    eps = torch.finfo(dt).tiny  # 1e-300 is 0 in float32
    if votes is None:
        votes = _votes_of_clean(h)  # [B, N]
    on = mask > 0.5
    n_cand = n_active
    key = torch.where(on, -votes, torch.full_like(votes, float("inf")))
    rank = stable_argsort(key)[:, :n_cand]  # [B, J] the active LEDs, best vote first
    zero = torch.zeros((), dtype=dt)
    v_r = torch.where(torch.gather(on, 1, rank), torch.gather(votes, 1, rank).clamp_min(eps), zero)
    v_top = v_r[:, :1].clamp_min(eps)  # [B, 1] the largest entry of every candidate beam
    # [B, J, K]: candidate j's gain of user k, sum_{i <= j} h_{k, rank_i} v_{rank_i} / v_top
    h_r = torch.gather(h.transpose(1, 2), 1, rank[:, :, None].expand(b, n_cand, k))
    gains = torch.cumsum(h_r * v_r[:, :, None], 1) / v_top[:, :, None]
    per_amp = lim.w_per_amp * (torch.cumsum(v_r, 1) / v_top)  # [B, J] W per A
    limit = (lim.headroom_w / per_amp.clamp_min(eps)).clamp_max(lim.swing_a)  # [B, J]
    g_sorted, order_desc = stable_sort(gains, descending=True)  # [B, J, K] strongest first
    gam = gamma.to(dt)
    inf = torch.full((), float("inf"), dtype=dt)
    # strongest first: p_i^2 = gamma_i (sum of the stronger p^2 + noise / g_i^2); user i is
    # admitted while the running sum of amplitudes stays within the limit (C2, C3)
    acc = torch.zeros(b, n_cand, dtype=dt)
    l1 = torch.zeros(b, n_cand, dtype=dt)
    last = torch.zeros(b, n_cand, dtype=dt)
    served = torch.zeros(b, n_cand, dtype=torch.int64)
    alive = torch.ones(b, n_cand, dtype=torch.bool)
    amps = []
    for i in range(k):
        idx = order_desc[:, :, i]
        g_i = g_sorted[:, :, i]
        n_eff = torch.where(g_i > 0.0, lim.noise_robust_a2 / g_i.clamp_min(eps) ** 2, inf)
        pk2 = torch.gather(gam, 1, idx) * (acc + n_eff)
        a_i = pk2.sqrt()
        amps.append(a_i)
        acc = acc + pk2
        l1 = l1 + a_i
        alive = alive & torch.isfinite(l1) & (l1 <= limit)
        served += alive
        last = torch.where(alive, l1, last)
        if not bool(alive.any()):
            break  # no candidate admits user i: none admits a weaker one
    cost = torch.where(served > 0, per_amp * last, zero)
    # most served, then least cost, then the first candidate (np.lexsort's order)
    best_served = served.amax(-1, keepdim=True)
    cost_key = torch.where(served == best_served, cost, inf)
    best = torch.argmin(cost_key, dim=-1)  # first minimum
    m = torch.gather(served, 1, best[:, None])[:, 0]  # [B]
    od = torch.gather(order_desc, 1, best[:, None, None].expand(b, 1, k))[:, 0]  # [B, K]
    am = torch.stack(amps, 2)
    am = torch.gather(am, 1, best[:, None, None].expand(b, 1, am.shape[2]))[:, 0]  # [B, I]
    am = torch.where(torch.arange(am.shape[1])[None, :] < m[:, None], am, zero)
    amp = torch.zeros(b, k, dtype=dt).scatter_(1, od[:, :am.shape[1]], am)
    # the chosen beam: the best + 1 first ranked LEDs, weights v_n / v_top
    wts = torch.where(torch.arange(n_cand)[None, :] <= best[:, None], v_r / v_top, zero)
    beam = torch.zeros(b, n, dtype=dt).scatter_(1, rank, wts)
    return beam[:, :, None] * amp[:, None, :], od.flip(1)
