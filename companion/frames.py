"""The one place where ENU (model) and NED (MAVLink LOCAL_NED) meet.

The model uses ENU: x east, y north, z up, metres, origin at home. MAVLink LOCAL_NED is
(north, east, down) = (y, x, -z). The map is its own inverse.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_to_ned(v_enu: Any) -> np.ndarray:
    """[..., 3] ENU -> [..., 3] NED."""
    return np.asarray(v_enu, dtype=float) @ _SWAP.T


def ned_to_enu(v_ned: Any) -> np.ndarray:
    """[..., 3] NED -> [..., 3] ENU."""
    return np.asarray(v_ned, dtype=float) @ _SWAP.T
