"""Power-domain NOMA with SIC (DESIGN 3.3, paper eq. (1)).

With the selection A = diag(a) and precoder W = [w_1 .. w_K] (amperes), the received
signal amplitude of stream i at user k is R_pd eta_eo h_k^T A w_i (amperes). Users are
ordered by ascending effective gain g_k = (h_hat_k^T A w_k)^2 (the transmitter's view,
on the estimate); a user treats the streams of users after it as interference:

    SINR_k = c (h_k^T A w_k)^2 / (c sum_{i after k} (h_k^T A w_i)^2 + sigma^2),
    c = (R_pd eta_eo)^2,

scored on the true channel. ``rate_model`` ``shannon``: log2(1 + SINR); ``imdd``:
0.5 log2(1 + e SINR / (2 pi)) (amplitude-constrained IM/DD bound). With
``CommParams.sic_check`` a user's rate is the minimum over the users that must decode its
stream (itself and every user after it), where user j decodes stream k against the
streams after k.

Vectorised: no Python loop over batch, K or N. The interference sums are a masked
reduction (or, for the decodability check, a masked matrix product) over the [K, K]
matrix of cross gains.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vlc._backend import all_finite, is_torch, shape_of, summary, torch, xp_of
from vlc.params import CommParams, OpticsParams

__all__ = ["cross_gains", "rates", "sic_order", "sinr", "sinr_target"]

_IMDD_FACTOR = math.e / (2.0 * math.pi)


def _validate(h: Any, precoder_a: Any, led_mask: Any, hname: str = "h") -> None:
    sh, sw, sm = shape_of(h), shape_of(precoder_a), shape_of(led_mask)
    if len(sh) < 2:
        raise ValueError(f"{hname} must have shape [..., K, N], got shape {sh}")
    k, n = sh[-2], sh[-1]
    if len(sw) < 2 or sw[-2:] != (n, k):
        raise ValueError(f"precoder_a must have shape [..., N={n}, K={k}], got shape {sw}")
    if len(sm) < 1 or sm[-1] != n:
        raise ValueError(f"led_mask must have shape [..., N={n}], got shape {sm}")
    try:
        np.broadcast_shapes(sh[:-2], sw[:-2], sm[:-1])
    except ValueError:
        raise ValueError(
            f"batch shapes do not broadcast: {hname} {sh[:-2]}, precoder_a {sw[:-2]}, led_mask {sm[:-1]}"
        ) from None
    for name, a in ((hname, h), ("precoder_a", precoder_a), ("led_mask", led_mask)):
        if not all_finite(a):
            raise ValueError(f"{name} has non-finite values ({summary(a)})")


def _masked_precoder(precoder_a: Any, led_mask: Any) -> Any:
    if is_torch(precoder_a) or is_torch(led_mask):
        w = torch.as_tensor(precoder_a)
        m = torch.as_tensor(led_mask, device=w.device).to(w.dtype)
        return w * m[..., :, None]
    return np.asarray(precoder_a, dtype=float) * np.asarray(led_mask, dtype=float)[..., :, None]


def cross_gains(h: Any, precoder_a: Any, led_mask: Any) -> Any:
    """S[..., k, i] = h_k^T A w_i [A per unit responsivity], shape [..., K, K]."""
    return h @ _masked_precoder(precoder_a, led_mask)


def sic_order(h_hat: Any, precoder_a: Any, led_mask: Any, *, validate: bool = True) -> Any:
    """SIC decoding order, [..., K] integer user indices, ascending g_k = (h_hat_k^T A w_k)^2.

    order[..., p] is the user decoded at position p (p = 0: weakest). Ties keep index order.
    """
    if validate:
        _validate(h_hat, precoder_a, led_mask, "h_hat")
    w = _masked_precoder(precoder_a, led_mask)
    if not is_torch(w):
        h_hat = np.asarray(h_hat, dtype=float)
    g = _diag_gain(h_hat, w)
    if is_torch(g):
        return torch.argsort(g * g, dim=-1, stable=True)
    return np.argsort(g * g, axis=-1, kind="stable")


def _check_order(order: Any, k: int) -> None:
    so = shape_of(order)
    if len(so) < 1 or so[-1] != k:
        raise ValueError(f"order must have shape [..., K={k}], got shape {so}")
    srt = np.sort(np.asarray(order.cpu() if is_torch(order) else order), axis=-1)
    if not np.array_equal(srt, np.broadcast_to(np.arange(k), srt.shape)):
        raise ValueError(f"order must be a permutation of 0..{k - 1} along the last axis ({summary(order)})")


def _diag_gain(h: Any, w: Any) -> Any:
    """h_k^T A w_k for every k, [..., K] (without forming the [K, K] matrix)."""
    if is_torch(h):  # K N products, where the matrix product would take K K N
        return (h * w.transpose(-1, -2)).sum(-1)
    return np.einsum("...kn,...nk->...k", h, w)


def _stable_positions(key: Any) -> Any:
    """Decoding position of every user [..., K] (torch): the rank of ``key`` ascending, ties
    by index, i.e. the inverse of ``argsort(key, stable=True)``, by counting (K^2
    comparisons, no sort: a CPU sort of short rows costs more)."""
    k = key.shape[-1]
    idx = torch.arange(k, device=key.device)
    lower = key[..., None, :] < key[..., :, None]  # [..., i, j]: key_j < key_i
    tie = (key[..., None, :] == key[..., :, None]) & (idx[None, :] < idx[:, None])
    return (lower | tie).sum(-1)


def sinr(h_true: Any, precoder_a: Any, led_mask: Any, comm: CommParams, optics: OpticsParams,
         order: Any = None, h_hat: Any = None, *, validate: bool = True, noise_rel: Any = None) -> Any:
    """Per-user SINR [..., K] (linear), see the module docstring; ``sic_check`` honoured.

    ``noise_rel`` [...] (or a number): the receivers' noise variance of this slot relative to
    ``comm.noise_var_a2`` (the field profile's ambient light, vlc/field.py); None is 1.

    numpy, and torch with ``sic_check``: users are first permuted into decoding order, so
    that "the streams after user k" is the fixed strict upper triangle of the sorted [K, K]
    cross-gain matrix; the result is scattered back to user indices. torch without
    ``sic_check``: the same sums in user index, the streams after user k selected by the
    users' decoding positions (:func:`_sinr_by_position`; no gather, no sort).
    """
    if validate:
        _validate(h_true, precoder_a, led_mask, "h_true")
        if h_hat is not None and shape_of(h_hat) != shape_of(h_true):
            raise ValueError(f"h_hat must have the shape of h_true {shape_of(h_true)}, got {shape_of(h_hat)}")
    w = _masked_precoder(precoder_a, led_mask)
    tm = is_torch(w)
    if not tm:
        h_true = np.asarray(h_true, dtype=float)
    by_position = tm and not comm.sic_check
    pos = None
    if order is None:
        g = _diag_gain(h_true if h_hat is None else h_hat, w)
        if by_position:
            pos = _stable_positions(g * g)
        else:
            order = torch.argsort(g * g, dim=-1, stable=True) if tm else np.argsort(g * g, axis=-1, kind="stable")
    else:
        if validate:
            _check_order(order, shape_of(h_true)[-2])
        if tm:
            order = torch.as_tensor(order, device=w.device).long()
        else:
            order = np.asarray(order)
    c = (optics.responsivity_a_per_w * optics.eo_efficiency_w_per_a) ** 2
    # work in units of the noise: s = sqrt(c) h^T w / sigma, so s^2 is an SNR (this also keeps
    # float32 squares of ~1e-9 A amplitudes out of the denormal range)
    amp: Any = math.sqrt(c / comm.noise_var_a2)
    if noise_rel is not None:  # sigma'^2 = noise_rel sigma^2: the amplitudes in units of sigma'
        rel = torch.as_tensor(noise_rel, dtype=w.dtype, device=w.device) if tm else np.asarray(noise_rel, dtype=float)
        amp = amp / rel**0.5
        if rel.ndim:  # per element of the batch: over the [K, N] x [N, K] product
            amp = amp[..., None, None]
    noise = 1.0
    k = shape_of(h_true)[-2]
    if by_position:
        if pos is None:  # the inverse permutation of the given order
            pos = torch.empty_like(order).scatter_(
                -1, order, torch.arange(k, device=order.device).expand(*order.shape[:-1], k))
        return _sinr_by_position(h_true, w, amp, pos)
    if tm:
        batch = torch.broadcast_shapes(h_true.shape[:-2], w.shape[:-2], order.shape[:-1])
        hb = h_true.expand(*batch, *h_true.shape[-2:])
        wb = w.expand(*batch, *w.shape[-2:])
        ob = order.expand(*batch, k)
        h_s: Any = torch.gather(hb, -2, ob[..., :, None].expand(*batch, k, hb.shape[-1]))
        w_s: Any = torch.gather(wb, -1, ob[..., None, :].expand(*batch, wb.shape[-2], k))
        s: Any = h_s @ (w_s * amp)  # [..., p, q]: stream of position q at the user of position p
        sq: Any = s * s
        if not comm.sic_check:
            sig: Any = torch.diagonal(sq, dim1=-2, dim2=-1)
            q_sorted: Any = sig / ((sq * _upper(k, sq)).sum(-1) + noise)
        else:
            after: Any = sq.flip(-1).cumsum(-1).flip(-1) - sq  # [..., j, i]: sum_{l > i} sq[j, l]
            t: Any = sq / (after + noise)
            q_sorted = torch.where(_lower(k, sq.device), t, torch.inf).amin(dim=-2)
        return torch.empty_like(q_sorted).scatter_(-1, ob, q_sorted)
    batch = np.broadcast_shapes(h_true.shape[:-2], w.shape[:-2], order.shape[:-1])
    hb = np.broadcast_to(h_true, (*batch, *h_true.shape[-2:]))
    wb = np.broadcast_to(w, (*batch, *w.shape[-2:]))
    ob = np.broadcast_to(order, (*batch, k))
    h_s = np.take_along_axis(hb, ob[..., :, None], axis=-2)
    w_s = np.take_along_axis(wb, ob[..., None, :], axis=-1)
    s = h_s @ (w_s * amp)
    sq = s * s
    if not comm.sic_check:
        sig = np.diagonal(sq, axis1=-2, axis2=-1)
        q_sorted = sig / (np.triu(sq, 1).sum(-1) + noise)
    else:
        after = np.flip(np.cumsum(np.flip(sq, -1), -1), -1) - sq
        t = sq / (after + noise)
        q_sorted = np.where(np.tri(k, dtype=bool), t, np.inf).min(axis=-2)
    out = np.empty_like(q_sorted)
    np.put_along_axis(out, ob, q_sorted, axis=-1)
    return out


def _sinr_by_position(h_true: Any, w: Any, amp: Any, pos: Any) -> Any:
    """The SINR without ``sic_check`` in user index (torch): with the cross gains
    S = sqrt(c) h W / sigma [..., K, K] and the decoding position pos_k of every user,
    SINR_k = S_kk^2 / (sum_{i: pos_i > pos_k} S_ki^2 + 1). The same sums as the sorted form
    (the strict upper triangle after permuting rows and columns into decoding order), without
    gathering h and W into that order."""
    s = h_true @ (w * amp)  # [..., k, i]: stream of user i at user k
    sq = s * s
    after = pos[..., None, :] > pos[..., :, None]  # [..., k, i]: stream i decoded after user k
    interference = torch.where(after, sq, torch.zeros((), dtype=sq.dtype, device=sq.device)).sum(-1)
    return torch.diagonal(sq, dim1=-2, dim2=-1) / (interference + 1.0)


_LOWER_CACHE: dict[tuple[int, str], Any] = {}


def _lower(k: int, device: Any) -> Any:
    """Lower triangle incl. diagonal, [K, K] bool: user at position j decodes stream i <= j."""
    key = (k, str(device))
    m = _LOWER_CACHE.get(key)
    if m is None:
        m = torch.tril(torch.ones(k, k, dtype=torch.bool, device=device))
        _LOWER_CACHE[key] = m
    return m


def rates(h_true: Any, precoder_a: Any, led_mask: Any, comm: CommParams, optics: OpticsParams,
          order: Any = None, h_hat: Any = None, *, validate: bool = True, noise_rel: Any = None) -> Any:
    """Per-user achievable rates [..., K] in bit/s/Hz.

    h_true: [..., K, N] true gains (the rate is scored on them); precoder_a: [..., N, K] A;
    led_mask: [..., N] 0/1 or bool; order: [..., K] SIC order (position -> user), or None
    to order by ascending effective gain on ``h_hat`` (on ``h_true`` when h_hat is None);
    ``noise_rel``: see :func:`sinr`.
    """
    q = sinr(h_true, precoder_a, led_mask, comm, optics, order, h_hat, validate=validate, noise_rel=noise_rel)
    xp = xp_of(q)
    if comm.rate_model == "imdd":
        return 0.5 * xp.log2(1.0 + _IMDD_FACTOR * q)
    return xp.log2(1.0 + q)


_UPPER_CACHE: dict[tuple[int, Any, str], Any] = {}


def _upper(k: int, like: Any) -> Any:
    """Strict upper triangle as 0/1 of ``like``'s dtype, [K, K]: streams decoded after p."""
    key = (k, like.dtype, str(like.device))
    m = _UPPER_CACHE.get(key)
    if m is None:
        m = torch.triu(torch.ones(k, k, dtype=like.dtype, device=like.device), diagonal=1)
        _UPPER_CACHE[key] = m
    return m


def sinr_target(r_min_bit_s_hz: float, rate_model: str = "shannon") -> float:
    """SINR that gives rate ``r_min_bit_s_hz`` under ``rate_model`` (inverse of the rate).

    shannon: 2^R - 1; imdd: (2^(2R) - 1) 2 pi / e.
    """
    if not (math.isfinite(r_min_bit_s_hz) and r_min_bit_s_hz >= 0):
        raise ValueError(f"r_min_bit_s_hz must be finite and >= 0, got {r_min_bit_s_hz!r}")
    if rate_model == "shannon":
        return 2.0**r_min_bit_s_hz - 1.0
    if rate_model == "imdd":
        return (2.0 ** (2.0 * r_min_bit_s_hz) - 1.0) / _IMDD_FACTOR
    raise ValueError(f"rate_model must be 'shannon' or 'imdd', got {rate_model!r}")
