"""Warm start of the learned allocators by behaviour cloning a demonstrator.

SAC from a random actor spends its first few hundred thousand slot-steps finding out that
all K users must be served at once; with one-second slots and a 60-slot mission the
few-minute training budgets end before the trajectory is learned. The learned allocators
therefore start from a demonstrator's behaviour (Hester et al. 2018, "Deep Q-learning from
demonstrations"; Nair et al. 2018, "Overcoming exploration in RL with demonstrations"):

1. :func:`demonstrations` flies ``n_tasks`` missions of the task distribution with the
   demonstrator (default: :class:`vlc.alloc.baselines.OrbitAllocator`) and records the
   policy inputs and the raw actions that decode (:func:`vlc.env.decode_action`) to the
   demonstrator's decisions (:func:`raw_action`);
2. :func:`clone` fits the actor's mean action to them (mean squared error on
   ``tanh(mu)``) and its log standard deviation to ``log_std`` (the exploration noise SAC
   starts from).

SAC or Meta-SAC then improves on the clone with the MDP's reward; the policy file is the
snapshot with the best validation return, the clone included (evaluated at step 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from vlc.alloc.common import LOG_STD_MAX, LOG_STD_MIN, Actor
from vlc.alloc.types import Allocation
from vlc.env import BatchedUavVlcEnv, EnvConstants, sample_tasks
from vlc.env.orbit import ORBIT_DIMS
from vlc.params import SystemParams

DEMONSTRATORS = ("orbit", "greedy", "orbit-wind")
SCORE = 0.8  # LED score of a glowing LED (-SCORE: dark); only the ranking matters
MARGIN_RAW = -0.7  # structured action: SINR margin 10^((a + 1) / 2) = 1.41 (1.5 dB) over R_min's
COMMON_MARGIN_RAW = -0.95  # common-beam action: inside the 0 dB floor (vlc.env.beam.margin_factor)


def make_demonstrator(name: str, params: SystemParams) -> Any:
    from vlc.alloc.baselines import GreedyAllocator, OrbitAllocator

    if name == "orbit":
        return OrbitAllocator(params)
    if name == "greedy":
        return GreedyAllocator(params)
    if name == "orbit-wind":  # the circle looked up from the wind estimate (vlc/alloc/orbit_search.py)
        from vlc.alloc.orbit_search import WindAwareOrbit

        return WindAwareOrbit(params)
    raise ValueError(f"unknown demonstrator {name!r}; choose one of {', '.join(DEMONSTRATORS)}")


def raw_action(a: Allocation, c: EnvConstants, action_mode: str) -> np.ndarray:
    """A raw action [D] in [-1, 1] that decodes to (nearly) the allocation ``a``: LED scores
    +-SCORE by the mask, the velocity wish over V_max, then the full W over the swing
    (``full``, exact) or the SINR margin MARGIN_RAW for every user (``structured``: the beams
    are the matched filters there, not ``a``'s), or 0 dB and zero LED residuals
    (``common-beam``: greedy's LEDs, beam and split, so the decoded action is the
    demonstrator's allocation; its LED mask must be greedy's, as greedy's and the orbit's are)."""
    vmax = c.params.flight.v_max_m_s
    scores = np.where(np.asarray(a.led_mask, bool), SCORE, -SCORE)
    if action_mode == "orbit-residual":  # the orbit demonstrator in its own terms: its residual (the
        # orbit's own circle: zero; a demonstrator that flies other circles says which in action_raw)
        if a.action_raw is not None:
            return np.asarray(a.action_raw, dtype=np.float32)
        return np.zeros(c.n_leds + ORBIT_DIMS + c.n_users, dtype=np.float32)
    if action_mode == "common-beam":  # residuals on greedy's votes: 0 keeps greedy's LEDs
        scores = np.zeros(c.n_leds)
    v = np.clip(np.asarray(a.velocity_wish_m_s, float) / vmax, -1.0, 1.0)
    if action_mode == "full":
        rest = np.clip(np.asarray(a.precoder_a, float) / max(c.swing_a, 1e-30), -1.0, 1.0).ravel()
    elif action_mode == "common-beam":
        rest = np.full(c.n_users, COMMON_MARGIN_RAW)
    else:
        rest = np.full(c.n_users, MARGIN_RAW)
    return np.concatenate([scores, v, rest]).astype(np.float32)


def demonstrations(params: SystemParams, demonstrator: str = "orbit", *, n_tasks: int = 32,
                   action_mode: str = "structured", seed: int = 0,
                   actor: Actor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(policy inputs [M, O], raw actions [M, D]) of ``n_tasks`` missions on tasks drawn from
    ``seed`` (M = n_tasks L), labelled with the demonstrator's decisions. The missions follow
    the demonstrator's decoded actions, or ``actor``'s mean actions when given (DAgger, Ross
    et al. 2011: the states the clone visits, labelled by the demonstrator)."""
    demo = make_demonstrator(demonstrator, params)
    env = BatchedUavVlcEnv(params, n_tasks, action_mode=action_mode, seed=seed)  # type: ignore[arg-type]
    obs = env.reset(sample_tasks(np.random.default_rng(seed), params, n_tasks))
    xs, ys = [], []
    for _ in range(params.flight.n_slots):
        raw = np.stack([raw_action(demo.decide(env.observation(i)), env.c, action_mode) for i in range(n_tasks)])
        label = torch.as_tensor(raw)
        xs.append(obs)
        ys.append(label)
        obs, _r, _d, _info = env.step(label if actor is None else actor.act_mean(obs))
    return torch.cat(xs), torch.cat(ys)


def clone(actor: Actor, obs: torch.Tensor, act: torch.Tensor, *, steps: int = 2000, batch_size: int = 512,
          lr: float = 1e-3, log_std: float = -1.5, seed: int = 0) -> dict[str, float]:
    """Fit ``actor`` in place: ``tanh(mu(obs)) ~ act`` and ``log_std(obs) ~ log_std``.
    Returns the final mean squared error of the mean action and its value before fitting."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    n = obs.shape[0]
    target_ls = torch.tensor(float(np.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)))

    def losses(idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = actor.trunk(obs[idx])
        mu, ls = out[..., :actor.n_act], out[..., actor.n_act:]
        ls = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(ls) + 1.0)
        return ((torch.tanh(mu) - act[idx]) ** 2).mean(), ((ls - target_ls) ** 2).mean()

    with torch.no_grad():
        before = float(losses(torch.arange(n))[0])
    for _ in range(steps):
        idx = torch.randint(0, n, (min(batch_size, n),), generator=gen)
        mse, ls_err = losses(idx)
        opt.zero_grad(set_to_none=True)
        (mse + 0.1 * ls_err).backward()
        opt.step()
    with torch.no_grad():
        after = float(losses(torch.arange(n))[0])
    return {"mse_before": before, "mse_after": after}


def warm_start(actor: Actor, params: SystemParams, demonstrator: str, *, n_tasks: int, steps: int,
               action_mode: str, seed: int, dagger_rounds: int = 2) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """Demonstrations (seed streams ``seed + 10_007 + round``, apart from the training tasks),
    the clone, then ``dagger_rounds`` rounds of DAgger (fly the clone, label its states with
    the demonstrator, refit on everything). Returns all labelled data and the fit errors."""
    obs, act = demonstrations(params, demonstrator, n_tasks=n_tasks, action_mode=action_mode,
                              seed=seed + 10_007)
    stats = clone(actor, obs, act, steps=steps, seed=seed)
    for r in range(1, dagger_rounds + 1):
        o2, a2 = demonstrations(params, demonstrator, n_tasks=n_tasks, action_mode=action_mode,
                                seed=seed + 10_007 + r, actor=actor)
        obs, act = torch.cat([obs, o2]), torch.cat([act, a2])
        stats = clone(actor, obs, act, steps=steps // 2, seed=seed + r)
    return obs, act, stats
