"""numpy / torch dispatch: every model function takes arrays of either kind and returns
the same kind, so the Gymnasium environment (numpy) and the batched twin (torch) share
one implementation of the physics.

torch is optional (the ``[train]`` extra) and never imported here: a tensor can only
exist once some other module has imported torch, so :func:`is_torch` looks torch up in
``sys.modules``, and ``torch`` below is a stand-in that imports the real module on first
attribute access (only reached on a torch code path). The flight install, which has no
torch, runs the numpy paths without ever touching it.
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType
from typing import Any

import numpy as np


class _LazyTorch:
    """``torch`` imported on first attribute access (``torch.as_tensor`` etc.).

    The first access copies torch's namespace into the instance, so every later
    ``torch.name`` is a plain attribute lookup that never reaches ``__getattr__``: a call
    of ``importlib.import_module`` per access made ``torch.compile`` break the graph at
    every ``torch.`` of the model code (12 breaks in ``evaluate_slot``, compiled no faster
    than eager; docs/bench-model.md)."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):  # copy/pickle probes: not torch's
            raise AttributeError(name)
        mod = sys.modules.get("torch") or importlib.import_module("torch")
        self.__dict__.update(vars(mod))
        return getattr(mod, name)

    def __repr__(self) -> str:
        return "<torch, imported on first use>"


torch: Any = _LazyTorch()


def _torch_module() -> Any:
    return sys.modules.get("torch")


def is_torch(x: Any) -> bool:
    t = _torch_module()
    return t is not None and isinstance(x, t.Tensor)


def xp_of(*arrays: Any) -> ModuleType:
    """The array module of the arguments: ``torch`` if any is a tensor, else ``numpy``."""
    for a in arrays:
        if is_torch(a):
            return _torch_module()  # type: ignore[no-any-return]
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


def shape_of(x: Any) -> tuple[int, ...]:
    """Shape of a numpy array, torch tensor or array-like, as a tuple."""
    if is_torch(x):
        return tuple(x.shape)
    return tuple(np.shape(x))


def all_finite(x: Any) -> bool:
    """True when every element of ``x`` is finite (numpy or torch)."""
    if is_torch(x):
        return bool(torch.isfinite(x).all())
    return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))


def summary(x: Any, limit: int = 6) -> str:
    """Short printable form of an array for error messages."""
    a = asarray(x) if is_torch(x) else np.asarray(x)
    flat = a.reshape(-1)
    body = np.array2string(flat[:limit], precision=4, separator=", ")
    more = "" if flat.size <= limit else f" ... ({flat.size} values)"
    return f"shape {tuple(a.shape)}: {body}{more}"


def tune_allocator_for_batches(threshold_bytes: int = 1 << 30) -> bool:
    """Opt-in, process-wide: keep large freed blocks in the heap instead of returning
    them to the OS (glibc ``mallopt`` M_MMAP_THRESHOLD / M_TRIM_THRESHOLD).

    Batched torch evaluation on CPU allocates [B, K, K] temporaries of a few MB per call;
    with glibc's defaults each one is a fresh mmap whose pages fault on first touch, which
    made ``evaluate_slot`` about 2.4 times slower on the development machine. Training and
    benchmark scripts call this once at start; the library itself never does. Returns
    False when the C library has no ``mallopt`` (not glibc).
    """
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(mallopt(m_mmap_threshold, int(threshold_bytes))) and bool(
        mallopt(m_trim_threshold, int(threshold_bytes)))


def stable_sort(x: Any, descending: bool = False) -> tuple[Any, Any]:
    """``torch.sort(x, dim=-1, stable=True, descending=descending)`` (values, indices) for a
    torch tensor ``x``; on CPU float tensors by numpy's stable sort, which takes about 0.6 to
    0.8 of torch's time on the short rows (4 to 30 values) of the batched environment.
    Equal values keep their index order (-0.0 equals 0.0); NaN is the largest value, as in
    torch. Other dtypes and devices: torch's own sort."""
    t = _torch_module()
    if x.device.type != "cpu" or x.dim() == 0 or x.shape[-1] <= 1 or x.dtype not in (t.float32, t.float64):
        return tuple(t.sort(x, dim=-1, stable=True, descending=descending))  # type: ignore[return-value]
    xn = x.detach().numpy()
    if descending and bool(np.isnan(xn).any()):  # numpy puts NaN last either way
        return tuple(t.sort(x, dim=-1, stable=True, descending=True))  # type: ignore[return-value]
    idx = np.argsort(-xn if descending else xn, axis=-1, kind="stable")
    return t.from_numpy(np.take_along_axis(xn, idx, axis=-1)), t.from_numpy(idx)


def stable_argsort(x: Any, descending: bool = False) -> Any:
    """The indices of :func:`stable_sort`: ``torch.argsort(x, dim=-1, stable=True,
    descending=descending)``."""
    return stable_sort(x, descending)[1]
