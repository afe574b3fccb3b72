"""The allocator interface shared by every allocator and by the companion.

An allocator sees an :class:`Observation` of one slot and returns an :class:`Allocation`:
the precoder W, which LEDs glow, the DC bias, and where it wishes to fly. ENU frame
(x east, y north, z up, metres, origin at home), SI units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Observation:
    """What an allocator knows at the start of a slot.

    csi_hat: [K, N] estimated LoS gains h_hat (imperfect CSI), dimensionless.
    uav_pos_m, uav_vel_m_s: [3] ENU.
    slots_left: slots until the mission must be back home (>= 0).
    user_pos_m: [K, 3] ENU, when users report positions (None otherwise).
    wind_estimate_m_s: [2] (east, north) the autopilot's wind estimate, when it reports one
        (the field profile's policies read it; None: unknown, encoded as no wind).
    """

    csi_hat: np.ndarray
    uav_pos_m: np.ndarray
    uav_vel_m_s: np.ndarray
    slots_left: int
    user_pos_m: np.ndarray | None = None
    wind_estimate_m_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        h = np.asarray(self.csi_hat)
        if h.ndim != 2:
            raise ValueError(f"Observation.csi_hat must be [K, N], got shape {h.shape}")
        for name in ("csi_hat", "uav_pos_m", "uav_vel_m_s"):
            a = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Observation.{name} has non-finite values: {a!r}")
        for name in ("uav_pos_m", "uav_vel_m_s"):
            if np.shape(getattr(self, name)) != (3,):
                raise ValueError(f"Observation.{name} must have shape (3,), got {np.shape(getattr(self, name))}")
        if self.slots_left < 0:
            raise ValueError(f"Observation.slots_left must be >= 0, got {self.slots_left!r}")
        if self.user_pos_m is not None and np.shape(self.user_pos_m) != (h.shape[0], 3):
            raise ValueError(
                f"Observation.user_pos_m must be [K, 3] with K={h.shape[0]}, got {np.shape(self.user_pos_m)}"
            )

        if self.wind_estimate_m_s is not None:
            w = np.asarray(self.wind_estimate_m_s, dtype=float)
            if w.shape != (2,) or not np.all(np.isfinite(w)):
                raise ValueError(f"Observation.wind_estimate_m_s must be 2 finite numbers (east, north), got {w!r}")

    @property
    def n_users(self) -> int:
        return int(np.shape(self.csi_hat)[0])

    @property
    def n_leds(self) -> int:
        return int(np.shape(self.csi_hat)[1])


@dataclass(frozen=True)
class Allocation:
    """One slot's decision.

    precoder_a: [N, K] W in amperes (rows of non-selected LEDs are zero); within C3.
    led_mask: [N] bool, the N_a LEDs that glow (C9).
    i_dc_a: DC bias current of the active LEDs [A] (hybrid dimming, C8).
    velocity_wish_m_s: [3] ENU velocity the allocator wishes for this slot (|v| <= V_max).
    sic_order: [K] user indices in decoding order (ascending effective gain), or None to let
        the model order by the estimate.
    source: name of the allocator that produced it (``"meta-sac"``, ``"greedy"``, ...).
    policy_input, action_raw: a learned policy's input vector [O] and raw action [D] in
        [-1, 1] (what adapting it from a flown sortie needs, vlc/alloc/sortie.py); None for
        the rule-based allocators.
    """

    precoder_a: np.ndarray
    led_mask: np.ndarray
    i_dc_a: float
    velocity_wish_m_s: np.ndarray
    sic_order: np.ndarray | None = None
    source: str = ""
    policy_input: np.ndarray | None = None
    action_raw: np.ndarray | None = None

    @property
    def n_active(self) -> int:
        return int(np.count_nonzero(self.led_mask))


@runtime_checkable
class Allocator(Protocol):
    """Anything that decides a slot. ``name`` appears in logs and summaries."""

    name: str

    def decide(self, observation: Observation) -> Allocation: ...
