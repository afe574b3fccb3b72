"""The torch-free policy file: a numpy ``.npz`` with the actor's weights and its metadata
as JSON (see :mod:`vlc.alloc.policy`), and :class:`NumpyActor`, the actor's deterministic
forward pass in numpy. Nothing here imports torch."""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

# the metadata fields of a policy file (the .pt's dict without the weights)
META_KEYS = ("format", "version", "algo", "action_mode", "hidden", "n_obs", "n_act", "n_leds",
             "n_users", "params", "info")
OPTIONAL_META_KEYS = ("context",)  # a context-conditioned actor's context phi (vlc/alloc/cavia.py)


class NumpyError(ValueError):
    """An unreadable .npz (the caller turns it into a PolicyError with the path)."""


class NumpyActor:
    """The deterministic part of :class:`vlc.alloc.common.Actor` in numpy: the trunk's
    linear layers (ReLU between them) and ``tanh`` of the first ``n_act`` outputs.

    ``state`` maps the torch state-dict names (``trunk.<i>.weight`` [out, in],
    ``trunk.<i>.bias`` [out]) to float32 arrays, so a torch actor and its numpy twin hold
    the same numbers under the same names."""

    def __init__(self, state: dict[str, np.ndarray], n_act: int) -> None:
        idx = sorted({int(k.split(".")[1]) for k in state if k.startswith("trunk.")})
        if not idx:
            raise ValueError("no trunk.<i>.weight entries")
        self.state = {k: np.asarray(v, dtype=np.float32) for k, v in state.items()}
        self.layers = [(self.state[f"trunk.{i}.weight"].T.copy(), self.state[f"trunk.{i}.bias"].copy())
                       for i in idx]
        for (wt, b), (wn, _) in zip(self.layers, self.layers[1:], strict=False):
            if wt.shape[1] != wn.shape[0] or b.shape != (wt.shape[1],):
                raise ValueError(f"layer shapes do not chain: {wt.shape} then {wn.shape}")
        self.n_act = int(n_act)
        if self.layers[-1][0].shape[1] != 2 * self.n_act:
            raise ValueError(f"last layer has {self.layers[-1][0].shape[1]} outputs, expected 2 x {n_act}")

    @property
    def n_obs(self) -> int:
        return int(self.layers[0][0].shape[0])

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(int(wt.shape[1]) for wt, _ in self.layers[:-1])

    @classmethod
    def from_torch(cls, actor: Any) -> NumpyActor:
        return cls({k: v.detach().cpu().numpy() for k, v in actor.state_dict().items()}, actor.n_act)

    def to_torch(self) -> Any:
        """The torch :class:`~vlc.alloc.common.Actor` with these weights (needs torch)."""
        import torch

        from vlc.alloc.common import Actor

        actor = Actor(self.n_obs, self.n_act, self.hidden)
        actor.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in self.state.items()})
        return actor.eval()

    def act_mean(self, x: np.ndarray) -> np.ndarray:
        """``tanh(mu(x))`` for one input [O] -> [D] (float64; the layers run in float32
        as the torch actor does)."""
        h = np.asarray(x).astype(np.float32)
        for i, (wt, b) in enumerate(self.layers):
            h = h @ wt + b
            if i < len(self.layers) - 1:
                np.maximum(h, 0.0, out=h)
        return np.tanh(h[: self.n_act].astype(np.float64))


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_numpy_policy(path: str | Path, meta: dict[str, Any], actor_state: dict[str, np.ndarray],
                       source: Path | None = None) -> Path:
    """Write the torch-free policy file: the actor's arrays and ``meta`` (the fields of
    :data:`META_KEYS`) as JSON, in one ``.npz`` that loads without pickle. ``source``:
    the .pt it was made from; its SHA-256 is recorded so that a retrained .pt next to an
    old .npz is noticed (:func:`numpy_twin_is_current`)."""
    path = Path(path)
    body: dict[str, Any] = {k: meta[k] for k in META_KEYS}
    body.update({k: meta[k] for k in OPTIONAL_META_KEYS if meta.get(k) is not None})
    if source is not None:
        body["source_sha256"] = sha256(Path(source))
    payload: dict[str, Any] = {k: np.asarray(v, dtype=np.float32) for k, v in actor_state.items()}
    payload["meta"] = np.array(json.dumps(body, sort_keys=True))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **payload)
    os.replace(tmp, path)
    return path


def read_npz(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise NumpyError(f"{path}: not a policy file (unreadable .npz: {type(exc).__name__})") from exc
    if not isinstance(meta, dict):
        raise NumpyError(f"{path}: not a policy file (no metadata in the .npz)")
    return meta, arrays


def numpy_twin_is_current(npz: Path, pt: Path) -> bool:
    """Whether ``npz`` was made from ``pt`` as it is now (recorded SHA-256; no torch)."""
    try:
        meta, _ = read_npz(npz)
    except NumpyError:
        return False
    return meta.get("source_sha256") == sha256(pt)


def plain(x: Any) -> Any:
    """``x`` as JSON gives it back (tuples become lists), for comparing a .pt's metadata
    with an .npz's."""
    return json.loads(json.dumps(x, sort_keys=True))
