"""Learned policies as allocators: ``decide(observation) -> Allocation``, save and load.

Two file formats hold a policy, written side by side by :func:`save_policy`:

- ``<name>.pt`` (``torch.save`` of a plain dict, a few hundred kB): the actor's weights, the
  twin critics and the temperature (for meta-adaptation), the network shape, the action
  mode, the algorithm, the parameters it was trained on (``SystemParams.to_dict()``), the
  training command and a format version. Reading it needs torch (the ``[train]`` extra).
- ``<name>.npz`` (numpy, no pickle): the same actor weights under the same names
  (``trunk.0.weight`` ...) and a ``meta`` entry with the same fields as JSON, without the
  critics. This is what the flight install reads: ``decide()`` runs in numpy, so flying
  never needs torch. ``uav-vlc convert-policy FILE.pt`` writes it for an existing file
  (for the committed models: ``uav-vlc convert-policy`` with no argument). It records the
  SHA-256 of the .pt it was made from: beside a retrained .pt, a stale .npz is not used
  (:mod:`vlc.alloc.npz`).

Loading a file with another format version, or for another number of LEDs / users than
the parameters in use, or a file that is no policy at all, is a one-line
:class:`PolicyError` (a ``ValueError``).

:func:`load_allocator` is what the companion and the experiments call::

    load_allocator("meta-sac", params)    # the committed model for params' N and K (.npz, else .pt)
    load_allocator("sac", params)
    load_allocator("models/x.pt", params) # a file (.pt or .npz)
    load_allocator("greedy" | "orbit" | "random" | "oracle", params)
"""

from __future__ import annotations

import logging
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from vlc.alloc.npdecode import _np_decode, _np_encode
from vlc.alloc.npz import (
    NumpyActor,
    NumpyError,
    numpy_twin_is_current,
    plain,
    read_npz,
    write_numpy_policy,
)
from vlc.alloc.types import Allocation, Allocator, Observation
from vlc.env.spaces import ACTION_MODES, EnvConstants, action_dim, observation_dim
from vlc.params import SystemParams

log = logging.getLogger(__name__)

POLICY_FORMAT = "uav-vlc-policy"
POLICY_VERSION = 1
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"  # package data: vlc/models
LEARNED = ("meta-sac", "sac")
BUILTIN = ("greedy", "orbit", "orbit-wind", "random", "oracle")
_warned_params: set[tuple[str, str]] = set()


class PolicyError(ValueError):
    """A policy file that cannot be used with these parameters (one-line message)."""


def model_path(algo: str, params: SystemParams, models_dir: Path | None = None) -> Path:
    """``vlc/models/<algo>_<profile>_n<N>_k<K>.pt`` for these parameters (the ``.npz``
    twin has the same stem)."""
    d = models_dir or MODELS_DIR
    return d / f"{algo}_{params.name}_n{params.led.n_leds}_k{params.comm.n_users}.pt"


class PolicyAllocator:
    """A trained actor wrapped as an :class:`~vlc.alloc.types.Allocator` (deterministic:
    the mean action). ``decide`` costs one small MLP forward pass plus the decoding, in
    numpy. ``actor`` is a torch :class:`~vlc.alloc.common.Actor` or a :class:`NumpyActor`;
    the torch actor (``.actor``) is built on first use from the numpy weights when the
    policy came from an ``.npz`` file (needs torch)."""

    def __init__(self, actor: Any, params: SystemParams, *, action_mode: str, algo: str,
                 meta: dict[str, Any] | None = None) -> None:
        if isinstance(actor, NumpyActor):
            self._net: NumpyActor | None = actor
            self._torch_actor: Any = None
        else:
            self._net = None  # taken from the torch actor at the first decide()
            self._torch_actor = actor.eval()
        self.params = params
        self.action_mode = action_mode
        self.algo = algo
        self.name = algo
        self.meta = meta or {}
        self.c = EnvConstants.from_params(params)
        self._warned = False
        self.critic_state: dict[str, Any] | None = None
        self.reference_state: dict[str, Any] | None = None  # the warm-start clone (trust region)
        self.log_alpha: float | None = None
        self.hidden: tuple[int, ...] = ()
        # a context-conditioned actor (Meta-SAC with a context inner loop, vlc/alloc/cavia.py):
        # the context phi appended to every input (0 unadapted, else the adapted one)
        self.context: np.ndarray | None = None
        self.extra: dict[str, Any] = {}  # the .pt's adaptation state (reward model, inner step)

    @property
    def net(self) -> NumpyActor:
        """The numpy actor ``decide`` runs (a snapshot of the torch actor's weights)."""
        if self._net is None:
            self._net = NumpyActor.from_torch(self._torch_actor)
        return self._net

    @property
    def actor(self) -> Any:
        """The torch actor (built from the numpy weights on first use; needs torch)."""
        if self._torch_actor is None:
            assert self._net is not None
            self._torch_actor = self._net.to_torch()
        return self._torch_actor

    def _check(self, observation: Observation) -> None:
        if np.shape(observation.csi_hat) != (self.c.n_users, self.c.n_leds):
            raise ValueError(f"observation has csi_hat shape {np.shape(observation.csi_hat)}, this "
                             f"{self.algo} policy needs (K={self.c.n_users}, N={self.c.n_leds})")
        if observation.user_pos_m is None and not self._warned:
            log.warning("%s policy: observation without user positions; encoding them as unknown", self.algo)
            self._warned = True

    def decide(self, observation: Observation) -> Allocation:
        """The allocation for one observation (W [N, K] A, LED mask [N], I_DC, v_wish [3]).

        Batch 1 runs in numpy (small-array overhead of torch dominates at this size); the
        numbers equal :meth:`decide_torch` (the batched code the policy was trained with)
        to float32 rounding.
        """
        self._check(observation)
        x = _np_encode(observation, self.c)
        raw = self.net.act_mean(x if self.context is None else np.concatenate([x, self.context]))
        w, mask, v, order = _np_decode(raw, np.asarray(observation.csi_hat, dtype=np.float64), self.c,
                                       self.action_mode, observation)
        return Allocation(precoder_a=w, led_mask=mask, i_dc_a=self.c.i_dc_a, velocity_wish_m_s=v,
                          sic_order=order, source=self.name, policy_input=x.astype(np.float32),
                          action_raw=np.asarray(raw, np.float32))

    def decide_torch(self, observation: Observation) -> Allocation:
        """:meth:`decide` through the batched torch code (reference for the numpy path)."""
        import torch

        from vlc.env import decode_action, encode_observation
        from vlc.env.spaces import decision_state_of

        self._check(observation)
        with torch.inference_mode():
            h = np.asarray(observation.csi_hat, dtype=np.float32)
            ht = torch.from_numpy(h)[None]
            users = (None if observation.user_pos_m is None
                     else torch.as_tensor(np.asarray(observation.user_pos_m, np.float32))[None])
            wind = (None if observation.wind_estimate_m_s is None
                    else torch.as_tensor(np.asarray(observation.wind_estimate_m_s, np.float32))[None])
            x = encode_observation(ht, torch.as_tensor(np.asarray(observation.uav_pos_m, np.float32))[None],
                                   torch.as_tensor(np.asarray(observation.uav_vel_m_s, np.float32))[None],
                                   torch.tensor([float(observation.slots_left)]), self.c, users, wind)
            if self.context is not None:
                x = torch.cat([x, torch.as_tensor(self.context, dtype=x.dtype)[None]], -1)
            raw = self.actor.act_mean(x)
            w, mask, v, order = decode_action(raw, ht, self.c, self.action_mode,  # type: ignore[arg-type]
                                              state=decision_state_of(observation, self.c, torch.float32))
        return Allocation(precoder_a=w[0].double().numpy(), led_mask=mask[0].numpy() > 0.5,
                          i_dc_a=self.c.i_dc_a, velocity_wish_m_s=v[0].double().numpy(),
                          sic_order=None if order is None else order[0].numpy(), source=self.name)

    def act(self, obs: Any) -> Any:
        """Deterministic raw actions [B, D] for policy inputs [B, O] (torch, batched evaluation)."""
        import torch

        with torch.inference_mode():
            if self.context is not None:
                phi = torch.as_tensor(self.context, dtype=obs.dtype).expand(*obs.shape[:-1], len(self.context))
                obs = torch.cat([obs, phi], -1)
            return self.actor.act_mean(obs)


def _meta_of(params: SystemParams, *, algo: str, action_mode: str, hidden: tuple[int, ...],
             info: dict[str, Any] | None, context: Any = None) -> dict[str, Any]:
    out = {
        "format": POLICY_FORMAT, "version": POLICY_VERSION, "algo": algo, "action_mode": action_mode,
        "hidden": list(hidden), "n_obs": observation_dim(params), "n_act": action_dim(params, action_mode),  # type: ignore[arg-type]
        "n_leds": params.led.n_leds, "n_users": params.comm.n_users, "params": params.to_dict(),
        "info": dict(info or {}),
    }
    if context is not None:
        out["context"] = [float(x) for x in np.asarray(context, dtype=np.float32)]
    return out


def save_policy(path: str | Path, actor: Any, params: SystemParams, *, algo: str, action_mode: str,
                hidden: tuple[int, ...], info: dict[str, Any] | None = None,
                critic: Any = None, log_alpha: float | None = None, reference: Any = None,
                context: Any = None, extra: dict[str, Any] | None = None) -> Path:
    """Write a policy file ``path`` (.pt, torch) and its numpy twin (same stem, ``.npz``),
    each atomically (a temporary file renamed into place). ``critic`` (the twin critics)
    and ``log_alpha`` are kept in the .pt when given, for meta-adaptation; so is
    ``reference``, the frozen warm-start clone (an actor) that is the trust region of the
    adaptation updates (SACConfig.bc_weight). ``context``: the context phi [C] of a
    context-conditioned actor (both files); ``extra``: more .pt-only state (the context
    inner loop's reward model and step, vlc/alloc/cavia.py)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob: dict[str, Any] = _meta_of(params, algo=algo, action_mode=action_mode, hidden=hidden, info=info,
                                    context=context)
    for k, v in (extra or {}).items():
        blob[k] = v
    blob["actor"] = {k: v.detach().clone() for k, v in actor.state_dict().items()}
    if critic is not None:
        blob["critic"] = {k: v.detach().clone() for k, v in critic.state_dict().items()}
        blob["log_alpha"] = float(log_alpha if log_alpha is not None else 0.0)
    if reference is not None:
        ref = reference.state_dict()
        if ref.keys() == blob["actor"].keys() and all(torch.equal(ref[k], blob["actor"][k]) for k in ref):
            blob["reference"] = "actor"  # the policy is its clone (selected at slot-step 0): no copy
        else:
            blob["reference"] = {k: v.detach().clone() for k, v in ref.items()}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    write_numpy_policy(path.with_suffix(".npz"), blob,
                       {k: v.cpu().numpy() for k, v in blob["actor"].items()}, source=path)
    return path


def convert_to_numpy(path: str | Path) -> Path:
    """Write ``<stem>.npz`` beside the torch policy file ``path`` (needs torch)."""
    path = Path(path)
    blob = _read_torch(path)
    _check_header(path, blob)
    return write_numpy_policy(path.with_suffix(".npz"), blob,
                              {k: v.cpu().numpy() for k, v in blob["actor"].items()}, source=path)


def policy_file_kind(path: Path) -> str:
    """``"npz"``, ``"torch"`` or ``""`` (not a policy file), from the file's content."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
        if head != b"PK\x03\x04":
            return "torch" if head[:1] == b"\x80" else ""  # 0x80: torch's legacy pickle format
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return ""
    if "meta.npy" in names:
        return "npz"
    return "torch" if any(n.endswith("data.pkl") for n in names) else ""


def _read_torch(path: Path) -> dict[str, Any]:
    try:
        import torch
    except ImportError:
        raise PolicyError(f"{path}: a torch policy file, and torch is not installed (flight install); "
                          f"use its .npz twin (uav-vlc convert-policy {path.name} where torch is "
                          f"installed) or install uav-vlc[train]") from None
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a corrupt or foreign file
        raise PolicyError(f"{path}: not a policy file ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})") from exc
    if not isinstance(blob, dict):
        raise PolicyError(f"{path}: not a {POLICY_FORMAT} file")
    return blob


def _check_header(path: Path, blob: dict[str, Any]) -> None:
    if blob.get("format") != POLICY_FORMAT:
        raise PolicyError(f"{path}: not a {POLICY_FORMAT} file")
    if blob.get("version") != POLICY_VERSION:
        raise PolicyError(f"{path}: policy format version {blob.get('version')!r}, this code reads version {POLICY_VERSION}")


def load_policy(path: str | Path, params: SystemParams | None = None) -> PolicyAllocator:
    """Load a policy file (.npz or .pt, told apart by content); with ``params`` check
    that N and K match (else :class:`PolicyError`)."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"policy file {str(path)!r} does not exist")
    kind = policy_file_kind(path)
    if not kind:
        raise PolicyError(f"{path}: not a policy file (expected a .npz or .pt written by `uav-vlc train`)")
    if kind == "npz":
        try:
            blob, state = read_npz(path)
        except NumpyError as exc:
            raise PolicyError(str(exc)) from exc
    else:
        blob = _read_torch(path)
        state = None
    _check_header(path, blob)
    saved = SystemParams.from_dict(blob["params"])
    use = params or saved
    if (blob["n_leds"], blob["n_users"]) != (use.led.n_leds, use.comm.n_users):
        raise PolicyError(f"{path}: policy is for N={blob['n_leds']} LEDs, K={blob['n_users']} users; "
                          f"the parameters have N={use.led.n_leds}, K={use.comm.n_users}")
    mode = blob["action_mode"]
    if mode not in ACTION_MODES:
        raise PolicyError(f"{path}: unknown action mode {mode!r}")
    if (blob["n_obs"], blob["n_act"]) != (observation_dim(use), action_dim(use, mode)):
        raise PolicyError(f"{path}: network shape ({blob['n_obs']} in, {blob['n_act']} out) does not fit "
                          f"these parameters ({observation_dim(use)}, {action_dim(use, mode)})")
    context = blob.get("context")
    try:
        context = None if context is None else np.asarray(context, dtype=np.float32).reshape(-1)
    except (TypeError, ValueError):
        raise PolicyError(f"{path}: its context is not a list of numbers") from None
    if context is not None and not np.all(np.isfinite(context)):
        raise PolicyError(f"{path}: its context has non-finite values")
    n_in = blob["n_obs"] + (0 if context is None else len(context))
    # compared through the saved parameters as this code reads them: a parameter added since
    # the file was written takes its default there (field_ranges.noise_rel), not a difference
    if params is not None and (want := plain(params.to_dict())) != (had := plain(saved.to_dict())):
        diff = _param_diff(had, want)
        if (str(path), diff) not in _warned_params:  # once per file and difference, not per load
            _warned_params.add((str(path), diff))
            log.warning("%s was trained with other parameters (%s); using it anyway", path, diff)
    actor: Any
    if state is None:
        from vlc.alloc.common import Actor

        actor = Actor(n_in, blob["n_act"], tuple(blob["hidden"]))
        try:
            actor.load_state_dict(blob["actor"])
        except RuntimeError as exc:
            raise PolicyError(f"{path}: actor weights do not match the recorded shape ({str(exc).splitlines()[0][:120]})") from exc
    else:
        try:
            actor = NumpyActor(state, blob["n_act"])
        except (KeyError, ValueError) as exc:
            raise PolicyError(f"{path}: actor weights do not match the recorded shape ({exc})") from exc
        if (actor.n_obs, actor.hidden) != (n_in, tuple(blob["hidden"])):
            raise PolicyError(f"{path}: actor weights ({actor.n_obs} in, hidden {actor.hidden}) do not match "
                              f"the recorded shape ({n_in} in, hidden {tuple(blob['hidden'])})")
    pol = PolicyAllocator(actor, use, action_mode=mode, algo=blob["algo"],
                          meta={"path": str(path), **blob.get("info", {})})
    pol.critic_state = blob.get("critic")
    pol.log_alpha = blob.get("log_alpha")
    ref = blob.get("reference")
    pol.reference_state = blob["actor"] if isinstance(ref, str) and ref == "actor" else ref
    pol.hidden = tuple(blob["hidden"])
    pol.context = context
    pol.extra = {k: blob[k] for k in ("reward_model", "log_beta", "cavia") if k in blob}
    return pol


def agent_from_policy(pol: PolicyAllocator, cfg: Any = None) -> Any:
    """A :class:`~vlc.alloc.sac.SACAgent` initialised from a policy file's actor and critics
    (the meta-trained initialisation for :func:`vlc.alloc.meta_sac.adapt`), with the
    warm-start clone as its frozen reference when the file stores one. Without ``cfg`` the
    agent takes the file's recorded training configuration (bc_weight included: adaptation
    keeps the trust region the training had)."""
    import dataclasses

    from vlc.alloc.sac import SACAgent, SACConfig

    if pol.critic_state is None:
        raise PolicyError(f"{pol.meta.get('path', 'policy')}: no critics stored; cannot adapt it")
    if cfg is None:
        rec = pol.meta.get("config", {}) if isinstance(pol.meta.get("config"), dict) else {}
        names = {f.name for f in dataclasses.fields(SACConfig)} - {"hidden", "action_mode"}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in rec.items() if k in names}
        cfg = SACConfig(hidden=pol.hidden, action_mode=pol.action_mode, **kw)  # type: ignore[arg-type]
    agent = SACAgent(int(pol.actor.trunk[0].in_features), pol.actor.n_act, cfg)  # type: ignore[arg-type]
    agent.actor.load_state_dict(pol.actor.state_dict())
    agent.critic.load_state_dict(pol.critic_state)
    agent.critic_target.load_state_dict(pol.critic_state)
    import torch

    with torch.no_grad():
        agent.log_alpha.fill_(float(pol.log_alpha or 0.0))
    ref = getattr(pol, "reference_state", None)
    if ref is not None:
        import copy

        agent.reference = copy.deepcopy(agent.actor).requires_grad_(False)
        agent.reference.load_state_dict(ref)
    return agent


def _param_diff(a: dict[str, Any], b: dict[str, Any]) -> str:
    out = []
    for g in a:
        if isinstance(a[g], dict) and isinstance(b.get(g), dict):
            out += [f"{g}.{k}: {a[g][k]!r} -> {b[g].get(k)!r}" for k in a[g] if a[g][k] != b[g].get(k)]
        elif a[g] != b.get(g):
            out.append(f"{g}: {a[g]!r} -> {b.get(g)!r}")
    return ", ".join(out[:4]) + (" ..." if len(out) > 4 else "")


def load_allocator(spec: str, params: SystemParams, *, seed: int = 0,
                   models_dir: Path | None = None) -> Allocator:
    """An allocator by name or file (see the module docstring)."""
    if spec == "greedy":
        from vlc.alloc.baselines import GreedyAllocator
        return GreedyAllocator(params)
    if spec == "orbit":
        from vlc.alloc.baselines import OrbitAllocator
        return OrbitAllocator(params)
    if spec == "random":
        from vlc.alloc.baselines import RandomAllocator
        return RandomAllocator(params, seed=seed)
    if spec == "orbit-wind":  # the circle looked up from the wind estimate (field profile)
        from vlc.alloc.orbit_search import WindAwareOrbit
        try:
            return WindAwareOrbit(params)
        except ValueError as exc:
            raise PolicyError(str(exc)) from None
    if spec == "oracle":
        from vlc.alloc.oracle import OracleAllocator
        return OracleAllocator(params)
    if spec in LEARNED:
        path = model_path(spec, params, models_dir)
        npz = path.with_suffix(".npz")
        if npz.is_file():  # the torch-free twin: what the flight install reads
            if not path.is_file() or numpy_twin_is_current(npz, path):
                return load_policy(npz, params)
            log.warning("%s was not made from the current %s (retrained?): loading the .pt; "
                        "run `uav-vlc convert-policy`", npz.name, path.name)
        if not path.is_file():
            d = models_dir or MODELS_DIR
            have = sorted({p.stem for p in [*d.glob(f"{spec}_*.pt"), *d.glob(f"{spec}_*.npz")]})
            raise PolicyError(f"no committed {spec} model for profile {params.name!r}, N={params.led.n_leds}, "
                              f"K={params.comm.n_users} ({path.stem}); available: {', '.join(have) or 'none'}")
        return load_policy(path, params)
    p = Path(spec)
    if p.suffix in (".pt", ".npz") or p.exists():
        return load_policy(p, params)
    raise PolicyError(f"unknown allocator {spec!r}; use a policy file or one of {', '.join(LEARNED + BUILTIN)}")
