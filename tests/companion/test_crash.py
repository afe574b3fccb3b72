"""Crash safety: kill -9 of the companion mid-mission."""

import asyncio
import itertools
import os
import signal
import time

import pytest

from companion.analyze import analyze
from companion.records import read_journal
from companion.tlog import read_tlog
from companion.vehicle import PX4

from .flights import SPEEDUP
from .fly_process import fly_process

pytestmark = pytest.mark.integration


async def test_kill_9_mid_mission(tmp_path):
    async with fly_process(tmp_path, "px4") as f:
        await f.wait_slots(6)
        gcs, out = f.gcs, f.out
        assert gcs.state.in_our_mode  # OFFBOARD, mid-mission
        os.kill(f.proc.pid, signal.SIGKILL)
        t_kill = time.time()
        f.proc.wait(5)
        # PX4 loses the setpoint stream (the mock runs on once it has missed us for 5 s wall):
        # COM_OF_LOSS_T (1 s sim) later it takes COM_OBL_RC_ACT
        # (default 0 = POSCTL); the GCS sees it in the heartbeat.
        async with asyncio.timeout(30):
            while gcs.state.in_our_mode:
                await asyncio.sleep(0.02)
        assert gcs.state.flavor.mode_key(gcs.state.custom_mode) == PX4.mode_key(3 << 16)  # POSCTL
        assert any("offboard" in t.lower() for t in gcs.state.statustext)
    # Logs readable up to the last second before the kill.
    slots = read_journal(out / "slots.jsonl")
    assert len(slots) >= 6 and [r["slot"] for r in slots] == list(range(len(slots)))
    # complete up to the slot in progress at the kill: in lock-step a slot takes as long as the
    # machine takes to compute it (more than 1/SPEEDUP s of wall time when it is loaded), so
    # the bound is this flight's own longest slot, as the journal's wall clock shows it
    walls = [r["wall_unix_s"] for r in slots]
    slot_wall_s = max([1.0 / SPEEDUP, *(b - a for a, b in itertools.pairwise(walls))])
    assert t_kill - slots[-1]["wall_unix_s"] < 1.0 + slot_wall_s
    recs = list(read_tlog(out / "flight.tlog"))
    assert recs and t_kill - recs[-1][0] / 1e6 < 1.0
    assert read_journal(out / "events.jsonl")
    # and a crashed flight can be analysed (journal -> Parquet, summary, no plots needed)
    s = analyze(out, plots=False)
    assert s["slots"] == len(slots) and (out / "slots.parquet").exists()
