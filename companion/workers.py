"""The policy and the planner in their own worker threads, awaited with a budget.

No blocking call runs in the event loop: :class:`Decider` runs the policy's ``decide()``
and :class:`PlannerWorker` the planner's solve, each in one worker thread. A call still
running from an earlier slot makes this slot's call a failure ("busy"): never queue.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from companion.clock import Clock
from companion.slot_record import check_allocation


class _OneThread:
    """One worker thread that runs one call at a time; ``busy`` while a call runs."""

    def __init__(self, name: str) -> None:
        self._exec = ThreadPoolExecutor(1, thread_name_prefix=name)
        self._busy = False

    def close(self) -> None:
        self._exec.shutdown(wait=False, cancel_futures=True)

    def _submit(self, fn: Callable[[], Any]) -> asyncio.Future[Any]:
        """Run ``fn`` in the thread; the future is shielded by the caller's waits."""
        self._busy = True
        fut = asyncio.get_running_loop().run_in_executor(self._exec, fn)

        def _done(f: Any) -> None:
            self._busy = False
            if not f.cancelled():
                f.exception()  # retrieved: a call that overran and then raised is not "never retrieved"

        fut.add_done_callback(_done)
        return fut


class Decider(_OneThread):
    """Policy decision within the slot budget; greedy when it fails, overruns or is busy."""

    def __init__(self, allocator: Any, fallback: Any, clock: Clock, budget_ms: float,
                 on_fallback: Callable[[str], None]) -> None:
        super().__init__("allocator")
        self.allocator = allocator
        self.fallback = fallback
        self.clock = clock
        self.budget_ms = budget_ms
        self.on_fallback = on_fallback
        self.decision_ms: list[float] = []
        self.fallbacks: dict[str, int] = {}

    async def decide(self, obs: Any) -> tuple[Any, float, str]:
        """(allocation, decision ms (wall), fallback reason or '')."""
        budget_wall_s = self.clock.wall(self.budget_ms / 1000.0)
        reason = ""
        alloc = None
        t0 = time.perf_counter()
        if self._busy:
            reason = "busy"
        else:
            fut = self._submit(lambda: self.allocator.decide(obs))
            try:
                alloc = await asyncio.wait_for(asyncio.shield(fut), budget_wall_s)
                bad = check_allocation(alloc, obs)
                if bad:
                    reason, alloc = f"invalid: {bad}", None
            except TimeoutError:
                reason = "overrun"
            except Exception as exc:  # any policy bug: greedy for this slot
                reason = f"error: {type(exc).__name__}: {exc}"[:200]
        decision_ms = (time.perf_counter() - t0) * 1000.0
        if alloc is None:
            alloc = self.fallback.decide(obs)
            key = reason.split(":")[0]
            self.fallbacks[key] = self.fallbacks.get(key, 0) + 1
            self.on_fallback(reason)
        self.decision_ms.append(decision_ms)
        return alloc, decision_ms, reason


    async def decide_aside(self, obs: Any, timeout_s: float) -> Any:
        """One more decision of the policy, outside the slot's budget, fallbacks and
        statistics, in the same worker thread (a counterfactual: at the plan's position);
        None when the thread is busy, the call fails or its result is invalid."""
        if self._busy:
            return None
        try:
            alloc = await self.clock.wait_for(self._submit(lambda: self.allocator.decide(obs)), timeout_s)
        except Exception:  # the flight's own decision is unaffected: just no counterfactual
            return None
        return alloc if not check_allocation(alloc, obs) else None


class PlannerWorker(_OneThread):
    """The planner in its worker thread, bounded by a deadline in mission time."""

    def __init__(self, planner: Any, clock: Clock, home_m: np.ndarray,
                 on_failure: Callable[[str], None]) -> None:
        super().__init__("planner")
        self.planner = planner
        self.clock = clock
        self.home_m = home_m
        self.on_failure = on_failure
        self.planner_ms: list[float] = []

    async def plan(self, pos: np.ndarray, vel: np.ndarray, slots_left: int, wish: Any,
                   deadline_s: float, acc_m_s2: Any = None) -> tuple[Any, float, str]:
        """(trajectory or None, solve ms (wall), status)."""
        t0 = time.perf_counter()
        traj: Any = None
        if self._busy:
            status = "busy"
        else:
            fut = self._submit(lambda: self.planner.plan(
                pos, vel, self.home_m, slots_left, wish_vel_m_s=np.asarray(wish, float),
                acc_m_s2=acc_m_s2))
            try:
                traj = await asyncio.wait_for(asyncio.shield(fut),
                                              max(0.0, self.clock.wall(deadline_s - self.clock.now())))
                status = str(getattr(traj, "status", "ok"))
                if not np.all(np.isfinite(np.asarray(traj.pos_m))):
                    traj, status = None, "error: trajectory with non-finite positions"
            except TimeoutError:
                traj, status = None, "timeout"
            except Exception as exc:  # PlannerError or any bug: hold for this slot
                traj, status = None, f"error: {type(exc).__name__}: {exc}"[:200]
        ms = (time.perf_counter() - t0) * 1000.0
        if traj is not None:
            self.planner_ms.append(ms)
        else:
            self.on_failure(status)
        return traj, ms, status
