"""``uav-vlc evaluate --adapt K``: adaptation between sorties on held-out tasks (docs/field.md).

Per held-out task (the stream of :func:`vlc.experiments.evaluate.held_out_tasks`): sortie 1
is flown by the policy as it is (CSI draws of seed + :data:`SORTIE1_OFFSET`), its slots
recorded as the companion records them (vlc/alloc/adapt.py: the power is the slot's true
propulsion power, what the battery telemetry measures); then K updates on that one sortie
(:func:`vlc.alloc.adapt.adapt_policy`: the context inner loop of a Meta-SAC policy with a
context, SAC updates otherwise); then sortie 2, the scored one, with the same CSI draws as
``uav-vlc evaluate`` without ``--adapt`` (so K = 0 gives the plain evaluation's numbers).
``orbit-fit`` is the simple adaptive heuristic (vlc/alloc/orbit_fit.py): sortie 1 flies the
tuned orbit, K >= 1 fits weight and drag to sortie 1 and flies the circle the fitted model
says is best.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from vlc.params import SystemParams

SORTIE1_OFFSET = 7919  # CSI seed offset of the first (adaptation) sortie


def evaluate_adapted(spec: str, params: SystemParams, n_tasks: int, seed: int, k: int, *,
                     clock: Callable[[], float] | None = None,
                     on_slot: Callable[[int, int], None] | None = None) -> Any:
    from vlc.experiments.evaluate import (
        EvaluationError,
        evaluate_allocators,
        held_out_tasks,
        make_allocator,
    )

    if k < 0:
        raise EvaluationError(f"--adapt must be >= 0, got {k}")
    tasks = held_out_tasks(params, n_tasks, seed)
    base: Any = make_allocator("orbit" if spec == "orbit-fit" else spec, params, seed=seed)
    if spec != "orbit-fit" and not hasattr(base, "critic_state"):
        raise EvaluationError(f"--adapt needs a learned policy or orbit-fit, got {spec!r}")
    recs: list[list[dict[str, Any]]] = [[] for _ in tasks]
    s1 = evaluate_allocators([base] * len(tasks), params, tasks, seed=seed + SORTIE1_OFFSET, records=recs)
    adapted: list[Any] = []
    for t, r in zip(tasks, recs, strict=True):
        if k == 0:
            adapted.append(base)
        elif spec == "orbit-fit":
            from vlc.alloc.orbit_fit import best_circle, fitted_conditions

            adapted.append(best_circle(t, fitted_conditions(t, r, params), params, seed=seed))
        else:
            from vlc.alloc.adapt import adapt_policy

            adapted.append(adapt_policy(base, [r], steps=k, seed=int(t.seed % (2**31))))
    res = evaluate_allocators(adapted, params, tasks, seed=seed, clock=clock, on_slot=on_slot)
    res.policy = spec
    res.extra = {"adapt": {"k": int(k), "protocol": "one earlier sortie of the same task, then the scored one",
                           "sortie1": s1.per_task}}
    return res
