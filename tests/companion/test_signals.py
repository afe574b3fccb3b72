"""SIGTERM (systemd's stop), SIGINT (Ctrl-C), SIGHUP (the ssh session running it drops),
SIGQUIT and every other catchable signal that would end the process, mid-mission: the
companion process (`uav-vlc fly`, a subprocess) ends the flight like a pilot abort: it
holds, returns home and lands (or hands the vehicle to the autopilot's RTL, per
``mission.stop_action``), and writes its summary and Parquet file. A second signal ends it
faster: the autopilot's own RTL, logs still written. SIGTSTP (Ctrl-Z) does not stop it."""

import asyncio
import json
import os
import signal

import numpy as np
import pytest

from companion.fly import EXIT_STOPPED
from companion.records import read_journal
from companion.vehicle import ARDUPILOT, PX4

from .flights import SPEEDUP
from .fly_process import fly_process

pytestmark = pytest.mark.integration


async def _fly_and_signal(tmp_path, flavor, signals, stop_action="land", after_slots=4, after_exit=None,
                          hangup=False):
    """Start mock + GCS + `uav-vlc fly`; after ``after_slots`` slots send ``signals`` (each
    entry: (signal, delay before it in wall s)). ``hangup``: the console goes away first (as
    when the ssh session running it drops: every later write to stdout fails). Returns (exit
    status, gcs, out dir, stdout, mock)."""
    async with fly_process(tmp_path, flavor, mission=f'stop_action = "{stop_action}"\n', capture=True) as f:
        await f.wait_slots(after_slots)
        assert f.gcs.state.in_our_mode and f.gcs.state.armed  # mid-mission, flying
        if hangup:
            f.proc.stdout.close()
        for sig, delay in signals:
            await asyncio.sleep(delay)
            os.kill(f.proc.pid, sig)
            if sig is signal.SIGTSTP:  # ignored (a stopped companion leaves the vehicle alone)
                await asyncio.sleep(0.5)
                assert _process_state(f.proc.pid) != "T"
                await f.wait_slots(after_slots + 1)  # and it still flies the mission
        code = await f.wait_exit()
        stdout = "" if hangup else f.proc.stdout.read().decode(errors="replace")
        if after_exit is not None:  # the mock still flies: watch what the autopilot does
            await after_exit(f.gcs)
        return code, f.gcs, f.out, stdout, f.mock


def _home_error(gcs):
    return float(np.linalg.norm(gcs.state.pos_m - gcs.state.home_enu_m))


def _process_state(pid):
    """The state letter of /proc/PID/stat: R, S, ... or T when stopped."""
    return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]


@pytest.mark.parametrize(("flavor", "sig"), [("px4", signal.SIGTERM), ("ardupilot", signal.SIGINT),
                                             ("px4", signal.SIGHUP), ("ardupilot", signal.SIGQUIT)])
async def test_signal_mid_mission_lands_at_home_and_writes_the_logs(tmp_path, flavor, sig):
    # SIGHUP: the ssh session running `uav-vlc fly` drops (its console is gone), after a
    # Ctrl-Z (SIGTSTP, ignored: the process must not stop)
    hup = sig is signal.SIGHUP
    pre = [(signal.SIGTSTP, 0.0)] if hup else []
    code, gcs, out, stdout, _ = await _fly_and_signal(tmp_path, flavor, [*pre, (sig, 0.0)], hangup=hup)
    assert code == EXIT_STOPPED, stdout[-2000:]
    # the vehicle, seen by the ground station: on the ground, disarmed, at home
    assert not gcs.state.armed
    assert _home_error(gcs) < 1.0
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == sig.name and s["landed_home"] is True and s["disarmed"] is True
    assert s["mission_complete"] is False and 4 <= s["slots"] < 40
    assert s["failsafes"]["stop_requested"] == 1
    import pandas as pd

    assert len(pd.read_parquet(out / "slots.parquet")) == s["slots"] == len(read_journal(out / "slots.jsonl"))
    kinds = [e["event"] for e in read_journal(out / "events.jsonl")]
    assert kinds.index("stop_requested") < kinds.index("stop_held") < kinds.index("landed")
    assert hup or f"stopped by {sig.name}" in stdout


async def test_signal_with_handover_hands_the_vehicle_to_the_autopilots_rtl(tmp_path):
    """``stop_action = "handover"``: after the hold the vehicle goes to the autopilot's RTL
    (never left holding with the companion gone), which brings it home and lands it."""
    async def rtl_lands(gcs):
        async with asyncio.timeout(60):
            while gcs.state.armed:
                await asyncio.sleep(0.05)

    modes = []

    async def watch(gcs):
        modes.append(gcs.state.flavor.mode_key(gcs.state.custom_mode))
        await rtl_lands(gcs)

    code, gcs, out, stdout, _ = await _fly_and_signal(tmp_path, "ardupilot", [(signal.SIGTERM, 0.0)],
                                                      stop_action="handover", after_exit=watch)
    assert code == EXIT_STOPPED, stdout[-2000:]
    assert modes == [ARDUPILOT.mode_key(ARDUPILOT.rtl_mode)]  # when the companion exited
    assert not gcs.state.armed and _home_error(gcs) < 1.0  # the autopilot's RTL landed it at home
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "SIGTERM" and (out / "slots.parquet").exists()
    kinds = [e["event"] for e in read_journal(out / "events.jsonl")]
    assert kinds.index("stop_held") < kinds.index("handed_over")
    assert "the vehicle is handed to the autopilot's RTL" in stdout


async def test_second_signal_hands_over_to_rtl_and_still_writes_the_logs(tmp_path):
    # the second SIGTERM 1 sim s after the first: during the hold
    modes = []

    async def rtl_lands(gcs):
        modes.append(gcs.state.flavor.mode_key(gcs.state.custom_mode))
        async with asyncio.timeout(60):  # the autopilot's RTL, alone, brings it home and lands
            while gcs.state.armed:
                await asyncio.sleep(0.05)

    code, gcs, out, stdout, _ = await _fly_and_signal(tmp_path, "px4", [(signal.SIGTERM, 0.0),
                                                                        (signal.SIGTERM, 1.0 / SPEEDUP)],
                                                      after_exit=rtl_lands)
    assert code == EXIT_STOPPED, stdout[-2000:]
    assert modes == [PX4.mode_key(PX4.rtl_mode)]  # when the companion exited
    assert _home_error(gcs) < 1.0
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "SIGTERM" and s["failsafes"]["stop_requested"] == 2
    assert (out / "slots.parquet").exists()
    assert "handed_over" in [e["event"] for e in read_journal(out / "events.jsonl")]


#: What each signal does to a process with the default disposition, asked of this operating
#: system in a small fresh interpreter (forking the test process itself is slow): a grandchild
#: per signal, in its own process group of a new session whose leader is its parent, so that
#: the group is not orphaned (POSIX discards SIGTSTP, SIGTTIN and SIGTTOU sent to an orphaned
#: group, as a background test run's would be). Prints {"ended": [...], "stopped": [...]}.
_PROBE = r"""
import json, os, signal
def probe(n):
    pid = os.fork()
    if pid == 0:
        code = 3
        try:
            os.setsid()
            g = os.fork()
            if g == 0:
                try:
                    os.setpgid(0, 0)
                    signal.signal(n, signal.SIG_DFL)
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, [n])
                    os.kill(os.getpid(), n)
                finally:
                    os._exit(0)
            _, st = os.waitpid(g, os.WUNTRACED)
            code = 2 if os.WIFSTOPPED(st) else 1 if os.WIFSIGNALED(st) else 0
            if os.WIFSTOPPED(st):
                os.kill(g, signal.SIGKILL)
                os.waitpid(g, 0)
        finally:
            os._exit(code)
    _, st = os.waitpid(pid, 0)
    return os.WEXITSTATUS(st)
out = {"ended": [], "stopped": []}
for n in range(1, signal.SIGRTMAX + 1):
    if n in (signal.SIGKILL, signal.SIGSTOP):
        continue
    r = probe(n)
    if r == 1:
        out["ended"].append(n)
    elif r == 2:
        out["stopped"].append(n)
print(json.dumps(out))
"""


def _default_actions():
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=60, check=True)
    out = json.loads(r.stdout)
    return set(out["ended"]), set(out["stopped"])


def test_every_signal_that_would_end_the_companion_is_a_stop_request():
    """fly.stop_signals: every catchable signal whose default action ends the process, except
    the faults of the process itself (it cannot go on after SIGSEGV and the like) and the two
    Python ignores (SIGPIPE, SIGXFSZ); fly.suspend_signals: those that would stop it."""
    from companion.fly import stop_signals, suspend_signals

    ended, stopped = _default_actions()
    faults = {signal.SIGSEGV, signal.SIGBUS, signal.SIGFPE, signal.SIGILL, signal.SIGABRT, signal.SIGTRAP,
              signal.SIGSYS}
    python_ignores = {signal.SIGPIPE, signal.SIGXFSZ}
    assert {n for n, _ in stop_signals()} == ended - faults - python_ignores
    assert {n for n, _ in suspend_signals()} == stopped
    assert {signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM, signal.SIGINT} <= {n for n, _ in stop_signals()}
