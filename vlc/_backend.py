"""numpy / torch dispatch: every model function takes arrays of either kind and returns
the same kind, so the Gymnasium environment (numpy) and the batched twin (torch) share
one implementation of the physics."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

try:  # torch is a hard dependency of the package, but the physics works without it
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]


def is_torch(x: Any) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def xp_of(*arrays: Any) -> ModuleType:
    """The array module of the arguments: ``torch`` if any is a tensor, else ``numpy``."""
    for a in arrays:
        if is_torch(a):
            return torch  # type: ignore[return-value]
    return np


def asarray(x: Any, like: Any = None, dtype: Any = None) -> Any:
    """Convert ``x`` to the array kind of ``like`` (numpy if ``like`` is None)."""
    if like is not None and is_torch(like):
        if is_torch(x):
            return x.to(dtype=dtype or like.dtype, device=like.device)
        return torch.as_tensor(np.asarray(x), dtype=dtype or like.dtype, device=like.device)
    if is_torch(x):
        return x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype if dtype is not None else np.float64)
