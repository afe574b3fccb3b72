"""Lock-step mission time: the virtual clock, the TIMESYNC barrier and the deterministic demo."""

from __future__ import annotations

import asyncio
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.lockstep import MAX_STEP_S, Lockstep, LockstepLoop, run

# Columns that measure the wall clock (docs/reproducibility.md): the only ones that may differ.
WALL_COLUMNS = {"wall_unix_s", "decision_ms", "planner_ms"}


def _on_loop(coro_fn, barrier=None, origin_s=None):  # type: ignore[no-untyped-def]
    """Run ``coro_fn(loop)`` on a LockstepLoop; with ``barrier`` its clock is virtual, and
    with ``origin_s`` the virtual clock starts there (whatever this machine's monotonic clock
    reads: a test of float resolution must not depend on how long ago the machine booted)."""
    async def main():  # type: ignore[no-untyped-def]
        loop = asyncio.get_running_loop()
        assert isinstance(loop, LockstepLoop)
        if barrier is not None:
            loop.barrier = barrier
            loop.freeze()
            if origin_s is not None:
                loop.vt = origin_s
        return await coro_fn(loop)
    return run(main())


def test_free_running_loop_follows_wall_time() -> None:
    async def body(loop):  # type: ignore[no-untyped-def]
        t0, w0 = loop.time(), time.monotonic()
        await asyncio.sleep(0.05)
        return loop.time() - t0, time.monotonic() - w0
    dv, dw = _on_loop(body)
    assert dv >= 0.05 and abs(dv - dw) < 0.01  # the same clock as asyncio's own loop


def test_virtual_time_jumps_in_steps_the_barrier_allows() -> None:
    asked: list[float] = []

    def barrier(t: float) -> bool:
        asked.append(t)
        return True

    async def body(loop):  # type: ignore[no-untyped-def]
        t0, w0 = loop.time(), time.monotonic()
        await asyncio.sleep(100.0)
        return loop.time() - t0, time.monotonic() - w0
    dv, dw = _on_loop(body, barrier)
    assert dv == pytest.approx(100.0, abs=1e-6)
    assert dw < 30.0  # no wall-clock wait behind 100 virtual seconds
    steps = [b - a for a, b in itertools.pairwise(asked)]
    assert max(steps) <= MAX_STEP_S + 1e-9  # never further than one physics step at a time
    assert len(asked) >= round(100.0 / MAX_STEP_S)


def test_time_stands_still_while_a_worker_thread_computes() -> None:
    """A 0.3 s (wall) computation within a 0.01 s (mission) budget does not time out."""
    async def body(loop):  # type: ignore[no-untyped-def]
        t0 = loop.time()
        r = await asyncio.wait_for(loop.run_in_executor(None, lambda: (time.sleep(0.3), 42)[1]), 0.01)
        return r, loop.time() - t0
    r, dv = _on_loop(body, lambda t: True)
    assert r == 42 and dv < 1e-9


def test_time_waits_for_the_barrier() -> None:
    """While the simulator has not answered, no timer fires (here it answers after 0.2 s wall)."""
    w0 = time.monotonic()
    asked = []

    def barrier(t: float) -> bool:
        asked.append(t)
        return time.monotonic() - w0 >= 0.2

    async def body(loop):  # type: ignore[no-untyped-def]
        t0 = loop.time()
        await asyncio.sleep(0.01)
        return loop.time() - t0, time.monotonic() - w0
    dv, dw = _on_loop(body, barrier)
    assert len(asked) > 1  # asked again while waiting
    assert dw >= 0.2  # the sleep ended only once the barrier opened
    assert dv == pytest.approx(0.01, abs=1e-9)


def test_a_wait_too_short_for_the_float_clock_still_takes_time() -> None:
    """``deadline - now`` can come out as 1e-13 s, below the float resolution of the clock
    (at 1e6 s a float resolves 1.2e-10 s; a machine up for a day reads ~1e5 s): such a wait
    must still move the clock, or a loop waiting for a deadline spins for ever (a start-up
    wait did, before the fix). The clock is put at 1e6 s so that the condition holds on any
    machine, however recently booted."""
    async def body(loop):  # type: ignore[no-untyped-def]
        t = loop.time()
        assert t == 1e6 and t + 1e-13 == t  # the clock's own float cannot show the wait
        await asyncio.sleep(1e-13)
        return loop.time() - t
    assert _on_loop(body, lambda t: True, origin_s=1e6) > 0.0


_RX = mavlink2.MAVLink(None)


def _frame(msg, sysid=1, compid=1):  # type: ignore[no-untyped-def]
    """Through the codec, so that the message carries its sender's ids as on the wire."""
    return _RX.decode(bytearray(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid))))


def _answer(ts1, sim_ns=None, sysid=1, compid=1):  # type: ignore[no-untyped-def]
    """The mock's lock-step answer: tc1 = -(sim ns + 1) (sitl_mock.commands._timesync)."""
    return _frame(mavlink2.MAVLink_timesync_message(-((ts1 if sim_ns is None else sim_ns) + 1), ts1), sysid, compid)


def _position(sysid=1):  # type: ignore[no-untyped-def]
    return _frame(mavlink2.MAVLink_local_position_ned_message(1000, 0, 0, -5, 0, 0, 0), sysid)


def _lockstep(loop, expect=None):  # type: ignore[no-untyped-def]
    sent: list[int] = []
    batches: list[list[object]] = []
    ended: list[str] = []
    ls = Lockstep(loop, sent.append, batches.append, expect=expect, on_end=ended.append)
    ls.attach()
    return ls, sent, batches, ended


def test_frames_are_held_until_the_answer_then_dispatched_together() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        ls, sent, batches, ended = _lockstep(loop)
        assert ls.ready_for(loop.time() + 0.02) is False
        assert sent == [20_000_000]  # ns of simulator time since lock-step started
        a, b = _position(), _frame(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
        ls.gate([a])
        ls.gate([b])
        assert batches == []  # held
        # a request of the autopilot's own (ArduPilot sends one every 10 s), not an answer
        other = _frame(mavlink2.MAVLink_timesync_message(0, 20_000_000))
        ls.gate([other])
        assert batches == []
        answer = _answer(20_000_000)
        late = _position()
        ls.gate([answer, late])
        assert batches == []  # answered, but the clock is not there yet
        assert ls.ready_for(loop.time() + 0.02) is True
        loop.after_advance()  # what the selector does when it moves the clock
        assert batches == [[a, b, other, answer]]  # `late` belongs to the next step
        ls.detach()
        assert batches[-1] == [late]  # nothing is lost when lock-step ends
        assert ended == [] and ls.answers == 1 and ls.peer == (1, 1)
    run(main())


@pytest.mark.parametrize("ts1", [20_000_000 - 1000, 10_000_000, 2**62, 0])
def test_Lockstep_gate_refuses_an_answer_whose_ts1_was_not_requested(ts1: int) -> None:
    """Only the answer to our own request moves the clock: 20 ms was asked, an answer for any
    other ts1 (one just below it, inside the step; far beyond; the start) is refused,
    counted, and ends lock-step visibly (the clock does not move to the request)."""
    async def main() -> None:
        loop = asyncio.get_running_loop()
        ls, sent, batches, ended = _lockstep(loop)
        t0 = loop.time()
        assert ls.ready_for(t0 + 0.02) is False and sent == [20_000_000]
        ls.gate([_answer(ts1)])
        assert ls.acked_ns == 0 and ls.answers == 0  # the clock has not moved
        assert ls.refused == {"wrong_ts1": 1}
        assert len(ended) == 1 and f"ts1 = {ts1} ns, which was never requested" in ended[0]
        assert ls.lost and ls.stats()["ended"] == ended[0]
        assert loop.free  # the clock follows wall time from now on
        assert batches and batches[-1][-1].ts1 == ts1  # the frames are not lost
    run(main())


def test_answers_from_another_system_or_component_move_nothing() -> None:
    """Row 1 of issue 21: a third party answers our request first; only the autopilot's own
    system and component count (here the autopilot is known: 1/1)."""
    async def main() -> None:
        loop = asyncio.get_running_loop()
        ls, _sent, _batches, ended = _lockstep(loop, expect=lambda: (1, 1))
        assert ls.ready_for(loop.time() + 0.02) is False
        ls.gate([_answer(20_000_000, sysid=42), _answer(20_000_000, sysid=1, compid=100)])
        assert ls.acked_ns == 0 and ls.refused == {"other_source": 2} and ended == []
        assert ls.ready_for(loop.time() + 0.02) is False  # still waiting
        ls.gate([_answer(20_000_000)])
        assert ls.acked_ns == 20_000_000 and ended == []
    run(main())


def test_the_first_answerer_is_pinned_and_must_be_the_autopilot() -> None:
    """Before the autopilot is known the first lock-step answer's sender is pinned; others
    move nothing; if the autopilot then turns out to be another system, lock-step ends."""
    async def main() -> None:
        loop = asyncio.get_running_loop()
        autopilot: list[tuple[int, int]] = []
        ls, _sent, _b, ended = _lockstep(loop, expect=lambda: autopilot[0] if autopilot else None)
        ls.ready_for(loop.time() + 0.02)
        ls.gate([_answer(20_000_000, sysid=42)])  # a forger is quicker than the simulator
        assert ls.peer == (42, 1) and ls.acked_ns == 20_000_000
        ls.ready_for(loop.time() + 0.02)
        loop.vt += 0.02
        ls.ready_for(loop.time() + 0.02)
        ls.gate([_answer(40_000_000, sysid=1)])  # the simulator, now the other one
        assert ls.refused == {"other_source": 1} and ended == []
        autopilot.append((1, 1))  # its heartbeat: the autopilot is 1/1
        ls.gate([_answer(40_000_000, sysid=42)])
        assert ended and "came from system 42 component 1, but the autopilot is system 1 component 1" in ended[0]
    run(main())


def test_an_ordinary_answer_refuses_lockstep() -> None:
    """Row 2 of issue 21: a real autopilot answers our request with its own clock (tc1 > 0,
    PX4 MavlinkTimesync::handle_message, ArduPilot GCS_MAVLINK::handle_timesync): lock-step
    was never negotiated, it ends at once with the reason, before anything moves."""
    async def main() -> None:
        loop = asyncio.get_running_loop()
        ls, _sent, _b, ended = _lockstep(loop)
        ls.ready_for(loop.time() + 0.02)
        ls.gate([_frame(mavlink2.MAVLink_timesync_message(123_456_789_000, 999))])  # not ours: ignored
        assert ended == [] and ls.refused == {"not_ours": 1}
        ls.gate([_frame(mavlink2.MAVLink_timesync_message(123_456_789_000, 20_000_000))])
        assert ls.acked_ns == 0 and len(ended) == 1
        assert "answers TIMESYNC with its own clock (tc1 > 0)" in ended[0] and "not a lock-step simulator" in ended[0]
    run(main())


def test_more_answers_than_requests_end_lockstep_but_resends_do_not() -> None:
    """A resent request is answered twice (counted as a duplicate, harmless); an answer more
    than we asked for means someone else answers under the autopilot's ids."""
    async def main() -> None:
        loop = asyncio.get_running_loop()
        ls, sent, _b, ended = _lockstep(loop)
        ls.ready_for(loop.time() + 0.02)
        ls._sent_wall = 0.0  # RESEND_S has passed: the keep-alive repeats the request
        ls._keepalive()
        assert sent == [20_000_000, 20_000_000]
        ls.gate([_answer(20_000_000), _answer(20_000_000)])
        assert ended == [] and ls.refused == {"duplicate": 1} and ls.acked_ns == 20_000_000
        ls.gate([_answer(20_000_000)])
        assert ended and "3 lock-step answers for ts1 = 20000000 ns, requested 2 times" in ended[0]
        assert ls.refused == {"duplicate": 1, "surplus": 1}
    run(main())


def test_lockstep_refuses_the_default_loop() -> None:
    async def main() -> None:
        with pytest.raises(RuntimeError, match="lock-step event loop"):
            Lockstep(asyncio.get_running_loop(), print, print)
    asyncio.run(main())


def _demo(out: Path, seed: int, slots: int = 8) -> list[dict[str, object]]:
    r = subprocess.run([sys.executable, "-m", "companion.cli", "demo", "--lockstep", "--quiet", "--no-plots",
                        "--slots", str(slots), "--seed", str(seed), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lockstep"] is True and summary["mission_complete"] is True
    return [json.loads(line) for line in (out / "slots.jsonl").read_text().splitlines()]


def _strip(recs: list[dict[str, object]]) -> list[dict[str, object]]:
    return [{k: v for k, v in r.items() if k not in WALL_COLUMNS} for r in recs]


def test_same_seed_same_records_even_with_the_cpu_busy(tmp_path: Path) -> None:
    """Two lock-step demos with seed 3 give the same slot records, the second one while a
    busy loop competes for the CPU; seed 4 gives different ones (the seed matters)."""
    a = _demo(tmp_path / "a", seed=3)
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        b = _demo(tmp_path / "b", seed=3)
    finally:
        burner.kill()
        burner.wait()
    c = _demo(tmp_path / "c", seed=4)
    assert len(a) == len(b) == 8
    assert _strip(a) == _strip(b)
    assert _strip(a) != _strip(c)
    assert {r["wall_unix_s"] for r in a} != {r["wall_unix_s"] for r in b}  # really two runs
