"""Task model: the users' layout and mobility for one mission (DESIGN 4, the paper's task
distribution for meta-learning). :func:`sample_task` draws one task reproducibly from an
integer seed; :class:`TaskBatch` stacks tasks as torch tensors for the batched env."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vlc._backend import is_torch, torch  # torch imported on first use: tasks are drawn without it
from vlc.field import FieldConditions, sample_conditions
from vlc.params import SystemParams


@dataclass(frozen=True)
class Task:
    """One task: the users' layout and mobility for a mission (ENU metres, seconds).

    user_pos0_m: [K, 3] positions at slot 0; user_vel_m_s: [K, 3] constant walking
    velocities (z = 0); users stay in the square ``hotspot_center_m +- hotspot_half_m``
    (they bounce off its sides). uav_start_m: [3] where the mission starts and ends (home).
    seed: the integer the task was generated from (``sample_task`` is reproducible).
    conditions: the hidden field conditions (vlc/field.py) when the profile has them
    (``params.field_ranges``, the ``field`` profile), drawn from the same seed; else None.
    """

    seed: int
    uav_start_m: np.ndarray
    user_pos0_m: np.ndarray
    user_vel_m_s: np.ndarray
    hotspot_center_m: np.ndarray
    hotspot_half_m: float
    slot_s: float = 1.0
    conditions: FieldConditions | None = None

    @property
    def n_users(self) -> int:
        return int(self.user_pos0_m.shape[0])

    def user_positions_at(self, slot: int | float) -> np.ndarray:
        """User positions [K, 3] ENU m at slot ``slot`` (time ``slot * slot_s``)."""
        return _bounce(self.user_pos0_m, self.user_vel_m_s, float(slot) * self.slot_s,
                       self.hotspot_center_m, self.hotspot_half_m)


def _bounce(p0: Any, v: Any, t: Any, center: Any, half: Any) -> Any:
    """Walk at constant velocity, reflected inside the square ``center +- half`` (x, y);
    numpy or torch, ``p0, v [..., K, 3]``, ``t`` scalar or ``[..., 1, 1]``."""
    width = 2.0 * half
    lo = center - half
    u = p0 - lo + v * t
    m = u % (2.0 * width)
    refl = lo + width - abs(m - width) if not is_torch(m) else lo + width - (m - width).abs()
    # z (index 2) does not bounce: users walk on the ground plane
    if is_torch(refl):
        return torch.cat([refl[..., :2], (p0 + v * t)[..., 2:]], -1)
    return np.concatenate([refl[..., :2], (p0 + v * t)[..., 2:]], -1)


def sample_task(rng: np.random.Generator | int, params: SystemParams) -> Task:
    """Draw one task from the task distribution of ``params`` (``params.task``).

    The hotspot centre is uniform in a disc of radius ``hotspot_center_max_m`` around home
    (horizontally), the K users uniform in a disc of radius ``hotspot_radius_m`` around it
    at height ``optics.user_height_m``, each walking at a speed uniform in
    ``[0, user_speed_max_m_s]`` with a uniform heading, bouncing inside the hotspot's
    bounding square. The mission starts and ends at ``flight.home_m``. With
    ``params.field_ranges`` (the field profile) the task also carries its hidden conditions,
    :func:`vlc.field.sample_conditions` of the same seed (a separate stream: the users are
    the physical profile's for that seed).

    ``rng``: a numpy Generator (one integer is drawn from it) or an integer seed; the task
    depends only on that integer, so ``sample_task(seed)`` is reproducible anywhere (the
    companion's demo uses it to simulate its users).
    """
    if isinstance(rng, np.random.Generator):
        seed = int(rng.integers(0, 2**62))
    elif isinstance(rng, int | np.integer) and not isinstance(rng, bool):
        seed = int(rng)
    else:
        raise ValueError(f"rng must be a numpy Generator or an int seed, got {type(rng).__name__}")
    g = np.random.default_rng(seed)
    tp, k = params.task, params.comm.n_users
    home = np.asarray(params.flight.home_m, dtype=float)

    def disc(radius: float, n: int) -> np.ndarray:
        r = radius * np.sqrt(g.uniform(0.0, 1.0, n))
        a = g.uniform(0.0, 2.0 * np.pi, n)
        return np.stack([r * np.cos(a), r * np.sin(a)], -1)

    center = np.array([*(home[:2] + disc(tp.hotspot_center_max_m, 1)[0]), params.optics.user_height_m])
    xy = center[:2] + disc(tp.hotspot_radius_m, k)
    pos0 = np.concatenate([xy, np.full((k, 1), params.optics.user_height_m)], -1)
    speed = g.uniform(0.0, tp.user_speed_max_m_s, k)
    head = g.uniform(0.0, 2.0 * np.pi, k)
    vel = np.stack([speed * np.cos(head), speed * np.sin(head), np.zeros(k)], -1)
    return Task(seed=seed, uav_start_m=home.copy(), user_pos0_m=pos0, user_vel_m_s=vel,
                hotspot_center_m=center, hotspot_half_m=float(tp.hotspot_radius_m),
                slot_s=params.flight.slot_s,
                conditions=sample_conditions(seed, params) if params.field_ranges is not None else None)


@dataclass(frozen=True)
class ConditionBatch:
    """The field conditions (:class:`vlc.field.FieldConditions`) of ``B`` tasks as torch
    tensors: weight_n [B] all-up weight, drag_area_m2 [B], wind_mean_m_s [B, 2],
    wind_estimate_m_s [B, 2] (what the autopilot reports), csi_error_rel [B], noise_rel [B], and the gust
    modes gust_omega [B, 2, M], gust_phase [B, 2, M], gust_axes [B, 2, 2], gust_amp [B]
    (FieldConditions._gust_modes), so that :meth:`wind_at` equals ``FieldConditions.wind_at``."""

    weight_n: torch.Tensor
    drag_area_m2: torch.Tensor
    wind_mean_m_s: torch.Tensor
    wind_estimate_m_s: torch.Tensor
    csi_error_rel: torch.Tensor
    noise_rel: torch.Tensor
    gust_omega: torch.Tensor
    gust_phase: torch.Tensor
    gust_axes: torch.Tensor
    gust_amp: torch.Tensor

    @classmethod
    def from_conditions(cls, conds: list[FieldConditions], params: SystemParams,
                        dtype: torch.dtype) -> ConditionBatch:
        from vlc.field import N_GUST_MODES

        def st(x: list[Any]) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=float), dtype=dtype)

        modes = [c._gust_modes for c in conds]
        return cls(weight_n=st([c.weight_n(params.rotor) for c in conds]),
                   drag_area_m2=st([c.drag_area_m2 for c in conds]),
                   wind_mean_m_s=st([c.wind_mean_m_s for c in conds]),
                   wind_estimate_m_s=st([np.add(c.wind_mean_m_s, c.wind_estimate_error_m_s) for c in conds]),
                   csi_error_rel=st([c.csi_error_rel for c in conds]),
                   noise_rel=st([c.noise_rel for c in conds]),
                   gust_omega=st([m[0] for m in modes]), gust_phase=st([m[1] for m in modes]),
                   gust_axes=st([m[2] for m in modes]),
                   gust_amp=st([c.gust_std_m_s * np.sqrt(2.0 / N_GUST_MODES) for c in conds]))

    def wind_at(self, t_s: torch.Tensor | float) -> torch.Tensor:
        """True wind [B, 2] at time ``t_s`` (scalar) or [B, S, 2] at times ``t_s`` [S]."""
        t = torch.as_tensor(t_s, dtype=self.gust_omega.dtype)
        if t.ndim == 0:
            comp = self.gust_amp[:, None] * torch.cos(t * self.gust_omega + self.gust_phase).sum(-1)  # [B, 2]
            return self.wind_mean_m_s + torch.einsum("ba,bae->be", comp, self.gust_axes)
        arg = t[None, :, None, None] * self.gust_omega[:, None] + self.gust_phase[:, None]  # [B, S, 2, M]
        comp = self.gust_amp[:, None, None] * torch.cos(arg).sum(-1)  # [B, S, 2]
        return self.wind_mean_m_s[:, None, :] + torch.einsum("bsa,bae->bse", comp, self.gust_axes)

    def select(self, idx: torch.Tensor) -> ConditionBatch:
        return ConditionBatch(**{f: getattr(self, f)[idx] for f in self.__dataclass_fields__})


@dataclass(frozen=True)
class TaskBatch:
    """``B`` tasks stacked as torch tensors (see :class:`Task`): user_pos0_m [B, K, 3],
    user_vel_m_s [B, K, 3], hotspot_center_m [B, 3], hotspot_half_m [B], uav_start_m [B, 3];
    ``conditions``: their field conditions (:class:`ConditionBatch`) when every task has
    them, else None."""

    seeds: tuple[int, ...]
    uav_start_m: torch.Tensor
    user_pos0_m: torch.Tensor
    user_vel_m_s: torch.Tensor
    hotspot_center_m: torch.Tensor
    hotspot_half_m: torch.Tensor
    slot_s: float
    conditions: ConditionBatch | None = None

    @classmethod
    def from_tasks(cls, tasks: list[Task], dtype: torch.dtype | None = None,
                   params: SystemParams | None = None) -> TaskBatch:
        """Stack ``tasks``; their conditions too when every task has some (``params`` gives
        the airframe's base weight; the physical rotor when None)."""
        if not tasks:
            raise ValueError("TaskBatch needs at least one task")
        dtype = torch.float32 if dtype is None else dtype
        has = [t.conditions is not None for t in tasks]
        if any(has) and not all(has):
            raise ValueError("TaskBatch: some tasks have field conditions and some do not")
        conds = None
        if all(has):
            from vlc.params import physical

            conds = ConditionBatch.from_conditions([t.conditions for t in tasks],  # type: ignore[misc]
                                                   params or physical(), dtype)

        def st(name: str) -> torch.Tensor:
            return torch.as_tensor(np.stack([np.asarray(getattr(t, name), float) for t in tasks]), dtype=dtype)

        return cls(seeds=tuple(t.seed for t in tasks), uav_start_m=st("uav_start_m"),
                   user_pos0_m=st("user_pos0_m"), user_vel_m_s=st("user_vel_m_s"),
                   hotspot_center_m=st("hotspot_center_m"),
                   hotspot_half_m=torch.tensor([t.hotspot_half_m for t in tasks], dtype=dtype),
                   slot_s=tasks[0].slot_s, conditions=conds)

    def __len__(self) -> int:
        return len(self.seeds)

    def user_positions_at(self, slot: int) -> torch.Tensor:
        """User positions [B, K, 3] at slot ``slot``."""
        return _bounce(self.user_pos0_m, self.user_vel_m_s, float(slot) * self.slot_s,
                       self.hotspot_center_m[:, None, :], self.hotspot_half_m[:, None, None])

    def select(self, idx: torch.Tensor) -> TaskBatch:
        """The tasks at indices ``idx`` [B'] (long)."""
        il = idx.tolist()
        return TaskBatch(seeds=tuple(self.seeds[i] for i in il), uav_start_m=self.uav_start_m[idx],
                         user_pos0_m=self.user_pos0_m[idx], user_vel_m_s=self.user_vel_m_s[idx],
                         hotspot_center_m=self.hotspot_center_m[idx],
                         hotspot_half_m=self.hotspot_half_m[idx], slot_s=self.slot_s,
                         conditions=None if self.conditions is None else self.conditions.select(idx))


def sample_tasks(rng: np.random.Generator, params: SystemParams, n: int) -> list[Task]:
    """``n`` tasks, the same as ``n`` successive :func:`sample_task` calls on ``rng``."""
    return [sample_task(rng, params) for _ in range(n)]
