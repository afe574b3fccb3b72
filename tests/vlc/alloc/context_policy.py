"""A small context policy file for the adaptation tests (untrained weights: they test plumbing)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from vlc.alloc.cavia import CaviaConfig, ContextAgent
from vlc.alloc.policy import save_policy
from vlc.env import BatchedUavVlcEnv


def save_context_policy(path: Path, params, feedback: bool = False) -> Path:  # type: ignore[no-untyped-def]
    """Write a Meta-SAC policy with a 4-entry context for ``params`` to ``path``; with
    ``feedback`` its reward model also predicts the receivers' feedback."""
    env = BatchedUavVlcEnv(params, 1, action_mode="orbit-residual")
    cfg = CaviaConfig(hidden=(32, 32), context_dim=4, action_mode="orbit-residual", feedback=feedback)
    torch.manual_seed(0)
    agent = ContextAgent(env.obs_dim, env.act_dim, cfg, n_fb=env.feedback_dim if feedback else 0)
    save_policy(path, agent.actor, params, algo="meta-sac", action_mode="orbit-residual", hidden=cfg.hidden,
                critic=agent.sac.critic, log_alpha=0.0, context=np.zeros(4),
                extra={"reward_model": agent.reward_model.state_dict(), "log_beta": agent.log_beta.detach(),
                       "cavia": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}})
    return path
