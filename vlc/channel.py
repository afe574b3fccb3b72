"""Line-of-sight VLC channel (DESIGN 3.1): LED array geometry, Lambertian gains, imperfect CSI.

All N LEDs sit at the UAV position q_U (the paper's unified coordinate) but each has its
own unit pointing vector u_n (angle-diversity array, erratum E7): LED 0 points at nadir,
LEDs 1..N-1 are tilted by ``OpticsParams.led_tilt_deg`` at evenly spaced azimuths.

For user k at q_k with an upward photodiode (ENU, z up):

    d_k = |q_U - q_k|,  cos psi_k = (z_U - z_k) / d_k                     (E1)
    cos phi_nk = u_n . (q_k - q_U) / d_k
    h_nk = (m + 1) A_pd / (2 pi d_k^2) cos^m(phi_nk) g cos(psi_k)
           if 0 <= psi_k <= Psi_c and cos(phi_nk) > 0, else 0

with m = -ln 2 / ln cos(Phi_1/2) and g = n_R^2 / sin^2(Psi_c). h is dimensionless
(received optical power per transmitted optical power).

Functions accept numpy arrays or torch tensors (batch-first, broadcasting leading
dimensions) and return the same kind.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vlc._backend import all_finite, is_torch, shape_of, summary, torch, xp_of
from vlc.params import OpticsParams

__all__ = ["estimate", "led_directions", "los_gain"]


def led_directions(n_leds: int, tilt_deg: float) -> np.ndarray:
    """Unit pointing vectors of the LED array, ENU, shape [N, 3].

    LED 0 points at nadir (0, 0, -1); LED n >= 1 is tilted by ``tilt_deg`` from nadir at
    azimuth 2 pi (n - 1) / (N - 1) measured from east towards north.
    """
    if isinstance(n_leds, bool) or not isinstance(n_leds, int | np.integer) or n_leds < 1:
        raise ValueError(f"n_leds must be an integer >= 1, got {n_leds!r}")
    if not (isinstance(tilt_deg, int | float | np.floating) and math.isfinite(tilt_deg)
            and 0 <= tilt_deg < 90):
        raise ValueError(f"tilt_deg must be in [0, 90), got {tilt_deg!r}")
    n = int(n_leds)
    dirs = np.zeros((n, 3))
    dirs[0] = (0.0, 0.0, -1.0)
    if n > 1:
        t = math.radians(tilt_deg)
        az = 2.0 * np.pi * np.arange(n - 1) / (n - 1)
        dirs[1:, 0] = math.sin(t) * np.cos(az)
        dirs[1:, 1] = math.sin(t) * np.sin(az)
        dirs[1:, 2] = -math.cos(t)
    return dirs


def _validate_geometry(uav_pos_m: Any, user_pos_m: Any, led_dirs: Any) -> None:
    su, sk, sd = shape_of(uav_pos_m), shape_of(user_pos_m), shape_of(led_dirs)
    if len(su) < 1 or su[-1] != 3:
        raise ValueError(f"uav_pos_m must have shape [..., 3], got shape {su}")
    if len(sk) < 2 or sk[-1] != 3:
        raise ValueError(f"user_pos_m must have shape [..., K, 3], got shape {sk}")
    if len(sd) != 2 or sd[1] != 3 or sd[0] < 1:
        raise ValueError(f"led_dirs must have shape [N, 3], got shape {sd}")
    for name, a in (("uav_pos_m", uav_pos_m), ("user_pos_m", user_pos_m), ("led_dirs", led_dirs)):
        if not all_finite(a):
            raise ValueError(f"{name} has non-finite values ({summary(a)})")
    norms = np.linalg.norm(np.asarray(led_dirs.cpu() if is_torch(led_dirs) else led_dirs, float), axis=-1)
    if not np.allclose(norms, 1.0, atol=1e-6):
        raise ValueError(f"led_dirs must be unit vectors, got norms {summary(norms)}")
    try:
        np.broadcast_shapes(su[:-1], sk[:-2])
    except ValueError:
        raise ValueError(
            f"uav_pos_m batch shape {su[:-1]} does not broadcast with user_pos_m batch shape {sk[:-2]}"
        ) from None


def los_gain(uav_pos_m: Any, user_pos_m: Any, led_dirs: Any, optics: OpticsParams,
             *, validate: bool = True) -> Any:
    """LoS DC gains h, shape [..., K, N], dimensionless.

    uav_pos_m: [..., 3] ENU metres; user_pos_m: [..., K, 3] ENU metres (photodiodes facing
    up); led_dirs: [N, 3] unit vectors (see :func:`led_directions`). ``validate=False``
    skips the argument checks (for the batched training loop); a user at the UAV's own
    position (d = 0) then gets gain 0 instead of an error.
    """
    if validate:
        _validate_geometry(uav_pos_m, user_pos_m, led_dirs)
    xp = xp_of(uav_pos_m, user_pos_m, led_dirs)
    if xp is not np:  # torch
        like = next(a for a in (uav_pos_m, user_pos_m, led_dirs) if is_torch(a))
        dt = like.dtype if like.is_floating_point() else torch.get_default_dtype()
        uav: Any = torch.as_tensor(uav_pos_m, dtype=dt, device=like.device)
        users: Any = torch.as_tensor(user_pos_m, dtype=dt, device=like.device)
        dirs: Any = torch.as_tensor(led_dirs, dtype=dt, device=like.device)
    else:
        uav = np.asarray(uav_pos_m, dtype=float)
        users = np.asarray(user_pos_m, dtype=float)
        dirs = np.asarray(led_dirs, dtype=float)
    diff = users - uav[..., None, :]  # [..., K, 3], q_k - q_U
    d2 = xp.sum(diff * diff, -1)  # [..., K]
    if validate and bool((d2 <= 0).any()):
        raise ValueError("user_pos_m coincides with uav_pos_m (distance 0): gain undefined")
    d2 = xp.clip(d2, 1e-12, None) if xp is np else torch.clamp(d2, min=1e-12)
    d = xp.sqrt(d2)
    cos_psi = -diff[..., 2] / d  # (z_U - z_k) / d  (E1)
    cos_phi = (diff @ dirs.T) / d[..., None]  # [..., K, N]
    m = optics.lambertian_order
    g = optics.concentrator_gain
    cos_fov = math.cos(math.radians(optics.fov_deg))
    base = (m + 1.0) * optics.pd_area_m2 / (2.0 * math.pi) * g * cos_psi / d2  # [..., K]
    in_fov = (cos_psi >= cos_fov - 1e-12) & (cos_psi > 0)  # 0 <= psi <= Psi_c
    if xp is np:
        h = base[..., None] * np.power(np.clip(cos_phi, 0.0, None), m)
        return np.where(in_fov[..., None] & (cos_phi > 0), h, np.zeros_like(h))
    lam = torch.clamp(cos_phi, min=0.0)
    if float(torch.tensor(m, dtype=cos_phi.dtype)) != 1.0:  # x ** 1 is x (float32: m = 1 + 2e-16 is 1)
        lam = lam ** m
    # lam is already 0 where cos phi <= 0, and 0 * lam is 0: the same numbers with the field
    # of view applied per user (two [..., K, N] passes fewer)
    return torch.where(in_fov, base, 0.0)[..., None] * lam


def estimate(h: Any, rng: Any, optics: OpticsParams, *, validate: bool = True, delta: Any = None) -> Any:
    """Imperfect CSI h_hat = h + e with |e_nk| <= delta_csi |h_nk| (E4), same shape as h.

    e_nk = delta_csi |h_nk| u_nk with u_nk uniform in [-1, 1], drawn from ``rng``: a
    ``numpy.random.Generator`` for numpy input, a ``torch.Generator`` (or None for
    torch's default generator is refused: pass one) for torch input. ``delta``: this
    slot's delta_csi instead of ``optics.csi_error_rel`` (a number, or [...] broadcast
    against h's leading axes: the field profile's per-task level), the same draws of u.
    """
    if delta is None:
        delta = optics.csi_error_rel
    elif not isinstance(delta, float | int):
        delta = delta[..., None, None]
    if is_torch(h):
        if validate and not isinstance(rng, torch.Generator):
            raise ValueError(f"rng must be a torch.Generator for a torch h, got {type(rng).__name__}")
        u = torch.rand(h.shape, generator=rng, dtype=h.dtype, device=h.device) * 2.0 - 1.0
        return h + delta * h.abs() * u
    if validate and not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator for a numpy h, got {type(rng).__name__}")
    h = np.asarray(h, dtype=float)
    if validate and not all_finite(h):
        raise ValueError(f"h has non-finite values ({summary(h)})")
    u = rng.uniform(-1.0, 1.0, size=h.shape)
    return h + delta * np.abs(h) * u
