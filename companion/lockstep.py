"""Lock-step mission time with a simulator: same seed, same mission, same records.

Against ``python -m sitl_mock --lockstep`` (``uav-vlc demo --lockstep``, ``[link] lockstep``)
the simulated vehicle's time does not run on its own: the companion says how far it may
go. The companion's event loop (:class:`LockstepLoop`) keeps a virtual clock that stands
still while anything is ready to run (a callback, a received frame, a policy decision or a
planner solve in a worker thread). When nothing is, and the next timer is due at ``T``, the
loop asks the simulator to step to ``min(T, now + MAX_STEP_S)`` with a MAVLink ``TIMESYNC``
request (``tc1 = 0``, ``ts1`` = that time in ns of simulator time, which starts at 0 when
lock-step starts; to any other autopilot an ordinary time-sync request), and moves its clock there only when the answer (``tc1 != 0``, the same ``ts1``)
is back. :class:`Lockstep` holds every frame received since the last answer and hands them
to the link's listeners all at once when the clock has moved to the answered time, so what the companion sees at
each instant depends on mission time only, never on how the operating system scheduled the
two processes or how it batched their datagrams.

So with the same seed two runs produce the same slot records (all but the wall-clock
columns: ``wall_unix_s``, ``decision_ms``, ``planner_ms``), on a loaded machine as on an idle
one; computing costs no mission time (a decision never overruns its budget). Mission time
runs as fast as the two processes compute, not at a fixed speed-up.

Before a lock-step link is attached, and after the simulator has not answered for
:data:`LOST_AFTER_S` wall seconds (it died, or was never started), the loop's clock follows
wall time like any asyncio loop, so start-up timeouts and the link-loss failsafe still work.
"""

from __future__ import annotations

import asyncio
import logging
import selectors
import threading
import time
from collections.abc import Callable, Coroutine
from typing import Any

log = logging.getLogger(__name__)

MIN_STEP_S = 1e-6  # the shortest wait that takes mission time
MAX_STEP_S = 0.02  # one step of the mock's physics: the vehicle never runs ahead of our setpoints
RESEND_S = 0.5  # wall seconds without an answer before the request is sent again (lost datagram)
LOST_AFTER_S = 20.0  # wall seconds without an answer: the simulator is gone, follow wall time
TIMESYNC_ID = 111  # MAVLINK_MSG_ID_TIMESYNC
RELEASE_TS1 = -1  # a request with ts1 < 0: lock-step ends (sitl_mock releases it; an autopilot just answers)


class _Selector(selectors.DefaultSelector):
    """The loop's selector: where the virtual clock advances (see the module text)."""

    def __init__(self) -> None:
        super().__init__()
        self.loop: LockstepLoop | None = None

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        loop = self.loop
        if loop is None or loop.barrier is None or loop.free:
            return super().select(timeout)
        events = super().select(0)
        if events or timeout == 0:
            return events
        if loop.threads_busy:  # a worker thread is computing: mission time stands still
            if loop.keepalive is not None:
                loop.keepalive()  # but the simulator hears that we are alive
            return super().select(RESEND_S / 5)
        now = loop.vt
        step = min(MAX_STEP_S if timeout is None else timeout, MAX_STEP_S)
        target = now + max(step, loop.stall_s)
        if loop.barrier(target):
            loop.vt = target
            loop.stall_s = 0.0
            if loop.after_advance is not None:
                loop.after_advance()  # the frames of the step arrive at its end
            return []
        return super().select(RESEND_S / 5)  # wait for the simulator's answer (or a frame)


class LockstepLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on a virtual clock driven by a simulator (see the module text).

    Without a ``barrier`` (no lock-step link attached) it behaves like the default loop: its
    clock follows ``time.monotonic()``."""

    def __init__(self) -> None:
        sel = _Selector()
        super().__init__(sel)
        sel.loop = self
        self.barrier: Callable[[float], bool] | None = None
        self.after_advance: Callable[[], None] | None = None
        self.keepalive: Callable[[], None] | None = None
        self.free = True
        self._base = time.monotonic()
        self._wall0 = self._base
        self.vt = self._base
        self._threads = 0
        self._lock = threading.Lock()
        self.stall_s = 0.0

    def call_at(self, when: float, callback: Callable[..., Any], *args: Any,  # type: ignore[override]
                context: Any = None) -> asyncio.TimerHandle:
        """A timer in the future is at least :data:`MIN_STEP_S` away: a wait of 1e-12 s must
        not be due at once for ever (a float clock near 1e4 s cannot move by that much)."""
        if not self.free and when > self.vt:
            when = max(when, self.vt + MIN_STEP_S)
        return super().call_at(when, callback, *args, context=context)

    def call_later(self, delay: float, callback: Callable[..., Any], *args: Any,  # type: ignore[override]
                   context: Any = None) -> asyncio.TimerHandle:
        if not self.free and delay > 0:
            delay = max(delay, MIN_STEP_S)
        return super().call_later(delay, callback, *args, context=context)

    def stall(self, dt_s: float) -> None:
        """Test aid: the next advance of the clock is ``dt_s`` at once, as if this process
        had not been scheduled for that long while the simulator's time went on (timers due
        meanwhile fire late, the frames of that time arrive together)."""
        self.stall_s = max(self.stall_s, float(dt_s))

    def time(self) -> float:
        if self.free:
            return self._base + (time.monotonic() - self._wall0)
        return self.vt

    def freeze(self) -> None:
        """Mission time from now on advances only in lock-step."""
        if self.free:
            self.vt = self.time()
            self.free = False

    def thaw(self) -> None:
        """Mission time follows wall time again (from where it stands)."""
        if not self.free:
            self._base, self._wall0 = self.vt, time.monotonic()
            self.free = True

    @property
    def threads_busy(self) -> bool:
        return self._threads > 0

    def run_in_executor(self, executor: Any, func: Callable[..., Any],  # type: ignore[override]
                        *args: Any) -> asyncio.Future[Any]:
        fut = super().run_in_executor(executor, func, *args)
        with self._lock:
            self._threads += 1

        def _done(_f: Any) -> None:  # runs in the loop, after the result was delivered
            with self._lock:
                self._threads -= 1

        fut.add_done_callback(_done)
        return fut


def new_loop() -> LockstepLoop:
    return LockstepLoop()


def run(main: Coroutine[Any, Any, Any]) -> Any:
    """``asyncio.run`` on a :class:`LockstepLoop`."""
    with asyncio.Runner(loop_factory=new_loop) as runner:
        return runner.run(main)


class Lockstep:
    """The barrier of one MAVLink link: TIMESYNC requests out, frames held until answered.

    ``send(t_ns)`` sends a request; :meth:`gate` gets every batch of received frames; once
    the answer is among them and the clock has moved to its time, ``dispatch(frames)`` gets
    everything received up to the answer.

    Lock-step is negotiated: only an answer with ``tc1 < 0`` (the simulator's lock-step
    answer, ``-(sim ns + 1)``; PX4 and ArduPilot answer with their own clock, ``tc1 > 0``)
    moves the clock, and only from the autopilot's own system and component (``expect()``:
    the ids the companion has locked onto, or the configured ones; before either is known
    the first lock-step answer's sender is pinned and must turn out to be the autopilot), and
    only as the answer to a request of ours: ``ts1`` one we sent and not yet answered. An
    answer from anyone else is counted (``refused["other_source"]``) and moves nothing; an
    ordinary answer from the autopilot (``tc1 > 0``: a real autopilot, or a simulator that
    released lock-step), an answer to a request we never sent, more answers to a request
    than we sent it (someone answers under the autopilot's ids), or the autopilot turning
    out to be another system than the pinned one, *end* lock-step for the rest of the run,
    counted and reported through ``on_end(reason)``. So does a silence of
    :data:`LOST_AFTER_S` wall seconds. After the end the clock follows wall time and frames
    are dispatched as they come."""

    def __init__(self, loop: asyncio.AbstractEventLoop, send: Callable[[int], None],
                 dispatch: Callable[[list[Any]], None],
                 expect: Callable[[], tuple[int, int] | None] | None = None,
                 on_end: Callable[[str], None] | None = None) -> None:
        if not isinstance(loop, LockstepLoop):
            raise RuntimeError("link.lockstep needs the companion's lock-step event loop "
                               "(companion.lockstep.run), not the default asyncio loop")
        self.loop = loop
        self._send = send
        self._dispatch = dispatch
        self._expect = expect or (lambda: None)
        self.on_end = on_end
        self.origin_s = 0.0  # the loop's time at simulator time 0 (set by attach)
        self.acked_ns = -1  # simulator time reached, ns
        self.requested_ns = -1
        self._sent_wall = 0.0
        self._waiting_since = 0.0
        self._held: list[Any] = []  # received, answer not yet in
        self._answered: list[Any] = []  # up to an answer, waiting for the clock to move there
        self._sent: dict[int, int] = {}  # ts1 of our recent requests -> times sent
        self._got: dict[int, int] = {}  # ... -> answers received
        self.peer: tuple[int, int] | None = None  # the simulator's ids, pinned by its first answer
        self.requests = 0
        self.answers = 0
        self.refused: dict[str, int] = {}
        self.lost = False
        self.ended = ""  # why lock-step ended ("" while it runs)

    def attach(self) -> None:
        """From now on the loop's clock moves only as the simulator answers; the simulator's
        time 0 (it has not run yet) is now."""
        self.loop.freeze()
        self.origin_s = self.loop.time()
        self.acked_ns = 0
        self.loop.barrier = self.ready_for
        self.loop.after_advance = self._deliver
        self.loop.keepalive = self._keepalive

    def detach(self) -> None:
        if self.loop.barrier == self.ready_for:
            self.loop.barrier = None
            self.loop.after_advance = None
            self.loop.keepalive = None
            self.loop.thaw()
        self._held = self._answered + self._held
        self._answered = []
        held, self._held = self._held, []
        if held:
            self._dispatch(held)

    def end(self, reason: str) -> None:
        """Lock-step ends for the rest of the run (once): the clock follows wall time."""
        if self.lost:
            return
        self.lost = True
        self.ended = reason
        log.warning("lock-step ended: %s; mission time follows wall time from now on", reason)
        self._send(RELEASE_TS1)  # the simulator's wall clock runs its time from now on
        self.detach()
        if self.on_end is not None:
            self.on_end(reason)

    @property
    def negotiated(self) -> bool:
        """A lock-step answer has been accepted (the other end is a lock-step simulator)."""
        return self.answers > 0

    def stats(self) -> dict[str, Any]:
        return {"requests": self.requests, "answers": self.answers, "refused": dict(self.refused),
                "ended": self.ended or None}

    def _deliver(self) -> None:
        """The clock has reached the answered time: the frames up to the answer are seen now."""
        if self._answered:
            frames, self._answered = self._answered, []
            self._dispatch(frames)

    def ready_for(self, t_s: float) -> bool:
        """May the clock move to ``t_s``? (Sends the request that makes it so.)"""
        t_ns = round((t_s - self.origin_s) * 1e9)
        if t_ns <= self.acked_ns:
            return True
        wall = time.monotonic()
        if self.requested_ns <= self.acked_ns:  # a new wait starts
            self._waiting_since = wall
        if t_ns > self.requested_ns:
            self.requested_ns = t_ns
            self._request(t_ns, wall)
        elif wall - self._sent_wall > RESEND_S:  # lost on the way: ask again (idempotent)
            self._request(self.requested_ns, wall)
        if wall - self._waiting_since > LOST_AFTER_S:
            self.end(f"no answer from the simulator for {LOST_AFTER_S:.0f} s wall")
        return False

    def _keepalive(self) -> None:
        """While a worker thread computes (no request goes out): repeat the last request every
        RESEND_S wall seconds, so that the simulator does not take our silence for our death
        (sitl_mock LOCKSTEP_RELEASE_S); answering it again moves nothing."""
        wall = time.monotonic()
        if wall - self._sent_wall > RESEND_S:
            self._request(max(self.requested_ns, self.acked_ns), wall)

    def _request(self, t_ns: int, wall: float) -> None:
        self._sent_wall = wall
        self.requests += 1
        self._sent[t_ns] = self._sent.get(t_ns, 0) + 1
        if len(self._sent) > 64:  # keep the recent ones (answers come back within a step)
            for k in sorted(self._sent)[:-64]:
                self._sent.pop(k, None)
                self._got.pop(k, None)
        self._send(t_ns)

    def _refuse(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1

    def _answer(self, m: Any) -> str:
        """What an answer (TIMESYNC, tc1 != 0) is: "ok" (moves the clock), "ignore", or the
        reason lock-step ends."""
        src = (m.get_srcSystem(), m.get_srcComponent())
        want = self._expect()
        if want is not None and self.peer is not None and self.peer != want:
            return (f"the lock-step answers came from system {self.peer[0]} component {self.peer[1]}, "
                    f"but the autopilot is system {want[0]} component {want[1]}")
        if src != (want or self.peer or src):
            self._refuse("other_source")  # another system or component: moves nothing
            return "ignore"
        ts1 = int(m.ts1)
        ours = ts1 in self._sent
        if m.tc1 > 0:  # an ordinary time-sync answer
            if not ours:
                self._refuse("not_ours")  # another client's request answered on a shared link
                return "ignore"
            self._refuse("not_lockstep")
            if not self.negotiated:
                return ("the autopilot answers TIMESYNC with its own clock (tc1 > 0), as PX4 and "
                        "ArduPilot do: it is not a lock-step simulator; link.lockstep is for "
                        "the bundled mock only (sitl_mock --lockstep)")
            return ("the simulator answered without lock-step (it released lock-step: it had not "
                    "heard us for too long)")
        if not ours:
            self._refuse("wrong_ts1")
            return f"a lock-step answer for ts1 = {ts1} ns, which was never requested"
        self._got[ts1] = self._got.get(ts1, 0) + 1
        if self._got[ts1] > self._sent[ts1]:
            self._refuse("surplus")
            return (f"{self._got[ts1]} lock-step answers for ts1 = {ts1} ns, requested {self._sent[ts1]} "
                    "times: someone else answers under the autopilot's ids")
        if ts1 <= self.acked_ns:
            self._refuse("duplicate")  # a repeated request answered again (resend, keep-alive)
            return "ignore"
        if self.peer is None:
            self.peer = src
        return "ok"

    def gate(self, msgs: list[Any]) -> None:
        """Hold ``msgs`` until the simulator's answer, then dispatch everything held."""
        if self.lost:
            self._dispatch(msgs)
            return
        for i, m in enumerate(msgs):
            self._held.append(m)
            if m.get_msgId() != TIMESYNC_ID or m.tc1 == 0:  # not an answer (a request is tc1 = 0)
                continue
            verdict = self._answer(m)
            if verdict == "ok":  # the answer to our request: its time is reached
                self.answers += 1
                self.acked_ns = int(m.ts1)
                self._answered += self._held  # dispatched once the clock has moved there
                self._held = []
            elif verdict != "ignore":
                self._held += msgs[i + 1:]
                self.end(verdict)
                return
