"""The committed models load and still fly as well as when they were committed.

Each default model (``vlc/models/<algo>_<profile>_n<N>_k<K>.pt``, the file ``load_allocator``
and the demo pick) flies 3 fixed held-out tasks (the head of ``vlc.alloc.train.heldout_tasks``,
the stream no training run draws) with a fixed CSI seed in the batched float32 env. The
feasible-slot fraction recorded when the model was committed (RECORDED, printed by
``python tests/vlc/alloc/test_models.py``) must be met within TOLERANCE: the run is
deterministic, so only a change of the env, the physics or the model moves it. TOLERANCE is
1.5 times the largest deviation from the recorded value measured for the twelve default
models when the numeric path is changed (the float64 per-slot ``decide()`` path of
vlc.experiments.evaluate instead of the float32 batched one) or the CSI draws are (seeds
6-9 instead of 5), per profile (measured for the models committed on 2026-12-15, the
common-beam action): physical at most 2 slots of 180 (N = 1), so 3; paper at most 6 (N = 10,
where a third of the slots sit at the edge of feasibility), so 9. The paper profile's
N = 1 models, like every allocator there, serve no slot (one LED cannot carry 30 users'
SIC ladder, docs/model.md), so for them the check is mostly that they load and fly.
A change to the physics or the env that is intended means re-recording, and usually
retraining.

The N = 10 physical model is also held to the product goal on the same tasks, measured
live: at least greedy's feasible fraction minus 0.02 and a lower mean total power.
"""

from __future__ import annotations

import numpy as np
import pytest

from vlc.alloc.meta_sac import evaluate_on_tasks
from vlc.alloc.policy import load_policy, model_path
from vlc.alloc.train import heldout_tasks
from vlc.params import profile

N_TASKS, CSI_SEED = 3, 5
TOLERANCE = {"physical": 3 / 180, "paper": 9 / 180}
# feasible-slot fraction on the 3 tasks, recorded at commit (see the module docstring)
RECORDED: dict[tuple[str, str, int], float] = {
    ("meta-sac", "physical", 1): 0.7000,
    ("meta-sac", "physical", 10): 0.8500,
    ("meta-sac", "physical", 20): 0.8833,
    ("meta-sac", "paper", 1): 0.0000,
    ("meta-sac", "paper", 10): 0.4111,
    ("meta-sac", "paper", 20): 0.8278,
    ("sac", "physical", 1): 0.7111,
    ("sac", "physical", 10): 0.8500,
    ("sac", "physical", 20): 0.8833,
    ("sac", "paper", 1): 0.0000,
    ("sac", "paper", 10): 0.4111,
    ("sac", "paper", 20): 0.8833,
}


def _params(prof: str, n: int):
    return profile(prof).with_(led={"n_leds": n})


def measure(algo: str, prof: str, n: int) -> dict[str, float]:
    params = _params(prof, n)
    pol = load_policy(model_path(algo, params), params)
    ev = evaluate_on_tasks(pol.actor, params, heldout_tasks(params, N_TASKS), pol.action_mode, seed=CSI_SEED)
    return {k: float(v.mean()) for k, v in ev.items()}


@pytest.mark.parametrize("key", sorted(RECORDED), ids=lambda k: f"{k[0]}-{k[1]}-n{k[2]}")
def test_committed_model_reaches_recorded_feasibility(key):
    algo, prof, n = key
    got = measure(algo, prof, n)["feasible"]
    assert got == pytest.approx(RECORDED[key], abs=TOLERANCE[prof]), (key, got)


def test_default_model_meets_greedy_on_fixed_tasks():
    from vlc.alloc.baselines import GreedyAllocator
    from vlc.experiments.evaluate import evaluate_allocators

    params = _params("physical", 10)
    tasks = heldout_tasks(params, N_TASKS)
    pol = load_policy(model_path("meta-sac", params), params)
    learned = evaluate_allocators([pol] * N_TASKS, params, tasks, seed=CSI_SEED).per_task
    greedy = evaluate_allocators([GreedyAllocator(params)] * N_TASKS, params, tasks, seed=CSI_SEED).per_task
    assert np.mean(learned["feasible"]) >= np.mean(greedy["feasible"]) - 0.02
    assert np.mean(learned["p_tot"]) < np.mean(greedy["p_tot"])


if __name__ == "__main__":  # print the numbers to record
    for a in ("meta-sac", "sac"):
        for prof, ns in (("physical", (1, 10, 20)), ("paper", (1, 10, 20))):
            for n in ns:
                try:
                    print(f'    ("{a}", "{prof}", {n}): {measure(a, prof, n)["feasible"]:.4f},')
                except Exception as exc:  # a missing model is reported, not fatal here
                    print(f"    # {a} {prof} N={n}: {exc}")
