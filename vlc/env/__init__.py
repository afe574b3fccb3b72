"""The MDP of DESIGN 4: a Gymnasium environment and its batched torch twin.

Modules, in the paper's order: :mod:`vlc.env.tasks` (task model), :mod:`vlc.env.spaces`
(observation, action decoding), :mod:`vlc.env.projection` (trajectory constraints),
:mod:`vlc.env.reward`, :mod:`vlc.env.batched` (the torch twin) and :mod:`vlc.env.gym_env`.
Everything public is re-exported here.

One episode is one mission of ``L = params.flight.n_slots`` slots (tau each) that starts
at home (``params.flight.home_m``, ENU) and must end there. A *task* fixes the user
layout and the users' mobility (:func:`sample_task`); the CSI noise is drawn per slot.

Slot ``l`` (``slots_left = L - l``):

1. The agent observes the imperfect CSI ``h_hat(l)`` at the UAV position ``q(l)`` with
   the users at ``task.user_positions_at(l)`` (their reported positions too), its node
   velocity and the time to go (:func:`encode_observation`: log-scaled CSI, relative user
   positions, position, velocity, time to go, return slack).
2. It acts with a vector in ``[-1, 1]^D`` (:func:`decode_action`): LED scores ``[N]``
   (the top ``N_a`` glow, the others are off), a wished velocity ``[3]`` (scaled to
   V_max), then either the full precoder ``[N*K]`` (``action_mode="full"``, the paper's
   W, each LED row scaled into C3), per-user powers ``[K]`` on matched-filter beams
   (``action_mode="structured"``, DESIGN 4's structured variant) or per-user SINR margins
   ``[K]`` on greedy's common beam with admission, the LED scores then residuals on
   greedy's LED votes (``action_mode="common-beam"``, the committed models'; vlc/env/beam.py).
3. The wished velocity is projected (:func:`project_velocity`) onto what the trajectory
   constraints allow: |v| <= V_max (C7), |v - v(l-1)| <= a_max tau (C6), the box with the
   planner's margin (C5, braking in time) and "still able to get home in the slots
   left". The projection is the cheap twin of the CasADi planner's constraint set; the
   wish itself is first limited to what the companion's planner flies
   (``FlightParams.plan_speed_fraction`` and ``plan_accel_fraction`` of V_max and a_max).
4. The slot is scored by :func:`vlc.system.evaluate_slot` (the only physics used here),
   then ``q(l+1) = q(l) + v(l) tau`` (C4).

Actuation delay (``FlightParams.actuation_delay_slots = 1``, the physical profile; the
paper's MDP has 0): the companion applies the LEDs at once but flies a velocity wish from
the next slot boundary, where its plan starts (companion/slots.py). The MDP does the same:
slot ``l`` flies the wish of slot ``l - 1`` (projected when it was made; slot 0 hovers), and
the observation's position, velocity and slots left are those of the next slot boundary,
where the wish will act (known exactly: the current slot's motion is committed), while the
CSI and the users are this slot's. The companion gives the allocator the same state (its
plan start), so the MDP's decision problem is the closed loop's.

Reward (erratum E2): ``-(P_tot - P_lo) / (P_ref - P_lo)`` when every constraint holds, with
``P_ref = max_{|v| <= V_max} P_prop(v) + P_max`` and ``P_lo`` the least P_tot of any slot
(:mod:`vlc.env.reward`), so that every feasible reward lies in ``[-1, 0]``; otherwise ``-(1 + INFEASIBLE_GAP) - log1p(sum of normalised violations)``,
strictly below every feasible reward and graded by how much is violated.

:class:`BatchedUavVlcEnv` steps ``B`` missions at once in torch (training, evaluation);
:class:`UavVlcEnv` (Gymnasium id ``"UavVlc-v0"``) is a single mission, a thin shell over
the batched env with ``B = 1`` in float64, so the two give the same numbers.
"""

import importlib
from typing import TYPE_CHECKING, Any

# Lazy: the task model and the spaces' sizes are used on the flight path without torch or
# gymnasium (vlc.alloc.policy, companion.users); the envs import them on first use.
_WHERE = {
    "ACTION_MODES": "vlc.env.spaces",
    "ActionMode": "vlc.env.spaces",
    "BISECTIONS": "vlc.env.projection",
    "BatchedUavVlcEnv": "vlc.env.batched",
    "DYKSTRA_ITERS": "vlc.env.projection",
    "ENV_ID": "vlc.env.gym_env",
    "EnvConstants": "vlc.env.spaces",
    "INFEASIBLE_GAP": "vlc.env.reward",
    "REACH_TOL_M": "vlc.env.projection",
    "Task": "vlc.env.tasks",
    "TaskBatch": "vlc.env.tasks",
    "UavVlcEnv": "vlc.env.gym_env",
    "action_dim": "vlc.env.spaces",
    "allocation_from_action": "vlc.env.spaces",
    "decode_action": "vlc.env.spaces",
    "encode_observation": "vlc.env.spaces",
    "fastest_speed": "vlc.env.reward",
    "observation_dim": "vlc.env.spaces",
    "observation_vector": "vlc.env.spaces",
    "project_velocity": "vlc.env.projection",
    "return_margin_slots": "vlc.env.projection",
    "reward_from_metrics": "vlc.env.reward",
    "sample_task": "vlc.env.tasks",
    "sample_tasks": "vlc.env.tasks",
}

if TYPE_CHECKING:
    from vlc.env.batched import BatchedUavVlcEnv
    from vlc.env.gym_env import ENV_ID, UavVlcEnv
    from vlc.env.projection import (
        BISECTIONS,
        DYKSTRA_ITERS,
        REACH_TOL_M,
        project_velocity,
        return_margin_slots,
    )
    from vlc.env.reward import INFEASIBLE_GAP, fastest_speed, reward_from_metrics
    from vlc.env.spaces import (
        ACTION_MODES,
        ActionMode,
        EnvConstants,
        action_dim,
        allocation_from_action,
        decode_action,
        encode_observation,
        observation_dim,
        observation_vector,
    )
    from vlc.env.tasks import Task, TaskBatch, sample_task, sample_tasks


__all__ = [
    "ACTION_MODES",
    "BISECTIONS",
    "DYKSTRA_ITERS",
    "ENV_ID",
    "INFEASIBLE_GAP",
    "REACH_TOL_M",
    "ActionMode",
    "BatchedUavVlcEnv",
    "EnvConstants",
    "Task",
    "TaskBatch",
    "UavVlcEnv",
    "action_dim",
    "allocation_from_action",
    "decode_action",
    "encode_observation",
    "fastest_speed",
    "observation_dim",
    "observation_vector",
    "project_velocity",
    "return_margin_slots",
    "reward_from_metrics",
    "sample_task",
    "sample_tasks",
]

try:  # the Gymnasium id, registered without importing the env (or torch) until gym.make
    import gymnasium as _gym
except ImportError:  # the flight install has no gymnasium
    pass
else:
    if "UavVlc-v0" not in _gym.registry:
        _gym.register(id="UavVlc-v0", entry_point="vlc.env.gym_env:UavVlcEnv")


def __getattr__(name: str) -> Any:
    try:
        mod = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'vlc.env' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
