"""Adapting a policy between sorties: from the transitions of one or more flown sorties of the
same task (field conditions) to a new policy file the companion flies (docs/field.md).

Per slot a sortie record (:data:`RECORD_KEYS`, one dict, slots in order; the companion writes
them, vlc/alloc/types.py ``Allocation.policy_input`` / ``action_raw``):

- ``policy_input`` [O]: the policy's input vector that slot (None: a fallback decided; skipped),
- ``action_raw`` [D]: its raw action,
- ``p_prop_measured_w``: the propulsion power measured from battery telemetry over the slot,
- ``p_led_w``, ``p_cir_w``: the slot's LED and circuit power,
- ``violation`` [9] (C1..C9, vlc/system.py) and ``feasible``;
- ``rates_bit_s_hz`` [K], the users' rates, for a policy whose reward model predicts the
  receivers' feedback (vlc.env.spaces.receiver_feedback; field-ambient Meta-SAC).

The reward is the MDP's (vlc/env/reward.py) of P_tot = p_prop_measured + p_led + p_cir:
what the vehicle really drew, not the nominal model. The next observation is the next slot's
input (paired by ``slot``); a transition into a fallback-decided or missing slot, or of a slot
whose power was not measured (``p_prop_measured_w`` null), is dropped; the last slot ends the
sortie.

:func:`adapt_policy`: a Meta-SAC policy with a context (vlc/alloc/cavia.py) adapts its
context by ``steps`` inner steps (the meta-trained rule); a policy without one (SAC, or the
physical Meta-SAC) is fine-tuned by ``steps`` SAC updates on the same transitions (the fair
baseline). Deterministic given ``seed``; needs torch (the ``[train]`` extra), the adapted
file flies without it.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vlc.env.reward import INFEASIBLE_GAP
from vlc.env.spaces import EnvConstants, receiver_feedback

RECORD_KEYS = ("policy_input", "action_raw", "p_prop_measured_w", "p_led_w", "p_cir_w", "violation", "feasible")


class AdaptError(ValueError):
    """Records that cannot be adapted on (one-line message)."""


def reward_np(p_tot_w: np.ndarray, violation: np.ndarray, feasible: np.ndarray, c: EnvConstants) -> np.ndarray:
    """numpy twin of :func:`vlc.env.reward.reward_from_metrics`: p_tot [S], violation [S, 9],
    feasible [S] -> [S]."""
    fr = -(np.asarray(p_tot_w, float) - c.p_lo_w) / (c.p_ref_w - c.p_lo_w)
    if c.has_field:
        fr = np.maximum(fr, -1.0)
    ir = -(1.0 + INFEASIBLE_GAP) - np.log1p(np.asarray(violation, float).sum(-1))
    return np.where(np.asarray(feasible, bool), fr, ir)


def _measured_p_tot(r: Mapping[str, Any], where: str) -> float | None:
    """P_tot of a record from the measured propulsion power; None when the slot was not
    measured (``p_prop_measured_w`` null, or the companion marked it ``p_prop_source: "model"``)."""
    if r["p_prop_measured_w"] is None or r.get("p_prop_source") == "model":
        return None
    try:
        return float(r["p_prop_measured_w"]) + float(r["p_led_w"]) + float(r["p_cir_w"])
    except (TypeError, ValueError):
        raise AdaptError(f"{where}: non-finite or malformed values") from None


def _policy_input(r: Mapping[str, Any] | None) -> np.ndarray | None:
    """A record's policy input; None when there is no record or a fallback decided the slot."""
    if r is None or r.get("policy_input") is None or r.get("action_raw") is None:
        return None
    return _floats(r["policy_input"], f"slot {r.get('slot')}")


def _floats(v: Any, where: str) -> np.ndarray:
    try:
        return np.asarray(v, float)
    except (TypeError, ValueError):
        raise AdaptError(f"{where}: non-finite or malformed values") from None


def transitions(sorties: Sequence[Sequence[Mapping[str, Any]]], c: EnvConstants, n_obs: int, n_act: int,
                feedback: bool = False) -> tuple[np.ndarray, ...]:
    """(obs [S, O], act [S, D], reward [S], next_obs [S, O], done [S]) of the sorties' records,
    and with ``feedback`` the receivers' feedback [S, K] of their ``rates_bit_s_hz``.

    Records are paired by slot number (``slot``; the position in the sortie's list where a
    record has none): slot l's next observation is slot l + 1's input. A transition whose next
    slot a fallback decided (no policy input) or that is absent (a lost record) is dropped, as
    is one whose power was not measured (its reward is unknown); the sortie's last slot ends it
    (done, next observation its own)."""
    rows: list[tuple[np.ndarray, ...]] = []
    for si, sortie in enumerate(sorties):
        by_slot: dict[int, Mapping[str, Any]] = {}
        for pos, r in enumerate(sortie):
            try:
                slot = int(r.get("slot", pos))
            except (TypeError, ValueError):
                raise AdaptError(f"sortie {si} record {pos}: bad slot {r.get('slot')!r}") from None
            if slot in by_slot:
                raise AdaptError(f"sortie {si}: slot {slot} recorded twice")
            by_slot[slot] = r
        if not by_slot:
            continue
        last_slot = max(by_slot)

        for slot in sorted(by_slot):
            r = by_slot[slot]
            if r.get("policy_input") is None or r.get("action_raw") is None:
                continue  # a fallback decided this slot
            where = f"sortie {si} slot {slot}"
            missing = [k for k in RECORD_KEYS if k not in r]
            if missing:
                raise AdaptError(f"{where} lacks {missing[0]!r}")
            x, a = _floats(r["policy_input"], where), _floats(r["action_raw"], where)
            if x.shape != (n_obs,) or a.shape != (n_act,):
                raise AdaptError(f"{where}: input {x.shape} / action {a.shape}, "
                                 f"the policy has ({n_obs},) / ({n_act},)")
            viol = _floats(r["violation"], where)
            p_tot = _measured_p_tot(r, where)
            if viol.shape != (9,) or not (np.all(np.isfinite(viol)) and (p_tot is None or np.isfinite(p_tot))
                                          and np.all(np.isfinite(x)) and np.all(np.isfinite(a))):
                raise AdaptError(f"{where}: non-finite or malformed values")
            last = slot == last_slot
            nxt = x if last else _policy_input(by_slot.get(slot + 1))
            if p_tot is None or nxt is None:
                continue  # unmeasured power, or the next slot was not the policy's / is missing
            if nxt.shape != (n_obs,) or not np.all(np.isfinite(nxt)):
                raise AdaptError(f"sortie {si} slot {slot + 1}: non-finite or malformed values")
            rew = float(reward_np(np.array([p_tot]), viol[None], np.array([bool(r["feasible"])]), c)[0])
            row: tuple[np.ndarray, ...] = (x, np.clip(a, -1.0, 1.0), np.array(rew), nxt, np.array(float(last)))
            if feedback:
                rates = _floats(r.get("rates_bit_s_hz"), where)
                if rates.shape != (c.n_users,) or not np.all(np.isfinite(rates)):
                    raise AdaptError(f"{where}: rates_bit_s_hz must be {c.n_users} finite numbers, "
                                     f"got {r.get('rates_bit_s_hz')!r}")
                row = (*row, receiver_feedback(rates, c))
            rows.append(row)
    if not rows:
        raise AdaptError("no measured slot decided by the policy (with its next slot) in these sorties: "
                         "nothing to adapt on")
    return tuple(np.stack([r[j] for r in rows]) for j in range(len(rows[0])))


def context_agent(pol: Any) -> Any:
    """The :class:`~vlc.alloc.cavia.ContextAgent` of a policy file with a context (actor,
    critics, reward model, inner step, the warm-start clone)."""
    import torch

    from vlc.alloc.cavia import CaviaConfig, ContextAgent
    from vlc.alloc.policy import PolicyError

    if pol.context is None or "reward_model" not in pol.extra or pol.critic_state is None:
        raise PolicyError(f"{pol.meta.get('path', 'policy')}: no context adaptation state stored")
    rec = dict(pol.extra.get("cavia") or {})
    names = {f for f in CaviaConfig.__dataclass_fields__} - {"hidden", "action_mode", "context_dim"}
    kw: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in rec.items() if k in names}
    cfg = CaviaConfig(hidden=pol.hidden, action_mode=pol.action_mode, context_dim=len(pol.context), **kw)
    n_obs = int(pol.actor.trunk[0].in_features) - len(pol.context)
    last = [v for k, v in pol.extra["reward_model"].items() if k.endswith("weight")][-1]
    agent = ContextAgent(n_obs, pol.actor.n_act, cfg, n_fb=int(last.shape[0]) - 1)
    agent.sac.actor.load_state_dict(pol.actor.state_dict())
    agent.sac.critic.load_state_dict(pol.critic_state)
    agent.sac.critic_target.load_state_dict(pol.critic_state)
    agent.reward_model.load_state_dict(pol.extra["reward_model"])
    with torch.no_grad():
        agent.log_beta.copy_(torch.as_tensor(pol.extra["log_beta"]))
        agent.sac.log_alpha.fill_(float(pol.log_alpha or 0.0))
    if pol.reference_state is not None:
        agent.sac.reference = copy.deepcopy(agent.sac.actor).requires_grad_(False)
        agent.sac.reference.load_state_dict(pol.reference_state)
    return agent


def finetune_sac(agent: Any, data: tuple[Any, ...], steps: int, seed: int = 0, batch_size: int = 256) -> Any:
    """``steps`` SAC updates (the agent's own rule, fresh Adam) on ``data`` (torch Batch fields)
    of a clone of ``agent``; deterministic given ``seed``."""
    import torch

    from vlc.alloc.common import Batch

    a = agent.clone()
    if a.reference is None and agent.reference is not None:
        a.reference = copy.deepcopy(agent.reference)
    gen = torch.Generator().manual_seed(int(seed))
    b = Batch(*data)
    with torch.random.fork_rng():
        torch.manual_seed(int(seed))
        for _ in range(int(steps)):
            idx = torch.randint(0, b.obs.shape[0], (min(batch_size, b.obs.shape[0]),), generator=gen)
            a.update(b.map(lambda x, idx=idx: x[idx]))
    return a


def adapt_policy(policy: Any, sorties: Sequence[Sequence[Mapping[str, Any]]], *, steps: int = 5,
                 seed: int = 0, params: Any = None) -> Any:
    """A new :class:`~vlc.alloc.policy.PolicyAllocator` adapted on ``sorties`` (records as in
    the module docstring) by ``steps`` updates; ``policy``: a path or a loaded policy."""
    import torch

    from vlc.alloc.cavia import adapt_context
    from vlc.alloc.common import Batch
    from vlc.alloc.policy import PolicyAllocator, agent_from_policy, load_policy

    pol = load_policy(policy, params) if isinstance(policy, str | Path) else policy
    if steps < 0:
        raise AdaptError(f"steps must be >= 0, got {steps}")
    n_ctx = 0 if pol.context is None else len(pol.context)
    n_obs = int(pol.actor.trunk[0].in_features) - n_ctx
    agent_c = context_agent(pol) if pol.context is not None else None
    arrays = transitions(sorties, pol.c, n_obs, pol.actor.n_act, feedback=bool(agent_c is not None and agent_c.n_fb))
    data = tuple(torch.as_tensor(x, dtype=torch.float32) for x in arrays)
    info = {**pol.meta, "adapted": {"steps": int(steps), "seed": int(seed), "slots": len(arrays[0]),
                                    "sorties": len(sorties), "from": str(pol.meta.get("path", ""))}}
    info.pop("path", None)
    if agent_c is not None:
        agent = agent_c
        with torch.random.fork_rng():
            torch.manual_seed(int(seed))
            phi = adapt_context(agent, Batch(*data), steps, seed=seed)
        out = PolicyAllocator(pol.actor, pol.params, action_mode=pol.action_mode, algo=pol.algo, meta=info)
        out.context = phi
        out.critic_state, out.log_alpha, out.reference_state = pol.critic_state, pol.log_alpha, pol.reference_state
        out.extra, out.hidden = dict(pol.extra), pol.hidden
        return out
    agent = finetune_sac(agent_from_policy(pol), data, steps, seed=seed)
    out = PolicyAllocator(agent.actor, pol.params, action_mode=pol.action_mode, algo=pol.algo, meta=info)
    out.critic_state = agent.critic.state_dict()
    out.log_alpha, out.reference_state, out.hidden = float(agent.log_alpha.item()), pol.reference_state, pol.hidden
    return out


def save_adapted(pol: Any, path: str | Path) -> Path:
    """Write an adapted policy (``.pt`` and its ``.npz`` twin) at ``path``."""
    from vlc.alloc.common import Actor
    from vlc.alloc.policy import save_policy

    ref = None
    if pol.reference_state is not None:
        ref = Actor(int(pol.actor.trunk[0].in_features), pol.actor.n_act, pol.hidden)
        ref.load_state_dict(pol.reference_state)
    critic = None
    if pol.critic_state is not None:
        from vlc.alloc.common import TwinQ

        critic = TwinQ(int(pol.actor.trunk[0].in_features), pol.actor.n_act, pol.hidden)
        critic.load_state_dict(pol.critic_state)
    return save_policy(path, pol.actor, pol.params, algo=pol.algo, action_mode=pol.action_mode, hidden=pol.hidden,
                       info=pol.meta, critic=critic, log_alpha=pol.log_alpha, reference=ref,
                       context=pol.context, extra=pol.extra or None)
