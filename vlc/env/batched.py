"""The batched torch environment: ``B`` missions stepped together (training, evaluation)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from vlc.alloc.types import Observation
from vlc.channel import estimate, los_gain
from vlc.env.projection import project_velocity
from vlc.env.reward import reward_from_metrics
from vlc.env.spaces import (
    ActionMode,
    EnvConstants,
    _check_mode,
    action_dim,
    decode_action,
    encode_observation,
    observation_dim,
    receiver_feedback,
)
from vlc.env.tasks import Task, TaskBatch, sample_tasks
from vlc.field import propulsion_power_field_w
from vlc.params import SystemParams
from vlc.system import evaluate_slot

FIELD_SUBSTEPS = 4  # instants per slot at which the field profile's gusts are sampled for the power


class BatchedUavVlcEnv:
    """``n_envs`` missions stepped together in torch (no Python loop over the batch).

    ``reset(tasks)`` starts every mission at home on the given tasks (sampled from the
    env's generator when None) and returns observations [B, O]; ``step(action [B, D])``
    returns ``(obs [B, O], reward [B], done [B] bool, info)`` where ``info`` holds the
    slot's :class:`~vlc.system.SlotMetrics` (``info["metrics"]``), the executed velocity,
    the position and the CSI. All missions are synchronous (L slots); after ``done`` call
    ``reset`` again.
    """

    def __init__(self, params: SystemParams, n_envs: int, *, action_mode: ActionMode = "full",
                 dtype: torch.dtype = torch.float32, seed: int = 0) -> None:
        _check_mode(action_mode)
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.params = params
        self.c = EnvConstants.from_params(params)
        self.n_envs = int(n_envs)
        self.action_mode: ActionMode = action_mode
        self.dtype = dtype
        self.obs_dim = observation_dim(params)
        # info["feedback"] [B, K] (receiver_feedback) on the field profiles, where it can tell a sortie
        self.feedback_dim = params.comm.n_users if self.c.has_field else 0
        self.act_dim = action_dim(params, action_mode)
        self.gen = torch.Generator().manual_seed(int(seed))
        self.task_rng = np.random.default_rng(int(seed))
        self.led_dirs = torch.as_tensor(self.c.led_dirs, dtype=dtype)
        fl = params.flight
        self.delay = int(fl.actuation_delay_slots)
        # the limits the companion's planner flies a wish with (FlightParams plan_*_fraction)
        self.wish_limits = (None if (fl.plan_speed_fraction, fl.plan_accel_fraction) == (1.0, 1.0)
                            else (fl.v_max_m_s * fl.plan_speed_fraction, fl.a_max_m_s2 * fl.plan_accel_fraction))
        self.tasks: TaskBatch | None = None
        self.noise_rel: torch.Tensor | None = None  # set by reset()
        self.slot = 0

    # -- state
    def reset(self, tasks: list[Task] | TaskBatch | None = None,
              seed: int | None = None) -> torch.Tensor:
        if seed is not None:
            self.gen.manual_seed(int(seed))
            self.task_rng = np.random.default_rng(int(seed))
        if tasks is None:
            tasks = sample_tasks(self.task_rng, self.params, self.n_envs)
        tb = tasks if isinstance(tasks, TaskBatch) else TaskBatch.from_tasks(tasks, self.dtype, self.params)
        if len(tb) != self.n_envs:
            raise ValueError(f"reset got {len(tb)} tasks for n_envs={self.n_envs}")
        if self.c.has_field and tb.conditions is None:
            raise ValueError("the field profile needs tasks with conditions (sample_task with this profile)")
        if tb.user_pos0_m.shape[1] != self.c.n_users:
            raise ValueError(f"tasks have K={tb.user_pos0_m.shape[1]} users, params say {self.c.n_users}")
        self.tasks = tb
        # the receivers' noise over the design sigma^2 [B] (field conditions with ambient light), else
        # None: the design noise
        cond = tb.conditions if self.c.has_field else None
        self.noise_rel = None if cond is None or bool((cond.noise_rel == 1.0).all()) else cond.noise_rel
        self.slot = 0
        self.pos = tb.uav_start_m.clone()
        self.vel = torch.zeros(self.n_envs, 3, dtype=self.dtype)  # node velocity (what the autopilot reports)
        self.vel_mean = torch.zeros(self.n_envs, 3, dtype=self.dtype)  # previous slot's mean velocity
        # actuation delay 1: this slot's (already projected) mean and end-node velocity, from
        # the previous slot's wish (slot 0: the hover the mission starts from)
        self.next_mean = torch.zeros(self.n_envs, 3, dtype=self.dtype)
        self.next_node = torch.zeros(self.n_envs, 3, dtype=self.dtype)
        self._measure()
        return self._obs()

    def _measure(self) -> None:
        assert self.tasks is not None
        self.users = self.tasks.user_positions_at(self.slot)
        self.h_true = los_gain(self.pos, self.users, self.led_dirs, self.params.optics, validate=False)
        cond = self.tasks.conditions if self.c.has_field else None
        self.h_hat = estimate(self.h_true, self.gen, self.params.optics, validate=False,
                              delta=None if cond is None else cond.csi_error_rel)

    def slots_left(self) -> torch.Tensor:
        return torch.full((self.n_envs,), float(self.params.flight.n_slots - self.slot), dtype=self.dtype)

    def decision_state(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(position [B, 3], node velocity [B, 3], slots left [B]) the velocity wish acts from:
        now without actuation delay; with it, the next slot boundary, where this slot's
        committed motion ends (the companion's plan start, companion/slots.py), with the slots
        left from there. The last slot (nothing left to plan) observes the state now."""
        left = self.slots_left()
        if self.delay and self.slot < self.params.flight.n_slots - 1:
            return self.pos + self.params.flight.slot_s * self.next_mean, self.next_node, left - 1.0
        return self.pos, self.vel, left

    def wind_estimate(self) -> torch.Tensor | None:
        """The autopilot's wind estimates [B, 2] (field conditions), else None."""
        if not self.c.has_field or self.tasks is None or self.tasks.conditions is None:
            return None
        return self.tasks.conditions.wind_estimate_m_s

    def _obs(self) -> torch.Tensor:
        pos, vel, left = self.decision_state()
        return encode_observation(self.h_hat, pos, vel, left, self.c, self.users, self.wind_estimate())

    def observation(self, i: int = 0) -> Observation:
        """Mission ``i``'s current :class:`Observation` (numpy, what ``decide()`` sees)."""
        pos, vel, left = self.decision_state()
        wind = self.wind_estimate()
        return Observation(csi_hat=self.h_hat[i].double().numpy(), uav_pos_m=pos[i].double().numpy(),
                           uav_vel_m_s=vel[i].double().numpy(), slots_left=int(left[i]),
                           user_pos_m=self.users[i].double().numpy(),
                           wind_estimate_m_s=None if wind is None else wind[i].double().numpy())

    # -- dynamics
    def field_power(self, v: torch.Tensor) -> torch.Tensor | None:
        """This slot's propulsion power [B] flying the mean ground velocity ``v`` [B, 3] in the
        tasks' wind (field conditions; None otherwise): Zeng's P at the airspeed with each
        task's weight and drag area (vlc/field.py), averaged over FIELD_SUBSTEPS instants of
        the slot (the gusts change within it)."""
        if not self.c.has_field:
            return None
        cond = None if self.tasks is None else self.tasks.conditions
        if cond is None:
            raise RuntimeError("field profile without per-task conditions: call reset() with field tasks first")
        tau = self.params.flight.slot_s
        t = (self.slot + (torch.arange(FIELD_SUBSTEPS, dtype=self.dtype) + 0.5) / FIELD_SUBSTEPS) * tau
        wind = cond.wind_at(t)  # [B, S, 2]
        air = torch.linalg.vector_norm(v[:, None, :2] - wind, dim=-1)
        p = propulsion_power_field_w(air, cond.weight_n[:, None], cond.drag_area_m2[:, None], self.params.rotor)
        return p.mean(-1)

    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """One slot for every mission with raw actions [B, D] in [-1, 1]."""
        if self.tasks is None:
            raise RuntimeError("call reset() before step()")
        if action.shape != (self.n_envs, self.act_dim):
            raise ValueError(f"action must have shape ({self.n_envs}, {self.act_dim}), got {tuple(action.shape)}")
        state = None
        if self.action_mode == "orbit-residual":
            pos, vel, left = self.decision_state()
            state = (pos, vel, left, self.users)
        w, mask, v_wish, order = decode_action(action.to(self.dtype), self.h_hat, self.c, self.action_mode, state)
        return self.step_decoded(w, mask, v_wish, order)

    def step_decoded(self, precoder_a: torch.Tensor, led_mask: torch.Tensor, v_wish: torch.Tensor,
                     order: torch.Tensor | None = None, i_dc_a: float | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """One slot with decoded decisions: W [B, N, K] A, mask [B, N], v_wish [B, 3] m/s,
        optional SIC order [B, K] and DC bias (default: the hybrid-dimming I_DC)."""
        if self.tasks is None:
            raise RuntimeError("call reset() before step()")
        if self.slot >= self.params.flight.n_slots:
            raise RuntimeError("the mission is over (done); call reset()")
        tau = self.params.flight.slot_s
        if self.delay:  # fly the previous slot's wish; this wish acts from the next boundary
            v, v_node = self.next_mean, self.next_node
            nxt = self.pos + v * tau
            left = self.slots_left() - 1.0
            if float(left.min()) >= 1.0:
                self.next_mean, self.next_node = project_velocity(v_wish.to(self.dtype), v_node, nxt, left,
                                                                  self.c, self.wish_limits)
            else:
                self.next_mean, self.next_node = torch.zeros_like(v), torch.zeros_like(v)
        else:
            v, v_node = project_velocity(v_wish.to(self.dtype), self.vel, self.pos, self.slots_left(), self.c,
                                         self.wish_limits)
            nxt = self.pos + v * tau
        speed = torch.linalg.vector_norm(v[:, :2], dim=-1)
        m = evaluate_slot(self.h_true, self.h_hat, precoder_a.to(self.dtype), led_mask.to(self.dtype),
                          self.c.i_dc_a if i_dc_a is None else i_dc_a, self.params,
                          speed_m_s=speed, pos_m=self.pos, vel_m_s=v, prev_vel_m_s=self.vel_mean,
                          next_pos_m=nxt, order=order, p_prop_w=self.field_power(v),
                          noise_rel=self.noise_rel, validate=False)
        r = reward_from_metrics(m, self.c)
        info = {"metrics": m, "pos_m": self.pos, "vel_m_s": v, "v_wish_m_s": v_wish,
                "h_true": self.h_true, "h_hat": self.h_hat, "users_m": self.users,
                "precoder_a": precoder_a, "led_mask": led_mask, "slot": self.slot}
        if self.feedback_dim:
            info["feedback"] = receiver_feedback(m.rates_bit_s_hz, self.c)
        self.pos, self.vel, self.vel_mean = nxt, v_node, v
        self.slot += 1
        done = torch.full((self.n_envs,), self.slot >= self.params.flight.n_slots)
        self._measure()
        return self._obs(), r, done, info
