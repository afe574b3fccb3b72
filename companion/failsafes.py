"""Carrying out the supervisor's decisions: the failsafes' actions.

:meth:`Failsafes.watch` asks the :class:`~companion.supervisor.Supervisor` every 0.1
mission s (never slower than 20 Hz wall) and acts on what it decides: stop the stream and
re-open the link, stand by while the pilot has the vehicle, resume, return home. It also
measures what the supervisor cannot see for itself: whether our own setpoint stream
stalled (this process was not scheduled) just before PX4 left OFFBOARD.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import TYPE_CHECKING, Any

from companion.errors import CompanionError, LinkError
from companion.setpoints import FollowVehicleTarget, HoldTarget
from companion.supervisor import ACTIVE, Decision, Supervisor, Watch
from companion.takeoff import OFFBOARD_GAP_S, enter_our_mode
from companion.vehicle import FlavorName

if TYPE_CHECKING:
    from companion.mission import Companion

log = logging.getLogger(__name__)

#: PX4's offboard-loss timeout at its default (COM_OF_LOSS_T = 1 s): only a stall at least
#: this long [mission s] can have cost us OFFBOARD, and only then is a mode loss put down to it
PX4_OFFBOARD_LOSS_S = 1.0
#: after a mode loss to our own stall, stream the keep-alive this long [mission s] before
#: asking for our mode again (PX4 wants an established setpoint stream), at most this often
RETAKE_AFTER_S = 1.0
MAX_RETAKES = 3
#: a tick of the watch this late [mission s] means this process stalled (its loop was blocked,
#: or the process stopped): the input queued meanwhile is read before the link is judged
STALL_S = 0.25
#: reading the queued input after a stall ends after this many quiet loop turns, or this long [wall s]
DRAIN_QUIET_TURNS = 3
DRAIN_MAX_WALL_S = 0.5


async def drain(link: Any) -> int:
    """Let the event loop read everything queued on the link's transport (a UDP socket hands
    over one datagram per turn of the loop): turns of the loop until a few in a row bring
    nothing new, at most DRAIN_MAX_WALL_S. Returns the frames dispatched meanwhile."""
    def seen() -> tuple[int, int]:
        t = link.transport
        return link.rx_packets, t.bytes_in if t is not None else 0

    start = seen()
    last, quiet = start, 0
    t_end = time.monotonic() + DRAIN_MAX_WALL_S
    while quiet < DRAIN_QUIET_TURNS and time.monotonic() < t_end:
        await asyncio.sleep(0)
        now = seen()
        quiet = quiet + 1 if now == last else 0
        last = now
    return last[0] - start[0]


class Failsafes:
    def __init__(self, comp: Companion) -> None:
        self.c = comp
        self.supervisor = Supervisor(comp.cfg.link.heartbeat_timeout_s, comp.cfg.mission.low_battery_pct)
        self.tasks: list[asyncio.Task[Any]] = []  # reconnects, retakes (stopped at the end)
        self._reconnect: asyncio.Task[None] | None = None
        self._last_stall_t = -math.inf
        self._streaming_before_loss = False
        self.retakes = 0
        self.stalls: list[float] = []  # own stalls seen [mission s] (summary.json)

    async def watch(self) -> None:
        c = self.c
        st = c.state
        last_tick = c.clock.now()
        while True:
            await asyncio.sleep(min(0.05, c.clock.wall(0.1)))
            now = c.clock.now()
            # This loop and the setpoint stream share the event loop: a late tick of ours means
            # the stream paused as long (seen here before the stream's next send, and before
            # a heartbeat queued meanwhile is acted on).
            own_gap = now - last_tick
            gap = max(own_gap, c.stream.max_gap_s if c.phase in ACTIVE else 0.0)
            last_tick = now
            if c.phase in ACTIVE and gap > OFFBOARD_GAP_S:
                log.warning("event loop stalled %.2f s (mission): setpoints paused as long", gap)
                c.stream.max_gap_s = 0.0
                if gap > PX4_OFFBOARD_LOSS_S:  # long enough to trip PX4's own timer
                    self._last_stall_t = now
            if own_gap > STALL_S:
                # our own stall, not (yet) the link's: what the autopilot sent meanwhile waits
                # in the socket; read it before the link is judged (else its heartbeats look
                # as old as the stall, and a stall passes for a link loss)
                n = await drain(c.link)
                if own_gap > OFFBOARD_GAP_S:
                    self.stalls.append(round(own_gap, 3))
                    log.info("after a stall of %.2f s (mission): %d frames read before judging the link",
                             own_gap, n)
                now = c.clock.now()
                last_tick = now
            px4 = st.flavor is not None and st.flavor.name is FlavorName.PX4
            w = Watch(phase=c.phase, heartbeats=st.heartbeats,
                      heartbeat_age_s=st.heartbeat_age_s(),
                      in_our_mode=st.in_our_mode, battery_pct=st.battery_pct, link_ok=c.link_ok,
                      paused=c.paused, expect_mode_change=c.expect_mode_change,
                      low_battery=c.low_battery,
                      own_stall_age_s=now - self._last_stall_t if px4 else math.inf)
            for d in self.supervisor.decide(w):
                self.act(d, w)

    def act(self, d: Decision, w: Watch) -> None:
        c = self.c
        st = c.state
        if d is Decision.LINK_LOST:
            c.link_ok = False
            self._streaming_before_loss = c.stream.running
            c.stream.pause()
            c.event("link_lost", failsafe=True, heartbeat_age_s=round(w.heartbeat_age_s, 2))
            c.alarm.set()
            self._reconnect = self._spawn(self._reopen_link())
        elif d is Decision.LINK_RESTORED:
            c.link_ok = True
            if self._reconnect is not None:
                self._reconnect.cancel()
            c.event("link_restored", mode=st.mode_name, in_our_mode=st.in_our_mode)
            if c.phase not in ACTIVE and self._streaming_before_loss and not c.stream.running:
                # take-off / pre-stream: the same setpoints again (PX4 needs the stream to
                # enter or stay in OFFBOARD); in flight the supervisor decides what resumes
                c.stream.start()
        elif d is Decision.MODE_LOST_DURING_LINK_LOSS:
            c.paused = True
            self._stand_by()
            c.event("mode_lost_during_link_loss", failsafe=True, mode=st.mode_name)
        elif d is Decision.RESUME:
            self._resume()
        elif d in (Decision.PILOT_TAKEOVER, Decision.OWN_STALL_MODE_LOSS):
            c.paused = True
            self._stand_by()
            c.event(str(d), failsafe=True, mode=st.mode_name)
            c.alarm.set()
            if d is Decision.OWN_STALL_MODE_LOSS and self.retakes < MAX_RETAKES:
                self._spawn(self._retake(st.mode_changes))
        elif d is Decision.MODE_BACK:
            c.paused = False
            self._resume()
        elif d is Decision.LOW_BATTERY:
            c.low_battery = True
            c.event("low_battery", failsafe=True, battery_pct=st.battery_pct)
            c.alarm.set()

    def lockstep_ended(self, reason: str) -> None:
        """The lock-step clock ended (called from the link's receive path; acted on at the
        next turn of the loop): an event, and the vehicle to the autopilot's RTL."""
        asyncio.get_running_loop().call_soon(self._lockstep_ended, reason)

    def _lockstep_ended(self, reason: str) -> None:
        c = self.c
        ls = c.link.lockstep
        c.event("lockstep_ended", failsafe=True, reason=reason, **(ls.stats() if ls is not None else {}))
        c.request_handover(f"lock-step ended: {reason}")

    def _spawn(self, coro: Any) -> asyncio.Task[Any]:
        self.tasks = [t for t in self.tasks if not t.done()]
        task = asyncio.create_task(coro)
        self.tasks.append(task)
        return task

    def _stand_by(self) -> None:
        """Not in our mode: no commands. On PX4 only a keep-alive at the vehicle's own
        position streams (ignored outside OFFBOARD), so the pilot can switch back."""
        c = self.c
        st = c.state
        if st.flavor is not None and st.flavor.name is FlavorName.PX4:
            c.stream.start(FollowVehicleTarget(st))
        else:
            c.stream.pause()

    def _resume(self) -> None:
        c = self.c
        c.stream.start(HoldTarget(c.state.pos_m))  # replanned at the next slot
        c.event("resumed", mode=c.state.mode_name)
        c.alarm.set()

    async def _retake(self, mode_changes: int) -> None:
        """Our own stall cost us OFFBOARD (PX4's offboard-loss failsafe, not the pilot): after
        a second of keep-alive, ask for it once more, unless the mode changed again since
        (then someone else has decided) or a stop was requested."""
        c = self.c
        st = c.state
        self.retakes += 1
        await c.clock.sleep(RETAKE_AFTER_S)
        if st.mode_changes != mode_changes or not c.paused or not c.link_ok or c.stop_requested:
            return
        try:
            await enter_our_mode(c)
            c.event("mode_retaken_after_own_stall", mode=st.mode_name)
        except CompanionError as exc:
            c.event("mode_retake_failed", failsafe=True, error=str(exc))

    async def _reopen_link(self) -> None:
        """Re-open the link with exponential back-off until heartbeats flow again."""
        c = self.c
        delay = c.cfg.link.reconnect_backoff_min_s
        while True:
            await c.clock.sleep(delay)
            try:
                await c.link.reopen()
                c.event("link_reopened")
            except LinkError as exc:
                log.warning("reconnect failed: %s", exc)
            delay = min(delay * 2, c.cfg.link.reconnect_backoff_max_s)
