"""SetpointStream.schedule: the next slot's plan takes over exactly at the slot boundary, never
a tick early, and never replaces a plan that is already due (companion/setpoints.py)."""

from __future__ import annotations

import numpy as np

from companion.setpoints import HoldTarget, SetpointStream

RATE_HZ = 20.0
TICK_S = 1.0 / RATE_HZ


class _Clock:
    """Mission time set by the test."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class _Autopilot:
    """Records the position of every setpoint sent."""

    def __init__(self) -> None:
        self.sent: list[np.ndarray] = []

    def send_setpoint(self, pos, vel, acc=None) -> None:  # type: ignore[no-untyped-def]
        self.sent.append(np.asarray(pos, float))


def _stream():  # type: ignore[no-untyped-def]
    clock, ap = _Clock(), _Autopilot()
    s = SetpointStream(ap, clock, RATE_HZ)  # type: ignore[arg-type]
    s.start(HoldTarget([0.0, 0.0, 10.0]))  # the plan flying now ("slot 0")
    return s, clock, ap


A = HoldTarget([1.0, 0.0, 10.0])  # slot 1's plan, from t = 1 s
B = HoldTarget([2.0, 0.0, 10.0])  # slot 2's plan, from t = 2 s


def _x(ap: _Autopilot) -> float:
    return float(ap.sent[-1][0])


def test_SetpointStream_schedule_switches_exactly_at_the_boundary_not_a_tick_early() -> None:
    s, clock, ap = _stream()
    s.schedule(A, 1.0)
    for t, want in ((1.0 - TICK_S, 0.0), (1.0 - 1e-9, 0.0), (1.0, 1.0), (1.0 + TICK_S, 1.0)):
        clock.t = t
        s.send_now()
        assert _x(ap) == want, (t, _x(ap))
    assert s.target is A


def test_SetpointStream_schedule_one_tick_before_the_boundary_stays_pending() -> None:
    """Scheduled at the last tick before the boundary (a plan made in no time, in lock-step):
    the current plan still flies that tick."""
    s, clock, ap = _stream()
    clock.t = 1.0 - TICK_S
    s.schedule(A, 1.0)
    assert s.target_at(clock.t) is not A and s.target_at(1.0) is A
    s.send_now()
    assert _x(ap) == 0.0
    clock.t = 1.0
    s.send_now()
    assert _x(ap) == 1.0


def test_SetpointStream_schedule_never_lets_the_next_plan_replace_one_already_due() -> None:
    """Slot 1's plan became due at 1.0 s, but no setpoint was sent since (the next tick is
    later); slot 2's plan is scheduled at 1.0 s (made in no time): slot 1's plan must fly
    from 1.0 s to 2.0 s, not the old one, and slot 2's from 2.0 s."""
    s, clock, ap = _stream()
    clock.t = 0.99
    s.schedule(A, 1.0)
    clock.t = 1.0  # the boundary: A is due, nothing sent yet
    s.schedule(B, 2.0)
    assert s.target_at(1.0) is A and s.target_at(1.5) is A and s.target_at(2.0) is B
    for t, want in ((1.0, 1.0), (1.5, 1.0), (2.0 - TICK_S, 1.0), (2.0, 2.0)):
        clock.t = t
        s.send_now()
        assert _x(ap) == want, (t, _x(ap))


def test_SetpointStream_schedule_in_the_past_switches_at_once() -> None:
    s, clock, ap = _stream()
    clock.t = 1.2  # the plan came late (a slow solve): it flies from now
    s.schedule(A, 1.0)
    assert s.target is A
    s.send_now()
    assert _x(ap) == 1.0
